"""policy: the TD3 docking actor (policy.actor), its training (policy.train), shipped weights."""
