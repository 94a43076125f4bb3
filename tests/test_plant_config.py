"""Config loading and validation: errors name the file, the key and the allowed range."""

from __future__ import annotations

from pathlib import Path

import pytest

from shield.plant.config_io import ConfigError
from shield.plant.geometry import DEFAULT_CAGE_CONFIG, load_cage
from shield.plant.params import DEFAULT_VEHICLE_CONFIG, load_vehicle
from shield.plant.profile import DEFAULT_PROFILE_CONFIG, load_profile


def _edited(tmp_path: Path, source: Path, old: str, new: str) -> Path:
    text = source.read_text()
    assert old in text
    path = tmp_path / source.name
    path.write_text(text.replace(old, new, 1))
    return path


def test_default_configs_load():
    vehicle = load_vehicle()
    cage = load_cage()
    profile = load_profile()
    assert vehicle.mass_kg == 26.75
    assert cage.body_half_extents == pytest.approx((0.2285, 0.169, 0.127))
    assert profile.control_period_s == 0.1
    assert profile.lo[0] < profile.hi[0] < 0.0
    training = load_profile(section="training_initial_state")
    # the training box lies inside the operational profile
    assert all(a <= b for a, b in zip(profile.lo, training.lo, strict=True))
    assert all(a >= b for a, b in zip(profile.hi, training.hi, strict=True))
    with pytest.raises(ValueError, match="section"):
        load_profile(section="nope")


@pytest.mark.parametrize(
    ("source", "old", "new", "key"),
    [
        (DEFAULT_VEHICLE_CONFIG, "mass_kg = 26.75", "mass_kg = -3", "vehicle.mass_kg"),
        (DEFAULT_VEHICLE_CONFIG, "surge_share = 0.4", "surge_share = 0.7", "allocation"),
        (DEFAULT_VEHICLE_CONFIG, "net_buoyancy_n = 2.0", "net_buoyancy_n = nan", "net_buoyancy_n"),
        (DEFAULT_CAGE_CONFIG, "inner_width_m = 0.62", "inner_width_m = 0.3", "cage"),
        (DEFAULT_CAGE_CONFIG, "centre_m = [0.86", "centre_m = [0.5", "marker.centre_m"),
        (DEFAULT_PROFILE_CONFIG, "x_m = [-2.5, -0.9]", "x_m = [-0.9, -2.5]", "initial_state.x_m"),
        (DEFAULT_PROFILE_CONFIG, "substeps = 5", "substeps = 0", "episode.substeps"),
    ],
)
def test_bad_values_are_rejected_naming_file_and_key(tmp_path, source, old, new, key):
    path = _edited(tmp_path, source, old, new)
    loader = {DEFAULT_VEHICLE_CONFIG: load_vehicle, DEFAULT_CAGE_CONFIG: load_cage}.get(
        source, load_profile
    )
    with pytest.raises(ConfigError) as err:
        loader(path)
    assert str(path) in str(err.value)
    assert key in str(err.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_vehicle(tmp_path / "nope.toml")
