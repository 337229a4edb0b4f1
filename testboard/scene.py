"""The testboard as geometry for the seal models and as a SAPIEN scene for the lift, both
built from the one description in :mod:`testboard.board`.

Object ids: the base is 1, the loose parts 2, 3, ... in the order of ``board.parts()``; 0 is
the table. Two ray scenes are kept: ``geometry`` with those ids (what Sim-Suction and the
reference see: every part is its own object), and ``merged``, every part under id 1 (what
DexNet sees: it evaluates a singulated object, so parts that touch or overlap look like one
surface, as the paper characterises it for Fig. 6 (d) and (f)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import trimesh

from sim.suction.geometry import SceneGeometry
from sim.transforms import transform_points

BASE_ID = 1
PLA_DENSITY = 1240.0  #: kg/m^3, printed PLA at 100 % infill
PLA_FRICTION = 0.5


@dataclass
class BoardGeometry:
    """The board's parts as ray-cast scenes, in the world frame ``world_T_board``."""

    geometry: SceneGeometry  #: parts with their own ids
    merged: SceneGeometry  #: every part as id 1 (DexNet's singulated view)
    part_names: dict[int, str]  #: id -> part name
    part_cells: dict[int, str | None]  #: id -> cell label of a loose part, None for the base
    loose_ids: tuple[int, ...]
    world_T_board: np.ndarray


def part_meshes(board, world_T_board: np.ndarray | None = None) -> dict[int, trimesh.Trimesh]:
    """id -> the part's mesh in the world frame (m)."""
    T = np.eye(4) if world_T_board is None else np.asarray(world_T_board, float)
    return {
        i: trimesh.Trimesh(transform_points(T, p.mesh.vertices), p.mesh.faces, process=False)
        for i, p in enumerate(board.parts(), start=BASE_ID)
    }


def board_geometry(board, world_T_board: np.ndarray | None = None) -> BoardGeometry:
    """Ray scenes of the board standing on the table (z = 0) at ``world_T_board``."""
    T = np.eye(4) if world_T_board is None else np.asarray(world_T_board, float)
    meshes = part_meshes(board, T)
    parts = board.parts()
    merged = trimesh.util.concatenate(list(meshes.values()))
    return BoardGeometry(
        geometry=SceneGeometry(meshes),
        merged=SceneGeometry({BASE_ID: merged}, solid=False),
        part_names={i: p.name for i, p in enumerate(parts, start=BASE_ID)},
        part_cells={i: p.cell for i, p in enumerate(parts, start=BASE_ID)},
        loose_ids=tuple(i for i, p in enumerate(parts, start=BASE_ID) if p.loose),
        world_T_board=T,
    )


def add_board(
    scene: sapien.Scene, board, world_T_board: np.ndarray | None = None, settle_steps: int = 120
) -> dict[int, sapien.Entity]:
    """Put the board in a SAPIEN scene: the base as a static body (taped to the table) with
    its exact triangle mesh as the collision shape, the loose parts as dynamic PLA bodies
    resting where the description puts them; then let them settle. Returns id -> entity."""
    from sim.world import add_convex_body, add_fixed_mesh

    T = np.eye(4) if world_T_board is None else np.asarray(world_T_board, float)
    meshes = part_meshes(board, T)
    bodies = {}
    for i, p in enumerate(board.parts(), start=BASE_ID):
        if p.loose:
            bodies[i] = add_convex_body(
                scene, meshes[i], PLA_DENSITY, PLA_FRICTION, f"testboard/{p.name}"
            )
        else:
            bodies[i] = add_fixed_mesh(scene, meshes[i], PLA_FRICTION, f"testboard/{p.name}")
    for _ in range(settle_steps):
        scene.step()
    return bodies
