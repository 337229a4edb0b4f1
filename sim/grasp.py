"""Suction grasps: a named container, never an anonymous float vector.

A grasp is (R, t): ``t`` is the contact point of the cup centre on the surface (m); the
columns of ``R`` are ``[approach, major, minor]`` and ``approach`` points from the cup into
the surface (the negative outward normal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Grasps:
    """M suction grasps."""

    object_id: np.ndarray  #: int32 (M,)
    position: np.ndarray  #: float64 (M,3) contact points, m
    rotation: np.ndarray  #: float64 (M,3,3) columns approach, major, minor

    def __post_init__(self):
        self.object_id = np.asarray(self.object_id, np.int32).reshape(-1)
        self.position = np.asarray(self.position, np.float64).reshape(-1, 3)
        self.rotation = np.asarray(self.rotation, np.float64).reshape(-1, 3, 3)
        if not len(self.object_id) == len(self.position) == len(self.rotation):
            raise ValueError("object_id, position and rotation must have the same length")

    def __len__(self) -> int:
        return len(self.object_id)

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, :, 0]

    def subset(self, idx) -> Grasps:
        return Grasps(self.object_id[idx], self.position[idx], self.rotation[idx])

    @classmethod
    def concat(cls, parts: list[Grasps]) -> Grasps:
        if not parts:
            return cls(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)))
        return cls(
            *(
                np.concatenate([getattr(p, f) for p in parts])
                for f in ("object_id", "position", "rotation")
            )
        )


def frame_from_approach(approach: np.ndarray, major_hint: np.ndarray | None = None) -> np.ndarray:
    """(M,3) approach axes to (M,3,3) right-handed frames [approach, major, minor]."""
    a = approach / np.linalg.norm(approach, axis=1, keepdims=True)
    if major_hint is None:
        major_hint = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    m = major_hint - np.sum(major_hint * a, axis=1, keepdims=True) * a
    bad = np.linalg.norm(m, axis=1) < 1e-6
    if np.any(bad):
        alt = np.where(np.abs(a[bad, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        m[bad] = alt - np.sum(alt * a[bad], axis=1, keepdims=True) * a[bad]
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    n = np.cross(a, m)
    return np.stack([a, m, n], axis=2)
