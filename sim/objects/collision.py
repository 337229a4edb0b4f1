"""Collision shapes by convex decomposition (CoACD), cached by mesh content hash.

The cache lives in the project's cache directory, not next to the mesh: package-shipped
meshes sit in read-only folders and SAPIEN's own CoACD cache writes beside the file.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import tempfile

import numpy as np
import trimesh

from sim.errors import DataFileError
from sim.files import atomic_open, load_npz
from sim.paths import cache_dir

log = logging.getLogger(__name__)

#: CoACD settings: concavity threshold 0.08 and at most 24 parts keep a mug's cavity and
#: handle while decomposing in ~3 s on one core.
COACD_KW = dict(
    threshold=0.08,
    max_convex_hull=24,
    preprocess_resolution=30,
    resolution=1000,
    mcts_iterations=60,
    mcts_max_depth=2,
    mcts_nodes=12,
    seed=0,
)
CACHE_VERSION = 1


def check_cache() -> None:
    """Check, before any work, that the collision-shape cache can be written; raises
    :class:`sim.errors.OutputPathError` naming ``SIMSUCTION_CACHE``."""
    cache_dir("coacd")


def _is_convex(mesh: trimesh.Trimesh) -> bool:
    if not mesh.is_watertight:
        return False
    return float(mesh.volume) >= 0.995 * float(mesh.convex_hull.volume)


def convex_parts(
    mesh: trimesh.Trimesh, key: str, known: tuple[np.ndarray, ...] | None = None
) -> list[np.ndarray]:
    """Vertex arrays (float32, metres) of convex parts approximating ``mesh``. ``known``:
    the convex pieces the model is made of (``ObjectSpec.parts``): used as they are, and
    cached under ``key`` so that a scene rebuilt from its record gets the same shapes."""
    path = cache_dir("coacd") / f"{key}-v{CACHE_VERSION}.npz"
    if known is not None:
        parts = [np.asarray(p, np.float32) for p in known]
        _store(path, parts)
        return parts
    if path.exists():
        try:
            z = load_npz(path, required=("vertices", "offsets"))
            verts, offsets = z["vertices"], z["offsets"]
            parts = [verts[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
            if parts and np.isfinite(verts).all():
                return parts
            log.warning("CoACD cache entry %s holds no finite parts: recomputing", path)
        except (DataFileError, ValueError, TypeError) as e:
            # a truncated entry (a full disk, a copy cut short) must not break every scene
            log.warning("corrupt CoACD cache entry, recomputing: %s", e)
    parts = None
    if not _is_convex(mesh):
        # watertight meshes need no remeshing; others are made manifold first
        modes = ("off", "on") if mesh.is_watertight else ("on", "off")
        for mode in modes:
            parts = _run_coacd(mesh, mode)
            if parts:
                break
            log.warning("CoACD failed on mesh %s (preprocess %s)", key, mode)
    if not parts:
        parts = [np.asarray(mesh.convex_hull.vertices, np.float32)]
    _store(path, parts)
    return parts


def _store(path, parts: list[np.ndarray]) -> None:
    offsets = np.cumsum([0] + [len(p) for p in parts])
    # atomic: a killed run never leaves a truncated cache entry
    with atomic_open(path, "wb") as f:
        np.savez(f, vertices=np.concatenate(parts), offsets=offsets)


def _run_coacd(mesh: trimesh.Trimesh, mode: str) -> list[np.ndarray] | None:
    """CoACD in a child process (it can abort its process); None if it failed."""
    with tempfile.TemporaryDirectory() as d:
        src, dst = os.path.join(d, "in.npz"), os.path.join(d, "out.npz")
        np.savez(
            src,
            vertices=np.asarray(mesh.vertices, np.float64),
            faces=np.asarray(mesh.faces, np.int32),
        )
        cmd = [
            sys.executable,
            "-m",
            "sim.objects._coacd_worker",
            src,
            dst,
            mode,
            json.dumps(COACD_KW),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if proc.returncode != 0 or not os.path.exists(dst):
            log.debug("CoACD stderr: %s", proc.stderr[-2000:])
            return None
        with np.load(dst) as z:
            verts, offsets = z["vertices"], z["offsets"]
    return [verts[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)] or None
