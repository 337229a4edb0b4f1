"""Dex-Net 3.0 suction wrench resistance, and its robust version over perturbations.

The contact wrench a = (fx, fy, fz, tx, ty, tz) that the cup can apply, in the contact frame
(z = approach, into the surface; x, y = major, minor), is limited by:

- suction:   fz >= -V (the vacuum pulls with at most V newtons);
- friction:  sqrt(3)|fx| <= mu fN, sqrt(3)|fy| <= mu fN, sqrt(3)|tz| <= r mu fN, fN = fz + V;
- material:  sqrt(2)|tx| <= pi r kappa, sqrt(2)|ty| <= pi r kappa.

A grasp resists an external wrench w if min_a ||G a + w||^2 = 0 over that set. With the
wrench expressed in the contact frame at the contact point, G is the identity, so the QP's
optimum is zero exactly when a = -w satisfies the limits: the check is closed form (no QP
solver needed). The robust version is the fraction of sampled perturbations (friction,
centre of mass, gravity direction, grasp orientation) under which the gravity wrench of the
object is resisted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.grasp import Grasps

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class WrenchConfig:
    vacuum: float = 250.0  #: V, N (Dex-Net 3.0)
    kappa: float = 0.005  #: material torsion constant (Dex-Net 3.0)
    mu: float = 0.5  #: mean friction coefficient
    mu_std: float = 0.1
    mass: float = 0.5  #: kg assumed for an unseen object's weight
    com_std: float = 0.005  #: m, perturbation of the estimated centre of mass
    angle_std: float = 0.05  #: rad, perturbation of the grasp axis and of gravity
    samples: int = 32
    seed: int = 0


def resists(wrench: np.ndarray, radius: float, mu, vacuum: float, kappa: float) -> np.ndarray:
    """bool (...): the cup can apply -``wrench`` (..., 6), given in the contact frame."""
    a = -np.asarray(wrench, float)
    fx, fy, fz, tx, ty, tz = np.moveaxis(a, -1, 0)
    fn = fz + vacuum
    s3, s2 = np.sqrt(3.0), np.sqrt(2.0)
    lim_mat = np.pi * radius * kappa
    return (
        (fn >= 0)
        & (s3 * np.abs(fx) <= mu * fn)
        & (s3 * np.abs(fy) <= mu * fn)
        & (s3 * np.abs(tz) <= radius * mu * fn)
        & (s2 * np.abs(tx) <= lim_mat)
        & (s2 * np.abs(ty) <= lim_mat)
    )


def gravity_wrench(
    rotation: np.ndarray, position: np.ndarray, com: np.ndarray, mass: float, g=GRAVITY
):
    """(..., 6) the object's weight as a wrench about the contact, in the contact frame
    (z = approach, x = major, y = minor: the grasp's columns [approach, major, minor]
    reordered to [major, minor, approach], still right-handed)."""
    f = mass * np.broadcast_to(g, np.shape(com))
    tau = np.cross(com - position, f)
    rt = np.swapaxes(np.asarray(rotation)[..., [1, 2, 0]], -1, -2)
    return np.concatenate(
        [np.einsum("...ij,...j->...i", rt, f), np.einsum("...ij,...j->...i", rt, tau)], -1
    )


def _small_rotations(rng: np.random.Generator, n: int, std: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rng.normal(0.0, std, (n, 3))).as_matrix()


def robust_wrench_resistance(
    grasps: Grasps, com: np.ndarray, radius: float, cfg: WrenchConfig = WrenchConfig()
) -> np.ndarray:
    """float (M,): fraction of perturbed trials in which the weight is resisted. ``com`` is
    (M,3), each candidate's estimated centre of mass."""
    m, k = len(grasps), cfg.samples
    if m == 0:
        return np.zeros(0)
    rng = np.random.default_rng(cfg.seed)
    mu = np.clip(rng.normal(cfg.mu, cfg.mu_std, k), 0.05, None)
    dcom = rng.normal(0.0, cfg.com_std, (k, 3))
    rot_g = _small_rotations(rng, k, cfg.angle_std)
    rot_p = _small_rotations(rng, k, cfg.angle_std)
    g = np.einsum("kij,j->ki", rot_g, GRAVITY)  # (k,3)
    rot = np.einsum("kij,mjl->mkil", rot_p, grasps.rotation)  # (m,k,3,3)
    c = com[:, None, :] + dcom[None, :, :]
    w = gravity_wrench(rot, grasps.position[:, None, :], c, cfg.mass, g[None, :, :])
    ok = resists(w, radius, mu[None, :], cfg.vacuum, cfg.kappa)
    return ok.mean(axis=1)
