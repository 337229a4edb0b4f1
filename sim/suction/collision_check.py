"""Q_collision: the cup and the rigid tool behind it against the exact scene.

Rays along the tool's outline (its outer ring and axis, from the bellows' back plane
backwards for the tool length) and along the bellows (from the lip ring back to the tool);
any hit of any geometry, target included, means the tool cannot be there. Points sampled on
the tool are also tested for lying inside a solid, which a ray starting inside one misses.
The cup stands where its lip rests: off the contact point by the target's mean height
under the lip ring (0 on a flat or convex target; the sag on a concave one)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.grasp import Grasps
from sim.suction.cup import CupSpec
from sim.suction.geometry import SceneGeometry
from sim.suction.seal import ring_points

# failure reasons (int8 codes stored with every candidate), the first one found in this order
OK, HITS_GROUND, HITS_OTHER, HITS_TARGET, INSIDE_SOLID = 0, 1, 2, 3, 4
REASONS = {
    OK: "ok",
    HITS_GROUND: "tool hits the ground or bin",
    HITS_OTHER: "tool hits another object",
    HITS_TARGET: "tool hits the target itself",
    INSIDE_SOLID: "tool inside a solid",
}


@dataclass
class CollisionResult:
    ok: np.ndarray  #: bool (M,)
    reason: np.ndarray  #: int8 (M,), one of the codes above


def q_collision(
    geom: SceneGeometry, grasps: Grasps, cup: CupSpec, n_around: int = 32, clearance: float = 0.002
) -> np.ndarray:
    """bool (M,): True where the tool is free of collision."""
    return collision_check(geom, grasps, cup, n_around, clearance).ok


def collision_check(
    geom: SceneGeometry, grasps: Grasps, cup: CupSpec, n_around: int = 32, clearance: float = 0.002
) -> CollisionResult:
    """Q_collision with the reason of each failure."""
    m = len(grasps)
    if m == 0:
        return CollisionResult(np.zeros(0, bool), np.zeros(0, np.int8))
    a = grasps.rotation[:, :, 0]
    phi = 2 * np.pi * np.arange(n_around) / n_around
    circle = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    ring = np.concatenate([circle * cup.tool_radius, np.zeros((1, 2))])  # outline + axis
    tgt = grasps.object_id[:, None]
    # where the lip rests: on a concave target (a dish's inside) the lip ring touches the
    # target before the contact point does, so the bellows and the tool stand off by the
    # target's mean height under the lip ring (the sag). The mean, not the highest point:
    # a contact plane tilted against the surface (one side of the ring higher) is the
    # bellows swinging to conform, up to the clearance as before; the highest point let
    # misaligned approaches on cones and blocks through (level 1 no seals 3 -> 11, code
    # 9f3e814). Rays along the approach from the seal rays' plane (cup.standoff behind
    # the contact) onto the lip ring; only the target counts here (another object there
    # is a collision, found below). Without it, the bellows' rays from 2 mm off the
    # contact plane hit the target itself inside every dish of under 56 mm radius
    o_lip = ring_points(grasps, circle * cup.radius, cup.standoff)
    h_lip = geom.cast(o_lip, np.broadcast_to(a[:, None, :], o_lip.shape))
    t_lip = h_lip.t.reshape(m, -1)
    on_target = (h_lip.ids.reshape(m, -1) == tgt) & np.isfinite(t_lip)
    height = np.where(on_target, cup.standoff - t_lip, 0.0).sum(axis=1)
    rest = (height / np.maximum(on_target.sum(axis=1), 1)).clip(0.0, None)
    base = grasps.position - rest[:, None] * a

    def at(offsets, back):
        return ring_points(grasps, offsets, back, base)

    # tool: from the back of the bellows, backwards along -approach
    o_tool = at(ring, cup.height)
    d_tool = np.broadcast_to(-a[:, None, :], o_tool.shape)
    h_tool = geom.cast(o_tool, d_tool)
    hit_tool = h_tool.t.reshape(m, -1) < cup.tool_length
    # bellows side: from just off the lip (clearance) back to the tool
    o_cup = at(circle * cup.radius, clearance)
    d_cup = np.broadcast_to(-a[:, None, :], o_cup.shape)
    h_cup = geom.cast(o_cup, d_cup)
    hit_cup = h_cup.t.reshape(m, -1) < cup.height - clearance
    # rays cannot see a solid that swallows them whole: test sample points of the tool too
    levels = np.arange(cup.height, cup.height + cup.tool_length + 1e-9, 0.01)
    samples = np.concatenate([at(ring, b) for b in levels], axis=1)
    inside = geom.inside(samples).any(axis=1)
    hit = np.concatenate([hit_tool, hit_cup], axis=1)
    ids = np.concatenate([h_tool.ids.reshape(m, -1), h_cup.ids.reshape(m, -1)], axis=1)
    reason = np.full(m, OK, np.int8)
    reason[inside] = INSIDE_SOLID
    reason[(hit & (ids == tgt)).any(axis=1)] = HITS_TARGET
    reason[(hit & (ids != tgt) & (ids > 0)).any(axis=1)] = HITS_OTHER
    reason[(hit & (ids == 0)).any(axis=1) | (samples[..., 2] < 0).any(axis=1)] = HITS_GROUND
    return CollisionResult(reason == OK, reason)
