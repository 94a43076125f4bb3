"""The stub's ArduSub behaviour in simulated time (in process, no sockets)."""

from __future__ import annotations

import pytest

from shield.plant.config_io import ConfigError, repo_config_path
from sim_stub.sim_settings import SimSettings, load_sim_settings
from sim_stub.vehicle_sim import VehicleSim, load_plant_model

PLANT = load_plant_model()
DT = 0.01


def make_sim(**changes) -> VehicleSim:
    base = SimSettings(initial_state=(-5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), physics_dt_s=DT)
    return VehicleSim(base.with_overrides(**changes), PLANT)


def run_for(sim: VehicleSim, seconds: float, pilot=None) -> None:
    for _ in range(round(seconds / DT)):
        if pilot is not None:
            sim.on_manual_control(255, 1, *pilot)
            sim.on_heartbeat(255)
        sim.step()


def event_times(sim: VehicleSim, text: str) -> list[float]:
    return [t for t, _, message in sim.event_log if message.startswith(text)]


def test_pilot_input_failsafe_fires_3_s_after_the_last_manual_control():
    sim = make_sim()
    run_for(sim, 0.5, pilot=(0, 0, 500, 0))
    sim.arm(True)
    run_for(sim, 1.0, pilot=(0, 0, 500, 0))
    last_input = sim.last_manual_control[4]
    for _ in range(round(2.9 / DT)):
        sim.on_heartbeat(255)
        sim.step()
    assert sim.armed  # 2.9 s: not yet
    for _ in range(round(0.2 / DT)):
        sim.on_heartbeat(255)
        sim.step()
    assert not sim.armed
    (fired,) = event_times(sim, "Lost manual control")
    assert fired - last_input == pytest.approx(3.0, abs=1.5 * DT)


def test_gcs_failsafe_fires_5_s_after_the_last_heartbeat():
    sim = make_sim()
    run_for(sim, 0.5, pilot=(0, 0, 500, 0))
    sim.arm(True)
    last_heartbeat = sim.time_s
    for _ in range(round(4.9 / DT)):
        sim.on_manual_control(255, 1, 0, 0, 500, 0)  # pilot input continues, heartbeat stops
        sim.step()
    assert sim.armed
    for _ in range(round(0.2 / DT)):
        sim.on_manual_control(255, 1, 0, 0, 500, 0)
        sim.step()
    assert not sim.armed and sim.counters.failsafe_gcs == 1
    (fired,) = event_times(sim, "MYGCS: 255, heartbeat lost")
    assert fired - last_heartbeat == pytest.approx(5.0, abs=1.5 * DT)


def test_manual_control_from_another_system_or_target_is_ignored():
    sim = make_sim()
    sim.arm(True)
    assert not sim.on_manual_control(200, 1, 1000, 0, 500, 0)
    assert not sim.on_manual_control(255, 2, 1000, 0, 500, 0)
    run_for(sim, 1.0)
    assert sim.counters.manual_control_ignored == 2 and sim.pilot_command == (0, 0, 0, 0)
    assert abs(sim.state[4]) < 1e-9  # no surge velocity


def test_surge_moves_forward_and_disarmed_does_not():
    armed, disarmed = make_sim(), make_sim()
    armed.arm(True)
    run_for(armed, 2.0, pilot=(500, 0, 500, 0))
    run_for(disarmed, 2.0, pilot=(500, 0, 500, 0))
    assert armed.state[0] > -5.0 + 0.3 and armed.state[4] > 0.2
    assert disarmed.state[0] == pytest.approx(-5.0, abs=1e-9)


def test_collision_with_the_cage_stops_and_reports_once():
    # Offset to starboard by more than the opening allows: driving +x hits the side wall's
    # front edge.
    sim = make_sim(
        initial_state=(-0.6, 0.35, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), initial_mode="ALT_HOLD"
    )
    sim.arm(True)
    run_for(sim, 3.0, pilot=(1000, 0, 500, 0))
    assert sim.counters.collisions == 1
    assert len(event_times(sim, "Collision with cage")) == 1
    assert PLANT.collides(sim.state) is False  # stopped before the wall, never inside it
    assert sim.state[0] < 0.0


def test_depth_hold_keeps_depth_and_manual_floats_up():
    hold, manual = make_sim(initial_mode="ALT_HOLD"), make_sim()
    for sim in (hold, manual):
        sim.arm(True)
        run_for(sim, 4.0, pilot=(0, 0, 500, 0))
    assert abs(hold.state[2]) < 0.05
    assert manual.state[2] < hold.state[2]  # net buoyancy lifts the passive vehicle


def test_mode_changes_and_refusal():
    sim = make_sim()
    assert sim.set_mode(2) == 0 and sim.mode_name == "ALT_HOLD"
    assert sim.set_mode(20) == 4  # MOTOR_DETECT is refused (MAV_RESULT_FAILED)
    assert sim.set_mode(99) == 4 and sim.mode_name == "ALT_HOLD"


def test_same_seed_same_start_different_seed_different_start():
    spread = (0.2,) * 8
    a, b = make_sim(seed=7, initial_spread=spread), make_sim(seed=7, initial_spread=spread)
    c = make_sim(seed=8, initial_spread=spread)
    assert a.state == b.state and a.state != c.state
    run_for(a, 0.5)
    run_for(b, 0.5)
    assert a.state == b.state


def test_sim_config_loads_and_rejects_bad_values(tmp_path):
    settings = load_sim_settings()
    assert settings.pilot_input_timeout_s == 3.0 and settings.gcs_timeout_s == 5.0
    text = repo_config_path("sim.toml").read_text()
    bad = tmp_path / "sim.toml"
    bad.write_text(text.replace("speedup = 1.0", "speedup = 500.0"))
    with pytest.raises(ConfigError, match=r"sim.toml: key 'sim.speedup'.*allowed range"):
        load_sim_settings(bad)


def test_position_hold_brakes_a_moving_vehicle_and_keeps_where_it_was_told_to_stop():
    moving = (-3.0, 0.1, 0.0, 0.2, 0.6, 0.1, 0.0, 0.1)  # 0.6 m/s forward, drifting and turning
    hold, depth_only = make_sim(initial_state=moving), make_sim(initial_state=moving)
    for sim in (hold, depth_only):
        sim.arm(True)
        run_for(sim, 0.01, pilot=(0, 0, 500, 0))  # one step in MANUAL
    assert hold.set_mode(16) == 0 and hold.mode_name == "POSHOLD"
    assert depth_only.set_mode(2) == 0
    start = list(hold.state)
    run_for(hold, 6.0, pilot=(0, 0, 500, 0))
    run_for(depth_only, 6.0, pilot=(0, 0, 500, 0))
    moved = ((hold.state[0] - start[0]) ** 2 + (hold.state[1] - start[1]) ** 2) ** 0.5
    coasted = depth_only.state[0] - start[0]
    assert moved < 0.15 and coasted > 2 * moved  # braked, where depth hold coasts on
    assert abs(hold.state[4]) < 0.02 and abs(hold.state[7]) < 0.02  # and at rest
    assert abs(hold.state[3] - start[3]) < 0.1  # heading kept
    run_for(hold, 2.0, pilot=(800, 500, 500, 500))  # the pilot's surge moves the target on
    assert hold.state[0] > start[0] + 0.3
