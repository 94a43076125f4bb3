"""The cage's markers: one marker (`MarkerSpec`) and the set of all of them (`MarkerSet`).

configs/cage.toml `[marker]` is the main marker; `[[marker.extra]]` entries add further
AprilTags (36h11, each its own id) on the same wall plane, e.g. a small tag that stays in view
when the camera is too close to see the main one whole. `layout_problems` checks a set: ids
distinct, every black square on the back wall, and no marker spoiling another: two plates
(the marker with its white quiet zone, PLATE_SCALE times its edge) either do not overlap, or
one plate lies inside the other's black square on cells that are all white there (a tag
nested in a white block of a bigger tag's code: the bigger tag still decodes, the small one
has its own white border).

Pure geometry and the AprilTag code book (cv2.aruco, imported lazily); no TOML here
(perception.config loads and reports problems with file and key).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

__all__ = [
    "APRILTAG_CELLS",
    "PLATE_SCALE",
    "MarkerSet",
    "MarkerSpec",
    "apriltag_cells",
    "as_marker_set",
    "layout_problems",
    "nested_in",
]

# The white plate around a marker is this many times its edge (the quiet zone detectors need).
PLATE_SCALE = 1.5
# An AprilTag 36h11 is 8 x 8 cells: 6 x 6 data bits inside a one-cell black border.
APRILTAG_CELLS = 8


@dataclass(frozen=True)
class MarkerSpec:
    """One marker: kind "apriltag" | "qr", AprilTag id, QR payload, edge [m], centre in C.

    The edge is the AprilTag's black square / the QR code proper; the marker faces -x of C.
    """

    kind: str
    tag_id: int
    qr_payload: str
    size_m: float
    centre_m: tuple[float, float, float]


@dataclass(frozen=True)
class MarkerSet:
    """All the cage's markers; markers[0] is the main one ([marker]), the rest extra tags.

    The attributes of a single MarkerSpec (kind, tag_id, qr_payload, size_m, centre_m) read
    the main marker, so code written for one marker keeps working on a set.
    """

    markers: tuple[MarkerSpec, ...]

    def __post_init__(self) -> None:
        if not self.markers:
            raise ValueError("a MarkerSet needs at least one marker")

    @property
    def main(self) -> MarkerSpec:
        return self.markers[0]

    @property
    def kind(self) -> str:
        return self.main.kind

    @property
    def tag_id(self) -> int:
        return self.main.tag_id

    @property
    def qr_payload(self) -> str:
        return self.main.qr_payload

    @property
    def size_m(self) -> float:
        return self.main.size_m

    @property
    def centre_m(self) -> tuple[float, float, float]:
        return self.main.centre_m

    def __iter__(self) -> Iterator[MarkerSpec]:
        return iter(self.markers)

    def __len__(self) -> int:
        return len(self.markers)

    def with_kind(self, kind: str) -> MarkerSet:
        """The set with the main marker of another kind; extra AprilTags are kept only when
        the kind stays "apriltag" (they are AprilTags, the QR detector does not see them)."""
        main = replace(self.main, kind=kind)
        if kind == "apriltag":
            return MarkerSet((main, *self.markers[1:]))
        return MarkerSet((main,))


def as_marker_set(marker: MarkerSpec | MarkerSet) -> MarkerSet:
    """A MarkerSet from either a single marker or a set (returned as is)."""
    if isinstance(marker, MarkerSet):
        return marker
    return MarkerSet((marker,))


@lru_cache(maxsize=64)
def apriltag_cells(tag_id: int) -> np.ndarray:
    """The tag's 8 x 8 cells, True = white; row 0 at the top (-z of C), column 0 at -y."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    image = cv2.aruco.generateImageMarker(dictionary, tag_id, APRILTAG_CELLS, borderBits=1)
    cells = image > 127
    cells.flags.writeable = False
    return cells


def _square(marker: MarkerSpec, scale: float = 1.0) -> tuple[float, float, float, float]:
    """(y_lo, y_hi, z_lo, z_hi) of the marker's square (scale x its edge) on the wall [m]."""
    h = 0.5 * marker.size_m * scale
    _, y, z = marker.centre_m
    return y - h, y + h, z - h, z + h


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return a[0] < b[1] and b[0] < a[1] and a[2] < b[3] and b[2] < a[3]


def _nested_on_white(inner: MarkerSpec, outer: MarkerSpec) -> bool:
    """The inner marker's plate lies inside the outer tag's black square, only on white cells."""
    if outer.kind != "apriltag":
        return False
    plate = _square(inner, PLATE_SCALE)
    square = _square(outer)
    if not (
        square[0] <= plate[0]
        and plate[1] <= square[1]
        and square[2] <= plate[2]
        and plate[3] <= square[3]
    ):
        return False
    cell = outer.size_m / APRILTAG_CELLS
    # Cell (row, col) spans y in y_lo + col cell .. + cell, z in z_lo + row cell .. + cell.
    eps = 1e-6  # in cells: an edge on a cell boundary (to rounding) touches one cell only
    col_lo = int(np.floor((plate[0] - square[0]) / cell + eps))
    col_hi = int(np.ceil((plate[1] - square[0]) / cell - eps))
    row_lo = int(np.floor((plate[2] - square[2]) / cell + eps))
    row_hi = int(np.ceil((plate[3] - square[2]) / cell - eps))
    cells = apriltag_cells(outer.tag_id)
    return bool(cells[row_lo:row_hi, col_lo:col_hi].all())


def nested_in(markers: MarkerSet) -> dict[int, int]:
    """For each marker nested on white cells of another: its index -> the index of the
    smallest marker it sits on (its direct host when tags are nested in nested tags)."""
    out: dict[int, int] = {}
    for i, inner in enumerate(markers):
        for j, outer in enumerate(markers):
            if i == j or not _nested_on_white(inner, outer):
                continue
            if i not in out or outer.size_m < markers.markers[out[i]].size_m:
                out[i] = j
    return out


def layout_problems(
    markers: MarkerSet, wall_half_width_m: float | None, wall_half_height_m: float | None
) -> list[str]:
    """What is wrong with a marker set (empty when nothing): each problem names the marker
    ("marker" for the main one, "marker.extra[i]" for the others)."""
    names = ["marker"] + [f"marker.extra[{i}]" for i in range(len(markers) - 1)]
    problems = []
    main = markers.main
    if len(markers) > 1 and main.kind != "apriltag":
        problems.append("marker.extra needs marker.kind = 'apriltag' (extra markers are tags)")
    seen: dict[int, str] = {}
    for name, marker in zip(names, markers, strict=True):
        if marker.kind == "apriltag":
            if marker.tag_id in seen:
                problems.append(f"{name}.id = {marker.tag_id} is already {seen[marker.tag_id]}'s")
            seen.setdefault(marker.tag_id, name)
        if abs(marker.centre_m[0] - main.centre_m[0]) > 1e-9:
            problems.append(
                f"{name}.centre_m x = {marker.centre_m[0]} must equal the main marker's "
                f"{main.centre_m[0]} (all markers on the back wall)"
            )
        y_lo, y_hi, z_lo, z_hi = _square(marker)
        if wall_half_width_m is not None and max(-y_lo, y_hi) > wall_half_width_m + 1e-9:
            problems.append(
                f"{name}: its square spans y [{y_lo:.3f}, {y_hi:.3f}] m, off the wall "
                f"(|y| <= {wall_half_width_m} m)"
            )
        if wall_half_height_m is not None and max(-z_lo, z_hi) > wall_half_height_m + 1e-9:
            problems.append(
                f"{name}: its square spans z [{z_lo:.3f}, {z_hi:.3f}] m, off the wall "
                f"(|z| <= {wall_half_height_m} m)"
            )
    for i in range(len(markers)):
        for j in range(i + 1, len(markers)):
            a, b = markers.markers[i], markers.markers[j]
            if not _overlap(_square(a, PLATE_SCALE), _square(b, PLATE_SCALE)):
                continue
            if _nested_on_white(b, a) or _nested_on_white(a, b):
                continue
            problems.append(
                f"{names[j]} overlaps {names[i]}: plates ({PLATE_SCALE} x the edge) must be "
                "apart, or one must lie inside the other's black square on white cells only"
            )
    return problems
