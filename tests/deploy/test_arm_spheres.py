"""The arm's collision spheres: the fitter covers a mesh within its tolerance without
reaching past the bound it is given, and the description's spheres cover the arm's URDF
collision meshes (the hand-set spheres before them left up to 6 cm of the shoulder out)."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from deploy.planning.body import link_mesh, link_surface
from deploy.planning.planner import ARM_SPHERES, PlanConfig
from deploy.planning.spheres import fit_spheres, outside
from deploy.robot.fetch_model import FETCH, suction_fetch
from sim.errors import ConfigError
from sim.suction.cup import load_cup


def test_the_fit_covers_a_box_within_tol_and_reaches_no_further_than_the_overshoot():
    box = trimesh.creation.box(extents=(0.24, 0.10, 0.08))
    tol, over = 0.004, 0.01
    sph = fit_spheres(box, tol=tol, overshoot=over, min_radius=0.02, grid=0.005)
    surface, _ = trimesh.sample.sample_surface(box, 20000, seed=7)  # not the fit's samples
    assert outside(surface, sph).max() <= tol + 0.002  # between the fit's samples
    depth = (np.array([0.12, 0.05, 0.04]) - np.abs(sph[:, :3])).min(axis=1)  # to the nearest face
    assert np.all(sph[:, 3] <= depth + over + 0.003)  # the fit's surface samples are ~3 mm apart
    assert np.all(sph[:, 3] >= 0.02)
    # a tighter cover needs more spheres
    assert len(fit_spheres(box, tol=0.002, overshoot=over, min_radius=0.02)) > len(sph)


def test_the_fit_refuses_an_open_mesh_and_a_radius_that_cannot_fit():
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.1))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    with pytest.raises(ConfigError, match="watertight"):
        fit_spheres(open_box)
    with pytest.raises(ConfigError, match="lower min_radius"):
        fit_spheres(box, overshoot=0.005, min_radius=0.08)


def test_the_described_spheres_cover_every_arm_mesh_within_the_clearance():
    root = ET.parse(suction_fetch(load_cup()).urdf).getroot()
    clearance = PlanConfig().clearance
    checked = 0
    for name, spheres in ARM_SPHERES.items():
        link = next(ln for ln in root.iter("link") if ln.get("name") == name)
        mesh = link_mesh(link)
        if mesh is None:
            continue
        pts = link_surface(link, 0.005, seed=3, least=200)
        out = outside(pts, np.array(spheres))
        # within the tolerance the spheres were fitted to (8 mm; the planner's narrow
        # phase relies on it), and so within the clearance
        assert out.max() < FETCH.sphere_tol + 0.0015 < clearance, name
        # and no sphere is more than its 1.5 cm fit bound (plus sampling) past the surface
        # nearest its centre
        d, _ = cKDTree(pts).query(np.array(spheres)[:, :3])
        assert np.all(np.array(spheres)[:, 3] <= d + 0.015 + 0.004), name
        checked += 1
    assert checked == 6  # shoulder lift to wrist roll; the tool is a cylinder


def test_links_whose_spheres_meet_but_meshes_cannot_are_not_a_self_collision():
    from deploy.planning.planner import SPHERE_LINKS, arm_spheres, make_planner, self_collision
    from deploy.robot.workspace import load_workspace

    planner = make_planner(load_workspace(), load_cup())
    kin = planner.kin
    q = np.random.default_rng(0).uniform(*planner.limits.bounds.T, (3000, 8))
    c, r = arm_spheres(kin, q)
    names = np.array(SPHERE_LINKS)
    fa, wr = np.nonzero(names == "forearm_roll_link")[0], np.nonzero(names == "wrist_roll_link")[0]
    gap = np.linalg.norm(c[:, fa, None] - c[:, None, wr], axis=-1) - r[:, fa, None] - r[:, None, wr]
    meet = np.nonzero(gap.reshape(len(q), -1).min(axis=1) < 0)[0]
    assert len(meet) > 0  # the spheres of the two do meet
    root = ET.parse(kin.urdf).getroot()
    surf = {
        n: link_surface(next(ln for ln in root.iter("link") if ln.get("name") == n), 0.005, 0, 200)
        for n in ("forearm_roll_link", "wrist_roll_link")
    }
    for k in meet[:5]:
        poses = kin.link_poses(q[k : k + 1])
        w = {n: s @ poses[n][0, :3, :3].T + poses[n][0, :3, 3] for n, s in surf.items()}
        d, _ = cKDTree(w["forearm_roll_link"]).query(w["wrist_roll_link"])
        assert d.min() > 0.01  # their meshes are a centimetre apart or more
        why = self_collision(c[k : k + 1], r[k : k + 1])
        assert why is None or "wrist_roll_link" not in why or "forearm" not in why


def _still(q):
    from deploy.planning.planner import at_rest

    return at_rest(q, FETCH.arm_joints)


def test_the_meshes_decide_where_a_sphere_comes_near_the_cloud():
    """A point the forearm's spheres come within the clearance of, but its mesh does not,
    is no collision; a point within the clearance of the mesh where it bulges out of its
    spheres is one, though the spheres alone pass it."""
    from dataclasses import replace

    from deploy.planning.planner import CollisionScene, PlanConfig, arm_surfaces, make_planner
    from deploy.robot.workspace import load_workspace

    ws = replace(load_workspace(), bin=())
    planner = make_planner(ws, load_cup())
    spheres_only = make_planner(ws, load_cup(), replace(PlanConfig(), mesh_check=False))
    kin, q = planner.kin, np.array(ws.home, float)
    link = "forearm_roll_link"
    m = kin.link_poses(q[None])[link][0]
    surf = arm_surfaces(str(kin.urdf))[link] @ m[:3, :3].T + m[:3, 3]
    sph = np.array(ARM_SPHERES[link])
    c = sph[:, :3] @ m[:3, :3].T + m[:3, 3]
    tree = cKDTree(surf)
    # on the union of the link's spheres, the point furthest from its mesh
    u = np.random.default_rng(0).normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    on = (c[:, None] + u[None] * sph[:, None, 3:]).reshape(-1, 3)
    normal = np.repeat(u[None], len(sph), axis=0).reshape(-1, 3)
    keep = outside(on, np.c_[c, sph[:, 3]]) > -1e-9
    on, normal = on[keep], normal[keep]
    far = int(np.argmax(tree.query(on)[0]))
    assert tree.query(on[far])[0] > 0.012  # the sphere reaches >1.2 cm past the mesh there
    point = on[far] + 0.003 * normal[far]  # 3 mm off the sphere
    scene = CollisionScene(point[None])
    assert "would hit the scene" in (spheres_only.collides(_still(q), scene) or "")
    assert planner.collides(_still(q), scene) is None
    # where the mesh lies furthest outside the spheres, a point 4 mm off the mesh
    world = np.array([s for ln in ARM_SPHERES for s in ARM_SPHERES[ln]])
    allc = kin.link_poses(q[None])
    cs = np.concatenate(
        [
            np.array(ARM_SPHERES[ln])[:, :3] @ allc[ln][0, :3, :3].T + allc[ln][0, :3, 3]
            for ln in ARM_SPHERES
        ]
    )
    out = outside(surf, np.c_[cs, world[:, 3]])
    k = int(np.argmax(out))
    assert out[k] > 0.004
    centre = c[np.argmin(np.linalg.norm(c - surf[k], axis=1))]
    away = (surf[k] - centre) / np.linalg.norm(surf[k] - centre)
    point = surf[k] + 0.006 * away
    scene = CollisionScene(point[None])
    assert tree.query(point)[0] < PlanConfig().clearance
    assert spheres_only.collides(_still(q), scene) is None
    assert "forearm_roll_link would hit the scene" in (planner.collides(_still(q), scene) or "")
