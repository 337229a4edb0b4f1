"""Q_collision: the cup and the rigid tool behind it against the exact scene.

Rays along the tool's outline (its outer ring and axis, from the bellows' back plane
backwards for the tool length) and along the bellows (from the lip ring back to the tool);
any hit of any geometry, target included, means the tool cannot be there. Points sampled on
the tool are also tested for lying inside a solid, which a ray starting inside one misses."""

from __future__ import annotations

import numpy as np

from sim.grasp import Grasps
from sim.suction.cup import CupSpec
from sim.suction.geometry import SceneGeometry


def q_collision(
    geom: SceneGeometry, grasps: Grasps, cup: CupSpec, n_around: int = 32, clearance: float = 0.002
) -> np.ndarray:
    """bool (M,): True where the tool is free of collision."""
    m = len(grasps)
    if m == 0:
        return np.zeros(0, bool)
    a, maj, mnr = grasps.rotation[:, :, 0], grasps.rotation[:, :, 1], grasps.rotation[:, :, 2]
    phi = 2 * np.pi * np.arange(n_around) / n_around
    circle = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    ring = np.concatenate([circle * cup.tool_radius, np.zeros((1, 2))])  # outline + axis

    def at(offsets, back):
        c = grasps.position - back * a
        return (
            c[:, None, :]
            + offsets[None, :, 0, None] * maj[:, None, :]
            + offsets[None, :, 1, None] * mnr[:, None, :]
        )

    # tool: from the back of the bellows, backwards along -approach
    o_tool = at(ring, cup.height)
    d_tool = np.broadcast_to(-a[:, None, :], o_tool.shape)
    h_tool = geom.cast(o_tool, d_tool)
    hit_tool = (h_tool.t.reshape(m, -1) < cup.tool_length).any(axis=1)
    # bellows side: from just off the lip (clearance) back to the tool
    o_cup = at(circle * cup.radius, clearance)
    d_cup = np.broadcast_to(-a[:, None, :], o_cup.shape)
    h_cup = geom.cast(o_cup, d_cup)
    hit_cup = (h_cup.t.reshape(m, -1) < cup.height - clearance).any(axis=1)
    # rays cannot see a solid that swallows them whole: test sample points of the tool too
    levels = np.arange(cup.height, cup.height + cup.tool_length + 1e-9, 0.01)
    samples = np.concatenate([at(ring, b) for b in levels], axis=1)
    inside = geom.inside(samples).any(axis=1)
    return ~(hit_tool | hit_cup | inside)
