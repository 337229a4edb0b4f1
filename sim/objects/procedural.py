"""Procedural objects in the paper's three difficulty levels.

Level 1: prismatic and circular solids. Level 2: varied geometry (handles, cavities,
brackets, booleans). Level 3: adversarial geometry for suction (thin parts, deep
concavities, high curvature, perforations, grooves). Every shape is built in metres with
dimensions drawn from a graspable range, and its generator is a plain function of a
``numpy.random.Generator`` so that a seed fixes the whole library.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from trimesh import creation

Rng = np.random.Generator


def _u(rng: Rng, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _at(mesh: trimesh.Trimesh, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    t = trimesh.transformations.euler_matrix(*rpy)
    t[:3, 3] = xyz
    m = mesh.copy()
    m.apply_transform(t)
    return m


def _union(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(meshes), engine="manifold")


def _diff(a: trimesh.Trimesh, *b: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, *b], engine="manifold")


# ----------------------------------------------------------------------------- level 1
def box(rng: Rng) -> trimesh.Trimesh:
    return creation.box(extents=[_u(rng, 0.04, 0.12), _u(rng, 0.04, 0.10), _u(rng, 0.03, 0.08)])


def cylinder(rng: Rng) -> trimesh.Trimesh:
    return creation.cylinder(radius=_u(rng, 0.02, 0.045), height=_u(rng, 0.04, 0.14), sections=48)


def sphere(rng: Rng) -> trimesh.Trimesh:
    return creation.icosphere(subdivisions=3, radius=_u(rng, 0.025, 0.05))


def capsule(rng: Rng) -> trimesh.Trimesh:
    return creation.capsule(
        height=_u(rng, 0.03, 0.09), radius=_u(rng, 0.018, 0.035), count=[24, 24]
    )


def cone(rng: Rng) -> trimesh.Trimesh:
    return creation.cone(radius=_u(rng, 0.03, 0.05), height=_u(rng, 0.05, 0.10), sections=48)


# ----------------------------------------------------------------------------- level 2
def mug(rng: Rng) -> trimesh.Trimesh:
    r, h, wall = _u(rng, 0.03, 0.045), _u(rng, 0.07, 0.11), 0.005
    body = creation.cylinder(radius=r, height=h, sections=48)
    cavity = _at(creation.cylinder(radius=r - wall, height=h, sections=48), (0, 0, wall))
    handle = _at(
        creation.torus(
            major_radius=0.022, minor_radius=0.006, major_sections=32, minor_sections=12
        ),
        (r + 0.01, 0, 0),
        (np.pi / 2, 0, 0),
    )
    return _union(_diff(body, cavity), handle)


def bowl(rng: Rng) -> trimesh.Trimesh:
    r = _u(rng, 0.05, 0.075)
    outer = creation.icosphere(subdivisions=4, radius=r)
    inner = creation.icosphere(subdivisions=4, radius=r - 0.006)
    cut = _at(creation.box(extents=[3 * r, 3 * r, 2 * r]), (0, 0, r * 0.35))
    return _diff(outer, inner, cut)


def bracket_l(rng: Rng) -> trimesh.Trimesh:
    a, b, w, t = _u(rng, 0.06, 0.11), _u(rng, 0.04, 0.08), _u(rng, 0.03, 0.05), _u(rng, 0.012, 0.02)
    base = _at(creation.box(extents=[a, w, t]), (a / 2, 0, t / 2))
    leg = _at(creation.box(extents=[t, w, b]), (t / 2, 0, b / 2))
    return _union(base, leg)


def bracket_t(rng: Rng) -> trimesh.Trimesh:
    a, b, w, t = _u(rng, 0.07, 0.12), _u(rng, 0.04, 0.08), _u(rng, 0.03, 0.05), _u(rng, 0.012, 0.02)
    top = _at(creation.box(extents=[a, w, t]), (0, 0, b + t / 2))
    stem = _at(creation.box(extents=[t, w, b]), (0, 0, b / 2))
    return _union(top, stem)


def bottle(rng: Rng) -> trimesh.Trimesh:
    r, h = _u(rng, 0.025, 0.04), _u(rng, 0.10, 0.16)
    body = _at(creation.cylinder(radius=r, height=h, sections=48), (0, 0, h / 2))
    # shoulder starts 1 mm inside the body: coplanar faces break boolean kernels
    shoulder = _at(creation.cone(radius=r * 0.999, height=1.2 * r, sections=48), (0, 0, h - 0.001))
    neck = _at(creation.cylinder(radius=0.011, height=0.04, sections=32), (0, 0, h + 0.9 * r))
    return _union(body, shoulder, neck)


def torus(rng: Rng) -> trimesh.Trimesh:
    return creation.torus(
        major_radius=_u(rng, 0.03, 0.05),
        minor_radius=_u(rng, 0.01, 0.018),
        major_sections=48,
        minor_sections=16,
    )


def composite(rng: Rng) -> trimesh.Trimesh:
    s = _u(rng, 0.05, 0.08)
    block = creation.box(extents=[s, s, 0.6 * s])
    peg = _at(creation.cylinder(radius=0.3 * s, height=0.6 * s, sections=40), (0, 0, 0.5 * s))
    dent = _at(creation.icosphere(subdivisions=3, radius=0.35 * s), (0.5 * s, 0, 0))
    return _diff(_union(block, peg), dent)


# ----------------------------------------------------------------------------- level 3
def thin_plate(rng: Rng) -> trimesh.Trimesh:
    return creation.box(extents=[_u(rng, 0.06, 0.12), _u(rng, 0.04, 0.08), _u(rng, 0.003, 0.006)])


def deep_pocket(rng: Rng) -> trimesh.Trimesh:
    s, h = _u(rng, 0.05, 0.08), _u(rng, 0.06, 0.10)
    outer = creation.box(extents=[s, s, h])
    pocket = _at(creation.box(extents=[s - 0.008, s - 0.008, h]), (0, 0, 0.006))
    return _diff(outer, pocket)


def spiky(rng: Rng) -> trimesh.Trimesh:
    r = _u(rng, 0.02, 0.03)
    core = creation.icosphere(subdivisions=2, radius=r)
    dirs = creation.icosphere(subdivisions=0).vertices  # 12 directions
    spikes = []
    for d in dirs:
        c = creation.cone(radius=0.4 * r, height=1.2 * r, sections=12)
        z = np.array([0.0, 0.0, 1.0])
        rot = trimesh.geometry.align_vectors(z, d)
        rot[:3, 3] = d * 0.8 * r
        c.apply_transform(rot)
        spikes.append(c)
    return _union(core, *spikes)


def perforated(rng: Rng) -> trimesh.Trimesh:
    a, b, t = _u(rng, 0.07, 0.11), _u(rng, 0.05, 0.08), _u(rng, 0.01, 0.02)
    plate = creation.box(extents=[a, b, t])
    hr = _u(rng, 0.003, 0.006)
    pitch = 3.2 * hr
    holes = [
        _at(creation.cylinder(radius=hr, height=3 * t, sections=16), (x, y, 0))
        for x in np.arange(-a / 2 + pitch, a / 2 - pitch / 2, pitch)
        for y in np.arange(-b / 2 + pitch, b / 2 - pitch / 2, pitch)
    ]
    return _diff(plate, *holes)


def grooved(rng: Rng) -> trimesh.Trimesh:
    a, b, h = _u(rng, 0.07, 0.11), _u(rng, 0.05, 0.08), _u(rng, 0.03, 0.05)
    block = creation.box(extents=[a, b, h])
    gw, pitch = _u(rng, 0.002, 0.004), _u(rng, 0.008, 0.014)
    grooves = [
        _at(creation.box(extents=[gw, 2 * b, 0.006]), (x, 0, h / 2))
        for x in np.arange(-a / 2 + pitch / 2, a / 2, pitch)
    ]
    return _diff(block, *grooves)


Generator = Callable[[Rng], trimesh.Trimesh]

#: category name -> generator, per level. Category names are the nouns of text prompts.
LEVELS: dict[int, dict[str, Generator]] = {
    1: {"box": box, "cylinder": cylinder, "ball": sphere, "capsule": capsule, "cone": cone},
    2: {
        "mug": mug,
        "bowl": bowl,
        "l-bracket": bracket_l,
        "t-bracket": bracket_t,
        "bottle": bottle,
        "ring": torus,
        "block": composite,
    },
    3: {
        "plate": thin_plate,
        "tray": deep_pocket,
        "star": spiky,
        "grille": perforated,
        "grooved block": grooved,
    },
}

#: colour names used in object names ("red box") with their linear RGBA.
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.8, 0.1, 0.1, 1.0),
    "green": (0.1, 0.6, 0.2, 1.0),
    "blue": (0.1, 0.25, 0.8, 1.0),
    "yellow": (0.9, 0.8, 0.1, 1.0),
    "orange": (0.95, 0.45, 0.05, 1.0),
    "purple": (0.5, 0.15, 0.65, 1.0),
    "white": (0.9, 0.9, 0.9, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "grey": (0.5, 0.5, 0.5, 1.0),
    "pink": (0.95, 0.5, 0.7, 1.0),
    "cyan": (0.1, 0.75, 0.8, 1.0),
    "brown": (0.45, 0.28, 0.12, 1.0),
}
COLOURS_ORDER = list(COLOURS)
