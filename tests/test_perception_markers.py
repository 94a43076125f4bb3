"""Several markers on the back wall: layout validation, nested detection, one pose over all
corners, the scaled noise model, and the per-band evaluation table."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from perception.bands import band_table, coverage_lower_bound
from perception.config import ConfigError, load_effects, load_marker, load_perception
from perception.detection import Detection, MarkerDetector, TagDetection
from perception.frames import frame_to_gray
from perception.markers import MarkerSet, MarkerSpec, layout_problems, nested_in
from perception.pipeline import measurement_sigma
from perception.pose import estimate_pose
from sim_stub.camera import NO_EFFECTS, render, true_marker_corners

SETTINGS = load_perception()
# Water, blur, noise and lighting as configured, but every frame shows the markers unoccluded.
CLEAR = dataclasses.replace(load_effects(), occlusion_probability=0.0, no_marker_probability=0.0)
CAGE_TOML = """
[cage]
inner_length_m = 0.86
inner_width_m = 0.62
inner_height_m = 0.62

[marker]
kind = "apriltag"
id = 236
size_m = 0.40
centre_m = [0.86, 0.0, 0.0]
"""


def write_cage(tmp_path, extra: str) -> str:
    path = tmp_path / "cage.toml"
    path.write_text(CAGE_TOML + extra)
    return str(path)


def test_shipped_layout_nests_small_tags_on_white_cells_of_bigger_ones() -> None:
    markers = load_marker()
    assert len(markers) == 4 and markers.kind == "apriltag"
    sizes = [spec.size_m for spec in markers]
    assert sizes[2] < 0.5 * sizes[1] < 0.25 * sizes[0] and sizes[3] < 0.1 * sizes[0]
    assert len({spec.tag_id for spec in markers}) == 4
    # 0.10 m and port-side tags on the main tag, the tiny one on the 0.10 m tag.
    assert nested_in(markers) == {1: 0, 2: 1, 3: 0}


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("[[marker.extra]]\nid = 236\nsize_m = 0.1\ncentre_m = [0.86, 0.025, -0.025]\n", "id"),
        ("[[marker.extra]]\nid = 147\nsize_m = 0.1\ncentre_m = [0.80, 0.025, -0.025]\n", "x ="),
        ("[[marker.extra]]\nid = 147\nsize_m = 0.1\ncentre_m = [0.86, 0.29, 0.0]\n", "wall"),
        # On the main tag's code but not on its white block: it would spoil the main tag.
        ("[[marker.extra]]\nid = 147\nsize_m = 0.1\ncentre_m = [0.86, -0.1, 0.1]\n", "overlaps"),
        ("[[marker.extra]]\nid = 147\nsize_m = 0.1\ncentre = [0.86, 0.0, 0.0]\n", "unknown"),
        ("[[marker.extra]]\nid = 147\nsize_m = -1\ncentre_m = [0.86, 0.0, 0.0]\n", "size_m"),
    ],
)
def test_bad_marker_layouts_are_refused_naming_the_entry(tmp_path, extra, message) -> None:
    with pytest.raises(ConfigError) as error:
        load_marker(write_cage(tmp_path, extra))
    text = str(error.value)
    assert "cage.toml" in text and "marker.extra[0]" in text and message in text


def test_qr_main_marker_takes_no_extra_tags() -> None:
    main = MarkerSpec("qr", 0, "p", 0.4, (0.86, 0.0, 0.0))
    small = MarkerSpec("apriltag", 147, "p", 0.05, (0.86, 0.25, 0.25))
    assert any("apriltag" in p for p in layout_problems(MarkerSet((main, small)), 0.31, 0.31))
    assert len(load_marker().with_kind("qr")) == 1


def test_the_tags_in_view_are_found_from_1_m_out_to_deep_in_the_cage() -> None:
    detector = MarkerDetector(SETTINGS.marker)
    rng = np.random.default_rng(3)
    found = {}
    for x in (-1.0, 0.0, 0.45, 0.58):
        state = np.array([x, 0.01, 0.0, 0.02, 0, 0, 0, 0])
        image, truth = render(state, SETTINGS.camera, SETTINGS.marker, rng, CLEAR)
        gray, _ = frame_to_gray(image, SETTINGS.camera)
        detection = detector.detect(gray)
        assert detection is not None
        found[x] = {tag.index for tag in detection.tags}
        for tag in detection.tags:
            # Each tag's corners where the renderer put them (sub-pixel refinement).
            assert np.abs(tag.corners_px - truth.markers_corners_px[tag.index]).max() < 2.0
    assert found == {-1.0: {0, 1}, 0.0: {0, 1, 2, 3}, 0.45: {1, 2}, 0.58: {2}}


def test_pose_over_all_corners_is_exact_on_exact_corners() -> None:
    state = np.array([-0.2, 0.04, -0.02, 0.08, 0, 0, 0, 0])
    tags = tuple(
        TagDetection(i, true_marker_corners(state, SETTINGS.camera, spec))
        for i, spec in enumerate(SETTINGS.marker)
    )
    result = estimate_pose(
        Detection(tags, "apriltag"), SETTINGS.camera, SETTINGS.marker, SETTINGS.detection
    )
    assert not isinstance(result, str)
    assert [view.index for view in result.views] == [0, 1]
    assert np.allclose(result.pose, state[:4], atol=1e-6)
    # A corrupted second tag spoils the joint fit: rejected by the reprojection test.
    bad = (tags[0], TagDetection(1, tags[1].corners_px + np.array([6.0, 0.0])))
    rejected = estimate_pose(
        Detection(bad, "apriltag"), SETTINGS.camera, SETTINGS.marker, SETTINGS.detection
    )
    assert isinstance(rejected, str) and "reprojection" in rejected


def test_pose_from_the_small_tags_alone_inside_the_cage_is_within_their_noise_model() -> None:
    detector = MarkerDetector(SETTINGS.marker)
    rng = np.random.default_rng(8)
    checked = 0
    # Straight in (the 0.10 m and 0.025 m tags), and parked yawed to port like the shipped
    # policy (the port-side tag).
    for x, psi in (
        (0.3, -0.05),
        (0.3, 0.05),
        (0.45, 0.05),
        (0.58, -0.05),
        (0.51, -0.41),
        (0.45, -0.35),
    ):
        state = np.array([x, 0.02, 0.01 if psi > -0.3 else 0.05, psi, 0, 0, 0, 0])
        image, _ = render(state, SETTINGS.camera, SETTINGS.marker, rng, CLEAR)
        gray, _ = frame_to_gray(image, SETTINGS.camera)
        detection = detector.detect(gray)
        assert detection is not None
        result = estimate_pose(detection, SETTINGS.camera, SETTINGS.marker, SETTINGS.detection)
        assert not isinstance(result, str), result
        error = result.pose - state[:4]
        error[3] = math.remainder(error[3], 2 * math.pi)
        sigma = measurement_sigma(SETTINGS.noise, result)
        assert np.all(np.abs(error) <= 4.0 * sigma), (x, psi, error, sigma)
        checked += 1
    assert checked == 6


def test_noise_of_a_small_tag_is_the_reference_table_scaled() -> None:
    noise = SETTINGS.noise
    q = 0.25
    near = noise.sigma(0.3, 0.1, size_m=q * noise.reference_size_m)
    far = noise.sigma(0.3 / q, 0.1)
    c0 = (
        np.asarray(noise.coefficients)[:, 0]
        * noise.margin
        * (1 + noise.angle_gain * (1 / math.cos(0.1) - 1))
    )
    # Range terms: positions x q, yaw unchanged; the floor c0 is not scaled.
    assert np.allclose(near[:3] - c0[:3], q * (far[:3] - c0[:3]))
    assert math.isclose(near[3], far[3])
    r = noise.covariance(far)
    assert np.all(np.linalg.eigvalsh(r) > 0) and r[1, 3] < 0


def test_rendering_every_marker_of_a_set() -> None:
    state = np.array([0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0])
    rng = np.random.default_rng(0)
    both, truth = render(state, SETTINGS.camera, SETTINGS.marker, rng, NO_EFFECTS)
    main_only, _ = render(state, SETTINGS.camera, SETTINGS.marker.main, rng, NO_EFFECTS)
    assert truth.markers_visible == (True, True, True, True)
    # The nested tags change the image only inside their plates (around their corners).
    changed = np.argwhere(np.any(both != main_only, axis=2))[:, ::-1]
    assert len(changed) > 100
    inside_a_plate = np.zeros(len(changed), dtype=bool)
    for corners in truth.markers_corners_px[1:]:
        centre, half = corners.mean(axis=0), np.abs(corners - corners.mean(axis=0)).max()
        inside_a_plate |= np.abs(changed - centre).max(axis=1) <= 1.5 * half + 3
    assert inside_a_plate.all()


def test_band_table_counts_misses_and_widths_per_band() -> None:
    nose = np.array([-2.5, -1.5, -0.5, 0.2, 0.7])
    contained = np.ones((5, 8), dtype=bool)
    contained[2, 1] = False
    widths = np.arange(40, dtype=float).reshape(5, 8)
    rows = {r["band"]: r for r in band_table(nose, np.ones(5, bool), nose, contained, widths)}
    assert rows["front_0_1m"]["misses"] == 1 and rows["front_0_1m"]["joint_coverage"] == 0.0
    assert rows["inside"]["estimates"] == 2 and rows["inside_deep"]["estimates"] == 1
    assert rows["near"]["estimates"] == 3
    assert rows["inside"]["width_median"]["x"] == pytest.approx(28.0)
    assert coverage_lower_bound(2995, 2995) == pytest.approx(0.05 ** (1 / 2995), rel=1e-9)
    assert coverage_lower_bound(0, 0) is None
