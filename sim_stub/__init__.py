"""sim_stub."""
