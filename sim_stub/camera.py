"""Synthetic front camera: what the BlueROV2 sees of the cage's markers from a docking state.

`render(state, camera, markers, rng, effects) -> (image, RenderTruth)` is pure and
deterministic given the generator: pinhole projection of each marker plate's corners, the
plate textures warped in by their homographies (main marker first, nested tags over it) on an
undistorted canvas, then the lens distortion applied exactly by a cached remap (undistorted ->
distorted pixel grid). Water haze
(Beer-Lambert over the camera-to-marker range), lighting gain and gradient, partial
occlusion, frames without the marker, Gaussian blur and sensor noise are drawn per frame.
Output: BGR uint8 (height, width, 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from perception.config import CameraModel, SyntheticEffects
from perception.geometry import cage_to_camera, marker_corners_cage
from perception.markers import PLATE_SCALE, MarkerSet, MarkerSpec, as_marker_set
from sim_stub.marker_texture import plate_texture

__all__ = ["NO_EFFECTS", "RenderTruth", "render", "true_marker_corners"]

MIN_DEPTH_M = 0.03

NO_EFFECTS = SyntheticEffects(
    seed=0,
    haze_attenuation_per_m=0.0,
    haze_colour_bgr=(110.0, 95.0, 40.0),
    blur_sigma_px=(0.0, 0.0),
    noise_sigma=(0.0, 0.0),
    gain=(1.0, 1.0),
    gradient=0.0,
    occlusion_probability=0.0,
    no_marker_probability=0.0,
)


@dataclass(frozen=True)
class RenderTruth:
    """What the renderer knows about a frame.

    state (8,): the docking state it rendered from; marker_visible: some marker's whole plate
    is in front of the camera and inside the frame, and drawn; corners_px (4, 2) | None: the
    main marker's black-square corners in distorted pixels (TL, TR, BR, BL); range_m: camera
    to the main marker's centre; view_angle_rad: angle between the markers' normal and the
    line of sight to the main marker; occluded: a blob covers part of the main marker;
    dropped: a frame drawn without the markers; markers_visible / markers_corners_px: the
    same per marker of the set (main first).
    """

    state: np.ndarray
    marker_visible: bool
    corners_px: np.ndarray | None
    range_m: float
    view_angle_rad: float
    occluded: bool
    dropped: bool
    markers_visible: tuple[bool, ...] = ()
    markers_corners_px: tuple[np.ndarray | None, ...] = ()


@lru_cache(maxsize=4)
def _distortion_maps(camera: CameraModel) -> tuple[np.ndarray, np.ndarray] | None:
    """For each distorted pixel, where it sits on the undistorted canvas (map_x, map_y)."""
    import cv2

    if not any(camera.distortion):
        return None
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-6)
    ideal = cv2.undistortPoints(
        pixels, camera.matrix, camera.dist_coeffs, R=None, P=camera.matrix, criteria=criteria
    ).reshape(camera.height, camera.width, 2)
    # Fixed-point maps remap about twice as fast (1/32 px interpolation steps).
    return cv2.convertMaps(
        ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32), cv2.CV_16SC2
    )


def _project_ideal(points_c: np.ndarray, r_kc: np.ndarray, t: np.ndarray, camera: CameraModel):
    """Undistorted pixel coordinates (N, 2) and depths (N,) of cage-frame points (N, 3)."""
    points_k = points_c @ r_kc.T + t
    depth = points_k[:, 2]
    safe = np.where(depth > MIN_DEPTH_M, depth, MIN_DEPTH_M)
    u = camera.fx * points_k[:, 0] / safe + camera.cx
    v = camera.fy * points_k[:, 1] / safe + camera.cy
    return np.stack([u, v], axis=1), depth


def true_marker_corners(
    state: np.ndarray, camera: CameraModel, marker: MarkerSpec | MarkerSet
) -> np.ndarray:
    """The (main) marker's black-square corners in distorted pixels (4, 2), by
    cv2.projectPoints."""
    import cv2

    r_kc, t = cage_to_camera(np.asarray(state, dtype=np.float64), camera)
    rvec, _ = cv2.Rodrigues(r_kc)
    corners, _ = cv2.projectPoints(
        marker_corners_cage(marker), rvec, t, camera.matrix, camera.dist_coeffs
    )
    return corners.reshape(4, 2)


def _view(marker: MarkerSpec, r_kc: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Range [m] from the camera to the marker's centre and the viewing angle [rad] off its
    normal (-x of C)."""
    centre_k = r_kc @ np.asarray(marker.centre_m) + t
    range_m = float(np.linalg.norm(centre_k))
    # The line of sight runs from the marker to the camera.
    to_camera = -(r_kc.T @ t) - np.asarray(marker.centre_m)
    cos_view = -to_camera[0] / max(np.linalg.norm(to_camera), 1e-12)
    return range_m, math.acos(max(-1.0, min(1.0, cos_view)))


def _draw_plate(
    planes: np.ndarray,
    seen: np.ndarray,
    marker: MarkerSpec,
    r_kc: np.ndarray,
    t: np.ndarray,
    camera: CameraModel,
    illumination: np.ndarray,
    transmission: float,
) -> None:
    """Composite one marker plate over the canvas (in place).

    planes[..., 1]: light from the markers; seen (H, W): how much of the water light the
    plates hide, t_h times their coverage (over-composited, so nested plates count once).
    """
    import cv2

    width, height = camera.width, camera.height
    plate_px, _ = _project_ideal(marker_corners_cage(marker, PLATE_SCALE), r_kc, t, camera)
    side = float(np.max(np.linalg.norm(plate_px - np.roll(plate_px, 1, axis=0), axis=1)))
    texture, scale = plate_texture(marker, int(min(side, 4096)) * 2)
    plate_px, _ = _project_ideal(marker_corners_cage(marker, scale), r_kc, t, camera)
    n = texture.shape[0]
    # Texel centres sit at integer coordinates, so the texture's outer edges are at -0.5
    # and n - 0.5 (OpenCV's pixel-centre convention, also on the output canvas).
    lo, hi = -0.5, n - 0.5
    src = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], dtype=np.float32)
    # Warp only into the plate's bounding box (the region of interest) on the canvas.
    x0, y0 = np.maximum(np.floor(plate_px.min(axis=0)).astype(int) - 1, 0)
    x1 = min(int(np.ceil(plate_px[:, 0].max())) + 2, width)
    y1 = min(int(np.ceil(plate_px[:, 1].max())) + 2, height)
    if not (x1 > x0 and y1 > y0):
        return
    roi_px = (plate_px - np.array([x0, y0])).astype(np.float32)
    homography = cv2.getPerspectiveTransform(src, roi_px)
    # Premultiplied warp: channel 0 = albedo * coverage, channel 1 = coverage (alpha).
    warped = cv2.warpPerspective(
        texture, homography, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderValue=0
    )
    albedo, alpha = warped[..., 0], warped[..., 1]
    light = illumination[y0:y1, x0:x1]
    # Over-compositing: new = (1 - alpha) old + premultiplied plate.
    # Beer-Lambert haze: seen = t_h radiance + (1 - t_h) water, t_h = exp(-beta d).
    keep = 1.0 - alpha
    planes[y0:y1, x0:x1, 1] = keep * planes[y0:y1, x0:x1, 1] + (
        transmission * 255.0 * albedo * light
    )
    seen[y0:y1, x0:x1] = keep * seen[y0:y1, x0:x1] + alpha * transmission


def render(
    state: np.ndarray,
    camera: CameraModel,
    marker: MarkerSpec | MarkerSet,
    rng: np.random.Generator,
    effects: SyntheticEffects = NO_EFFECTS,
) -> tuple[np.ndarray, RenderTruth]:
    """Render the front camera's frame at docking state `state` (8,) (only x, y, z, psi used).

    marker: one marker or the cage's set (perception.config.load_marker), all drawn, the
    main one first (extra tags nested on it are drawn over it).
    Returns the BGR uint8 image (camera.height, camera.width, 3) and its RenderTruth.
    """
    import cv2

    markers = as_marker_set(marker)
    state = np.asarray(state, dtype=np.float64).reshape(8)
    width, height = camera.width, camera.height
    r_kc, t = cage_to_camera(state, camera)

    # Per-frame effects, always drawn in the same order (the stream stays reproducible).
    gain = rng.uniform(*effects.gain)
    gradient_angle = rng.uniform(0.0, 2.0 * math.pi)
    gradient = rng.uniform(0.0, effects.gradient)
    blur = rng.uniform(*effects.blur_sigma_px)
    noise = rng.uniform(*effects.noise_sigma)
    occluded = bool(rng.random() < effects.occlusion_probability)
    dropped = bool(rng.random() < effects.no_marker_probability)
    occluder = rng.random(4)

    # Lighting: I(u, v) = gain * (1 + gradient * (n . (u, v) normalised)), water colour A_c.
    u_norm = (np.arange(width, dtype=np.float32) - width / 2) / (width / 2)
    v_norm = (np.arange(height, dtype=np.float32) - height / 2) / (height / 2)
    illumination = gain * (
        1.0
        + gradient
        * (math.cos(gradient_angle) * u_norm[None, :] + math.sin(gradient_angle) * v_norm[:, None])
        * 0.5
    )
    # Two planes, colour applied last (every later step is linear, so this is exact):
    # image_c = water_c * planes[..., 0] + planes[..., 1]  (plane 0: how much water light,
    # plane 1: light from the markers themselves, the same in every channel).
    planes = np.zeros((height, width, 2), dtype=np.float32)
    seen = np.zeros((height, width), dtype=np.float32)

    range_m, view_angle = _view(markers.main, r_kc, t)
    visible, corners_all, drawn_main = [], [], None
    for spec in markers:
        spec_range, spec_angle = _view(spec, r_kc, t)
        plate_px, depth = _project_ideal(marker_corners_cage(spec, PLATE_SCALE), r_kc, t, camera)
        faces_camera = math.cos(spec_angle) > 0.05
        in_front = bool(np.all(depth > MIN_DEPTH_M))
        inside = bool(
            in_front
            and np.all(plate_px[:, 0] >= 0)
            and np.all(plate_px[:, 0] <= width - 1)
            and np.all(plate_px[:, 1] >= 0)
            and np.all(plate_px[:, 1] <= height - 1)
        )
        drawable = in_front and faces_camera and not dropped
        if drawable:
            transmission = math.exp(-effects.haze_attenuation_per_m * spec_range)
            _draw_plate(planes, seen, spec, r_kc, t, camera, illumination, transmission)
            if spec is markers.main:
                drawn_main = plate_px
        visible.append(drawable and inside)
        corners_all.append(
            true_marker_corners(state, camera, spec) if in_front and faces_camera else None
        )
    # seen = (1 - coverage t_h) water + light of the plates
    planes[..., 0] = illumination * (1.0 - seen)
    if occluded and drawn_main is not None:
        lo, hi = drawn_main.min(axis=0), drawn_main.max(axis=0)
        centre = lo + (hi - lo) * occluder[:2]
        axes = np.maximum((hi - lo) * (0.2 + 0.3 * occluder[2:]), 1.0)
        cv2.ellipse(
            planes,
            (int(centre[0]), int(centre[1])),
            (int(axes[0]), int(axes[1])),
            0.0,
            0.0,
            360.0,
            (0.0, 20.0),  # a dark blob: no water light, a dim grey of its own
            -1,
        )

    maps = _distortion_maps(camera)
    if maps is not None:
        planes = cv2.remap(
            planes, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
    if blur > 0.05:
        planes = cv2.GaussianBlur(planes, (0, 0), blur)
    if noise > 0.0:
        planes[..., 1] += noise * rng.standard_normal((height, width), dtype=np.float32)
    # image_c = water_c * plane0 + plane1, saturated to uint8.
    water = np.asarray(effects.haze_colour_bgr, dtype=np.float64)
    mix = np.stack([water, np.ones(3)], axis=1)
    image = np.clip(cv2.transform(planes, mix), 0.0, 255.0).astype(np.uint8)

    truth = RenderTruth(
        state=state.copy(),
        marker_visible=any(visible),
        corners_px=corners_all[0],
        range_m=range_m,
        view_angle_rad=view_angle,
        occluded=occluded and drawn_main is not None,
        dropped=dropped,
        markers_visible=tuple(visible),
        markers_corners_px=tuple(corners_all),
    )
    return image, truth
