"""The policy node: proposals only from fresh valid estimates, over real processes."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from bus import keys
from bus.config import ConfigError
from bus.messages import Command, StateEstimate
from bus.pubsub import Publisher, Received, Subscriber
from bus.session import open_session
from bus.testing import running_nodes
from policy.node import policy_settings, propose


def _estimate(seq: int, valid: bool = True, age_s: float = 0.0, x: float = -2.0) -> StateEstimate:
    mean = [x, 0.05, 0.0, 0.02, 0.1, 0.0, 0.0, 0.0]
    return StateEstimate(
        stamp=time.monotonic(),
        seq=seq,
        mean=mean,
        covariance=np.eye(8) * 1e-4,
        lower=[m - 0.05 for m in mean],
        upper=[m + 0.05 for m in mean],
        valid=valid,
        age_s=age_s,
    )


class _Actor:
    def __init__(self, out: list[float]) -> None:
        self.out = np.array(out)
        self.seen: list[np.ndarray] = []

    def act(self, obs: object) -> np.ndarray:
        self.seen.append(np.asarray(obs))
        return self.out


def test_propose_uses_the_mean_of_valid_fresh_estimates_only() -> None:
    actor = _Actor([0.5, 0.0, -0.1, 0.2])
    estimate = _estimate(1)
    now = time.monotonic()
    values, why = propose(actor, estimate, now, now + 0.05, max_age_s=0.3)
    assert values == (0.5, 0.0, -0.1, 0.2) and why == ""
    assert np.array_equal(actor.seen[-1], np.array(estimate.mean))
    assert propose(actor, _estimate(2, valid=False), now, now, 0.3) == (None, "estimate invalid")
    # Old: its own age (since the last marker fix) plus the time it waited here.
    values, why = propose(actor, _estimate(3, age_s=0.2), now, now + 0.15, 0.3)
    assert values is None and "old" in why
    values, why = propose(_Actor([1.5, 0, 0, 0]), estimate, now, now, 0.3)
    assert values is None and "[-1, 1]" in why
    assert len(actor.seen) == 1  # the actor never ran on the refused estimates


def test_shipped_actor_gives_a_command_in_range() -> None:
    from policy.actor import load_actor

    values, why = propose(load_actor(), _estimate(1), time.monotonic(), time.monotonic(), 0.3)
    assert why == "" and values is not None and all(-1 <= v <= 1 for v in values)


def test_policy_settings_validation() -> None:
    assert policy_settings({}).max_estimate_age_s == 0.3
    with pytest.raises(ConfigError, match="max_estimate_age_s"):
        policy_settings({"node": {"max_estimate_age_s": 0}}, "p.toml")
    with pytest.raises(ConfigError, match="unknown"):
        policy_settings({"node": {"speed": 1}}, "p.toml")


@pytest.mark.integration
def test_policy_node_process_proposes_from_valid_estimates(tmp_path: Path) -> None:
    from policy.actor import load_actor

    repo = Path(__file__).resolve().parent.parent
    nodes = [("router", None), ("policy", repo / "configs" / "policy.toml")]
    got: list[Received[Command]] = []
    with running_nodes(tmp_path, nodes) as running:
        with open_session(running.bus, "perception") as session:
            Subscriber(session, keys.key("rov0", keys.POLICY_PROPOSAL), Command, got.append)
            estimates = Publisher(
                session, keys.key("rov0", keys.PERCEPTION_ESTIMATE), StateEstimate
            )
            deadline = time.monotonic() + 20
            while not estimates.has_subscribers():
                assert time.monotonic() < deadline, "policy node never subscribed"
                time.sleep(0.05)
            sent = []
            for seq in range(6):
                estimate = _estimate(seq, valid=seq % 2 == 0, x=-2.0 + 0.1 * seq)
                estimates.put(estimate)
                sent.append(estimate)
                time.sleep(0.1)
            time.sleep(0.3)
        codes = running.supervisor.stop()
    assert codes == {"policy": 0, "router": 0}
    actor = load_actor()
    expected = [tuple(actor.act(np.array(e.mean)).tolist()) for e in sent if e.valid]
    assert len(got) == len(expected) == 3  # one proposal per valid estimate, none otherwise
    for received, values in zip(got, expected, strict=True):
        assert received.message.as_tuple() == pytest.approx(values, abs=1e-12)
    assert all(r.message.source == "policy" for r in got)
