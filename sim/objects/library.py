"""Object library: procedural objects, the ``pybullet_data`` random objects, or user meshes.

An :class:`ObjectSpec` is one object *model* (mesh in metres, name, category, level, colour,
optionally a fixed density; otherwise each instance's mass comes from
:mod:`sim.objects.mass`). Scenes sample models from a library with replacement, as the
paper does, so the convex decompositions of a library are computed once and cached.
"""

from __future__ import annotations

import hashlib
import logging
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from sim.errors import ConfigError, MeshError, NoValidObjectsError
from sim.objects import procedural

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
#: A mesh whose largest extent is beyond these (m, after scaling) is refused as absurd.
MIN_EXTENT_M, MAX_EXTENT_M = 0.005, 1.0


@dataclass
class ObjectSpec:
    """One object model of a library."""

    name: str  #: human name for prompts, e.g. "red mug"
    category: str  #: noun, e.g. "mug"
    level: int  #: difficulty 1 (prismatic), 2 (varied), 3 (adversarial)
    color: str  #: colour name, e.g. "red"
    rgba: tuple[float, float, float, float]
    mesh: trimesh.Trimesh = field(repr=False)  #: metres, centred on its bounding box
    source: str = ""  #: where it came from ("procedural:mug/0", a file path, ...)
    #: kg/m^3 of the solid mesh, fixed for every instance; None: each instance's mass is
    #: drawn from the household mass model (sim.objects.mass, docs/objects.md)
    density: float | None = None
    #: the convex pieces the model is made of (vertex arrays, metres, in the mesh's frame),
    #: where its file says so: its collision shapes, instead of a CoACD decomposition
    parts: tuple[np.ndarray, ...] | None = field(default=None, repr=False)

    @property
    def key(self) -> str:
        """Content hash of the mesh (vertices and faces), used as cache key."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.mesh.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(self.mesh.faces, dtype=np.int64).tobytes())
        return h.hexdigest()[:20]

    @property
    def volume(self) -> float:
        """Enclosed volume (m^3); the convex hull's for meshes that are not watertight."""
        return float(self.mesh.volume if self.mesh.is_watertight else self.mesh.convex_hull.volume)

    @property
    def box_volume(self) -> float:
        """Bounding-box volume (m^3), the envelope a person measures and the mass model is
        fitted on: the smaller of the axis-aligned box and the box along the hull's
        principal axes (user meshes come in any orientation). trimesh's minimum-volume
        box is not used: it costs ~70 ms a mesh and tilts boxes around cones and mugs."""
        v = np.asarray(self.mesh.convex_hull.vertices, float)
        c = v - v.mean(axis=0)
        _, axes = np.linalg.eigh(c.T @ c)
        p = c @ axes
        return float(min(np.prod(self.mesh.extents), np.prod(p.max(axis=0) - p.min(axis=0))))


def validate_mesh(mesh: trimesh.Trimesh, source: str) -> trimesh.Trimesh:
    """Return a cleaned copy of ``mesh`` or raise :class:`MeshError` saying what is wrong."""
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise MeshError(f"{source}: mesh is empty (no triangles)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(f"{source}: mesh has non-finite (NaN/inf) vertices")
    m = mesh.copy()
    m.remove_unreferenced_vertices()
    ext = float(np.max(m.extents))
    if not np.isfinite(ext) or ext <= 1e-9 or ext > 1e5:
        raise MeshError(f"{source}: mesh has an absurd size (largest extent {ext:g} units)")
    try:
        hull_vol = float(m.convex_hull.volume)
    except Exception:  # qhull raises on flat or degenerate input
        hull_vol = 0.0
    if hull_vol <= 1e-12 * ext**3 or hull_vol <= 0.0:
        raise MeshError(f"{source}: mesh has zero volume (flat or degenerate)")
    return m


def _finish(mesh: trimesh.Trimesh, source: str) -> trimesh.Trimesh:
    m = validate_mesh(mesh, source)
    m.apply_translation(-m.bounds.mean(axis=0))
    ext = float(np.max(m.extents))
    if not MIN_EXTENT_M <= ext <= MAX_EXTENT_M:
        raise MeshError(
            f"{source}: largest extent {ext:.4g} m is outside [{MIN_EXTENT_M}, {MAX_EXTENT_M}] m; "
            "meshes must be in metres (pass --size-range to rescale user meshes)"
        )
    return m


def mesh_level(mesh: trimesh.Trimesh) -> int:
    """Difficulty level from mesh complexity: solidity (volume / hull volume) and holes."""
    if not mesh.is_watertight:
        return 3
    solidity = float(mesh.volume / max(mesh.convex_hull.volume, 1e-15))
    genus = 1 - mesh.euler_number // 2
    if solidity > 0.97 and genus == 0:
        return 1
    if solidity > 0.6 and genus <= 1:
        return 2
    return 3


def nearest_colour(rgba) -> str:
    names = list(procedural.COLOURS)
    cols = np.array([procedural.COLOURS[n][:3] for n in names])
    return names[int(np.argmin(np.linalg.norm(cols - np.asarray(rgba[:3]), axis=1)))]


def procedural_library(seed: int = 0, per_category: int = 3, levels=(1, 2, 3)) -> list[ObjectSpec]:
    """``per_category`` random instances of every procedural category of ``levels``."""
    out = []
    colours = list(procedural.COLOURS)
    for level in levels:
        for c_idx, (category, gen) in enumerate(procedural.LEVELS[level].items()):
            for i in range(per_category):
                rng = np.random.default_rng([seed, level, c_idx, i])
                mesh = gen(rng)
                colour = colours[int(rng.integers(len(colours)))]
                out.append(
                    ObjectSpec(
                        name=f"{colour} {category}",
                        category=category,
                        level=level,
                        color=colour,
                        rgba=procedural.COLOURS[colour],
                        mesh=_finish(mesh, f"procedural:{category}/{i}"),
                        source=f"procedural:{category}/{i}",
                    )
                )
    return out


#: how many objects ``pybullet_data/random_urdfs`` holds (numbered 000-999)
PYBULLET_OBJECTS = 1000


def pybullet_ids(objects: str) -> range | None:
    """The ``random_urdfs`` numbers an object source names: all of them for ``pybullet``,
    A to B (inclusive) for ``pybullet:A-B`` (a split: train on one range, evaluate on
    objects never trained on); None for any other source."""
    if objects == "pybullet":
        return range(PYBULLET_OBJECTS)
    if not objects.startswith("pybullet:"):
        return None
    m = re.fullmatch(r"pybullet:(\d+)-(\d+)", objects)
    if m is None or not int(m[1]) <= int(m[2]) < PYBULLET_OBJECTS:
        raise NoValidObjectsError(
            f"--objects {objects}: give pybullet:A-B with 0 <= A <= B <= "
            f"{PYBULLET_OBJECTS - 1} (random_urdfs numbers), e.g. pybullet:0-799"
        )
    return range(int(m[1]), int(m[2]) + 1)


def shipped_source(objects: str) -> bool:
    """True for the sources that ship with the packages (every level, nothing to check)."""
    return objects == "procedural" or pybullet_ids(objects) is not None


def pybullet_library(limit: int | None = None, ids: range | None = None) -> list[ObjectSpec]:
    """The 1000 procedurally made objects that ship in ``pybullet_data/random_urdfs``
    (with ``ids``, only those numbers; ``limit``: the first that many)."""
    import pybullet_data

    root = Path(pybullet_data.getDataPath()) / "random_urdfs"
    out = []
    urdfs = sorted(root.glob("*/*.urdf"))
    if ids is not None:
        urdfs = [u for u in urdfs if u.stem.isdigit() and int(u.stem) in ids]
    for urdf in urdfs[:limit]:
        text = urdf.read_text()
        scale = re.search(r'<mesh filename="([^"]+)" scale="([^"]+)"', text)
        rgba = re.search(r'<color rgba="([^"]+)"', text)
        if scale is None:
            continue
        path = urdf.parent / scale.group(1)
        s = np.array([float(v) for v in scale.group(2).split()])
        colour_rgba = tuple(float(v) for v in rgba.group(1).split()) if rgba else (0.5, 0.5, 0.5, 1)
        try:
            mesh = _load_file(path)
            mesh.apply_scale(s)
            mesh = _finish(mesh, str(path))
        except MeshError as e:
            warnings.warn(f"skipping object: {e}", stacklevel=2)
            continue
        colour = nearest_colour(colour_rgba)
        out.append(
            ObjectSpec(
                name=f"{colour} blob",
                category="blob",
                level=mesh_level(mesh),
                color=colour,
                rgba=procedural.COLOURS[colour],
                mesh=mesh,
                source=f"pybullet:random_urdfs/{urdf.stem}",
                parts=_convex_pieces(path, s),
            )
        )
    if not out:
        raise NoValidObjectsError(f"no usable object in {root}")
    return out


def _convex_pieces(path: Path, scale: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """The vertices of each ``o convex_<k>`` group of an OBJ (pybullet's random objects are
    unions of such convex pieces), scaled and centred as the library centres the whole
    mesh (on its bounding box); None where the file is not made of named convex pieces.
    Exact and instant where CoACD takes up to its 10-minute time-out on some of them."""
    verts: list[list[float]] = []
    groups: list[tuple[str, list[int]]] = []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("o "):
            groups.append((line[2:].strip(), []))
        elif line.startswith("f ") and groups:
            groups[-1][1].extend(int(t.split("/")[0]) for t in line.split()[1:])
    if not groups or not all(name.startswith("convex") and ids for name, ids in groups):
        return None
    v = np.asarray(verts, float) * scale
    # OBJ indices are 1-based; negative ones count back from the last vertex so far
    pieces = [v[np.unique([i - 1 if i > 0 else len(v) + i for i in ids])] for _, ids in groups]
    if any(len(p) < 4 for p in pieces):
        return None
    used = np.concatenate(pieces)
    centre = (used.min(axis=0) + used.max(axis=0)) / 2
    return tuple((p - centre).astype(np.float32) for p in pieces)


def _load_file(path: Path) -> trimesh.Trimesh:
    """The triangle mesh of a file, its raw vertices checked before any processing."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # process=False: trimesh's processing silently drops NaN vertices (and the
            # faces using them), which turns a corrupt file into an open, plausible mesh
            loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise MeshError(f"{path}: unreadable mesh ({type(e).__name__}: {e})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: file holds no triangle mesh")
    vertices = np.asarray(loaded.vertices)
    if not np.all(np.isfinite(vertices)):
        bad = int((~np.isfinite(vertices).all(axis=1)).sum())
        what = "1 vertex is" if bad == 1 else f"{bad} vertices are"
        raise MeshError(f"{path}: {what} not finite (NaN/inf); fix the file")
    faces = np.asarray(loaded.faces)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise MeshError(f"{path}: faces refer to vertices the file does not have")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loaded.process()  # merge duplicate vertices, as loading with process=True does
    return loaded


def folder_library(
    folder: str | Path, size_range: tuple[float, float] = (0.05, 0.15), seed: int = 0
) -> list[ObjectSpec]:
    """Every mesh file (OBJ, STL, PLY, GLB) under ``folder``, rescaled so that its largest
    extent is uniform in ``size_range`` (m). Names come from file names ("red_mug.obj" is
    "red mug"). Bad files are skipped with a warning naming the file."""
    folder = Path(folder)
    check_objects_source(str(folder))
    lo, hi = size_range
    if not MIN_EXTENT_M <= lo <= hi <= MAX_EXTENT_M:
        raise ConfigError(
            f"--size-min {lo:g} / --size-max {hi:g}: need {MIN_EXTENT_M} <= min <= max <= "
            f"{MAX_EXTENT_M} (metres)"
        )
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
    out = []
    for path in files:
        try:
            mesh = validate_mesh(_load_file(path), str(path))
            digest = int(hashlib.sha256(path.name.encode()).hexdigest()[:8], 16)
            rng = np.random.default_rng([seed, digest])
            mesh.apply_scale(rng.uniform(lo, hi) / float(np.max(mesh.extents)))
            mesh = _finish(mesh, str(path))
        except MeshError as e:
            warnings.warn(f"skipping object: {e}", stacklevel=2)
            continue
        words = re.sub(r"[_\-]+", " ", path.stem).strip().lower()
        colour = next((w for w in words.split() if w in procedural.COLOURS), None)
        category = " ".join(w for w in words.split() if w != colour) or words
        if colour is None:
            colour = procedural.COLOURS_ORDER[len(out) % len(procedural.COLOURS_ORDER)]
        out.append(
            ObjectSpec(
                name=words,
                category=category,
                level=mesh_level(mesh),
                color=colour,
                rgba=procedural.COLOURS[colour],
                mesh=mesh,
                source=str(path),
            )
        )
    if not out:
        raise NoValidObjectsError(
            f"--objects {folder}: no valid mesh among {len(files)} file(s) "
            f"(looked for {', '.join(MESH_SUFFIXES)})"
        )
    return out


def check_objects_source(objects: str, option: str = "--objects") -> None:
    """Refuse an object source that cannot work, before any scene is made: not
    ``procedural``, ``pybullet`` or ``pybullet:A-B`` (with ``pybullet_data`` installed) nor
    an existing folder."""
    if objects == "procedural":
        return
    if pybullet_ids(objects) is not None:
        import importlib.util

        if importlib.util.find_spec("pybullet_data") is None:
            raise NoValidObjectsError(
                f"{option} {objects} needs the pybullet_data package: pip install pybullet"
            )
        return
    folder = Path(objects)
    if not folder.exists():
        raise NoValidObjectsError(
            f"{option} {objects}: not a directory of meshes (no such folder); "
            "give procedural, pybullet, pybullet:A-B or a folder of meshes"
        )
    if not folder.is_dir():
        raise NoValidObjectsError(
            f"{option} {objects}: not a directory of meshes (a file); "
            "give the folder that holds the meshes"
        )


def load_library(objects: str = "procedural", seed: int = 0, **kw) -> list[ObjectSpec]:
    """``procedural`` | ``pybullet`` | ``pybullet:A-B`` | a folder of meshes."""
    if objects == "procedural":
        return procedural_library(seed=seed, per_category=kw.get("per_category", 3))
    ids = pybullet_ids(objects)
    if ids is not None:
        return pybullet_library(limit=kw.get("limit"), ids=ids)
    return folder_library(objects, size_range=kw.get("size_range", (0.05, 0.15)), seed=seed)
