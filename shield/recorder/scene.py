"""Foxglove scene entities: the cage walls and the shield's reach boxes (foxglove-sdk messages).

Frame "cage" is the cage frame C (CONTRACTS.md 1: x into the cage, y starboard, z down). The
cage is five wall cubes (back, port, starboard, top, bottom; the face at x = 0 is open) from
the one cage model, shield.plant.geometry.load_cage (configs/cage.toml). A reach box of step
k is the box [lower, upper] of the body-box centre's (x, y, z) at that step - the set the
shield verified, not the body itself - drawn as a translucent cube coloured by the
decision's verdict (green approve, orange veto, red fail-closed), replacing the previous
decision's boxes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "CAGE_TOPIC",
    "REACH_TOPIC",
    "CageWalls",
    "cage_scene",
    "load_cage_walls",
    "reach_scene",
    "scene_schema",
]

CAGE_TOPIC = "/scene/cage"
REACH_TOPIC = "/scene/reach_boxes"
FRAME_ID = "cage"
_VERDICT_COLOURS = {
    "approve": (0.1, 0.8, 0.2, 0.25),
    "veto": (1.0, 0.55, 0.0, 0.35),
    "fail_closed": (0.9, 0.1, 0.1, 0.35),
}

# (name, centre (3,), size (3,)) of each wall cube, in metres.
CageWalls = list[tuple[str, tuple[float, float, float], tuple[float, float, float]]]


def load_cage_walls(path: str | Path | None = None) -> CageWalls:
    """The five wall boxes of the cage, from the one cage model (shield.plant.load_cage)."""
    from shield.plant.geometry import WALL_NAMES, load_cage

    cage = load_cage(path)
    walls: CageWalls = []
    for name, centre, half in zip(
        WALL_NAMES, cage.wall_centres.tolist(), cage.wall_half_extents.tolist(), strict=True
    ):
        walls.append((name, tuple(centre), tuple(2.0 * h for h in half)))
    return walls


def _cube(centre: Sequence[float], size: Sequence[float], rgba: Sequence[float]) -> Any:
    from foxglove.messages import Color, CubePrimitive, Pose, Quaternion, Vector3

    return CubePrimitive(
        pose=Pose(
            position=Vector3(x=centre[0], y=centre[1], z=centre[2]),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        size=Vector3(x=size[0], y=size[1], z=size[2]),
        color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
    )


def _timestamp(wall_ns: int) -> Any:
    from foxglove.messages import Timestamp

    return Timestamp(sec=wall_ns // 1_000_000_000, nsec=wall_ns % 1_000_000_000)


def cage_scene(walls: CageWalls, wall_ns: int) -> Any:
    """A SceneUpdate with one entity "cage" made of the wall cubes."""
    from foxglove.messages import SceneEntity, SceneUpdate

    cubes = [_cube(centre, size, (0.6, 0.6, 0.7, 0.6)) for _, centre, size in walls]
    entity = SceneEntity(timestamp=_timestamp(wall_ns), frame_id=FRAME_ID, id="cage", cubes=cubes)
    return SceneUpdate(entities=[entity])


def reach_scene(
    reach_lower: Sequence[Sequence[float]],
    reach_upper: Sequence[Sequence[float]],
    verdict: str,
    wall_ns: int,
) -> Any:
    """A SceneUpdate replacing all reach boxes with those of one decision (xyz of each step)."""
    from foxglove.messages import (
        SceneEntity,
        SceneEntityDeletion,
        SceneEntityDeletionType,
        SceneUpdate,
    )

    rgba = _VERDICT_COLOURS.get(verdict, (0.5, 0.5, 0.5, 0.3))
    cubes = []
    for lo, hi in zip(reach_lower, reach_upper, strict=True):
        centre = [(lo[i] + hi[i]) / 2 for i in range(3)]
        # A degenerate (point) box still gets a visible 1 mm cube.
        size = [max(hi[i] - lo[i], 1e-3) for i in range(3)]
        cubes.append(_cube(centre, size, rgba))
    stamp = _timestamp(wall_ns)
    deletion = SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.All, id="")
    entity = SceneEntity(timestamp=stamp, frame_id=FRAME_ID, id="reach", cubes=cubes)
    return SceneUpdate(deletions=[deletion], entities=[entity] if cubes else [])


def scene_schema() -> tuple[str, str, bytes]:
    """(schema name, schema encoding, schema data) of foxglove.SceneUpdate (protobuf)."""
    from foxglove.messages import SceneUpdate

    schema = SceneUpdate.get_schema()
    return schema.name, schema.encoding, bytes(schema.data)
