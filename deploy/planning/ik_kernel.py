"""Compiled damped-least-squares IK of a serial chain over many seeds (numba).

Written here rather than in numpy because numpy's per-call overhead sets the cost: one
batched FK + Jacobian of the Fetch chain is ~40 numpy calls (~1.1 ms at any batch size on
this CPU), and a plan takes 60-200 IK iterations, so numpy IK alone took 100-300 ms a plan
against the 50 ms budget. Compiled, an iteration over 50 seeds costs tens of microseconds.
The numpy FK and Jacobian (:class:`deploy.planning.kinematics.FetchKinematics`) stay the
reference the tests check this against.

The chain is given as steps (see ``FetchKinematics._steps``): per step a constant origin
(rotation, translation) applied first, then the motion of joint ``qidx`` about or along
``axis`` (``kinds``: :data:`PRISMATIC`, :data:`REVOLUTE`, or :data:`FIXED` for none).
"""

from __future__ import annotations

import numpy as np
from numba import njit

PRISMATIC, REVOLUTE, FIXED = 0, 1, 2


@njit(cache=True)
def _fk_jac(q, base_r, base_p, kinds, o_rot, o_pos, axes, qidx, jac):
    """Tip position (3,) and approach (+x) axis (3,) at q (n,), the (6, n) geometric
    Jacobian written into ``jac``."""
    n = q.shape[0]
    r = base_r.copy()
    p = base_p.copy()
    ax_w = np.zeros((n, 3))
    or_w = np.zeros((n, 3))
    prism = np.zeros(n, np.bool_)
    tmp = np.empty((3, 3))
    for s in range(kinds.shape[0]):
        for i in range(3):
            p[i] += r[i, 0] * o_pos[s, 0] + r[i, 1] * o_pos[s, 1] + r[i, 2] * o_pos[s, 2]
        for i in range(3):
            for j in range(3):
                tmp[i, j] = (
                    r[i, 0] * o_rot[s, 0, j] + r[i, 1] * o_rot[s, 1, j] + r[i, 2] * o_rot[s, 2, j]
                )
        r[:, :] = tmp
        if kinds[s] == FIXED:
            continue
        k = qidx[s]
        a = axes[s]
        aw = np.empty(3)
        for i in range(3):
            aw[i] = r[i, 0] * a[0] + r[i, 1] * a[1] + r[i, 2] * a[2]
        ax_w[k] = aw
        or_w[k] = p
        if kinds[s] == PRISMATIC:
            prism[k] = True
            for i in range(3):
                p[i] += q[k] * aw[i]
        else:
            # Rodrigues, R = I + sin K + (1 - cos) K^2, then r = r @ R
            c, sn = np.cos(q[k]), np.sin(q[k])
            v = 1.0 - c
            x, y, z = a[0], a[1], a[2]
            rot = np.empty((3, 3))
            rot[0, 0] = c + x * x * v
            rot[0, 1] = x * y * v - z * sn
            rot[0, 2] = x * z * v + y * sn
            rot[1, 0] = y * x * v + z * sn
            rot[1, 1] = c + y * y * v
            rot[1, 2] = y * z * v - x * sn
            rot[2, 0] = z * x * v - y * sn
            rot[2, 1] = z * y * v + x * sn
            rot[2, 2] = c + z * z * v
            for i in range(3):
                for j in range(3):
                    tmp[i, j] = r[i, 0] * rot[0, j] + r[i, 1] * rot[1, j] + r[i, 2] * rot[2, j]
            r[:, :] = tmp
    for k in range(n):
        aw = ax_w[k]
        if prism[k]:
            for i in range(3):
                jac[i, k] = aw[i]
                jac[3 + i, k] = 0.0
        else:
            d0, d1, d2 = p[0] - or_w[k, 0], p[1] - or_w[k, 1], p[2] - or_w[k, 2]
            jac[0, k] = aw[1] * d2 - aw[2] * d1
            jac[1, k] = aw[2] * d0 - aw[0] * d2
            jac[2, k] = aw[0] * d1 - aw[1] * d0
            for i in range(3):
                jac[3 + i, k] = aw[i]
    return p, r[:, 0].copy()


@njit(cache=True)
def fk_jacobian(q, base_r, base_p, kinds, o_rot, o_pos, axes, qidx):
    """Tip positions (B,3), approach axes (B,3) and Jacobians (B,6,n) at q (B,n)."""
    b, n = q.shape
    pos = np.empty((b, 3))
    ax = np.empty((b, 3))
    jac = np.empty((b, 6, n))
    for s in range(b):
        p, x = _fk_jac(q[s], base_r, base_p, kinds, o_rot, o_pos, axes, qidx, jac[s])
        pos[s] = p
        ax[s] = x
    return pos, ax, jac


@njit(cache=True)
def _chol_solve(a, b):
    """x with a x = b for a symmetric positive definite (6, 6) a (J J^T + damping^2 I)."""
    m = a.shape[0]
    low = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                low[i, i] = np.sqrt(s)
            else:
                low[i, j] = s / low[j, j]
    y = np.empty(m)
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= low[i, k] * y[k]
        y[i] = s / low[i, i]
    x = np.empty(m)
    for i in range(m - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, m):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]
    return x


@njit(cache=True)
def dls_ik(
    seeds,
    lower,
    upper,
    target,
    approach,
    base_r,
    base_p,
    kinds,
    o_rot,
    o_pos,
    axes,
    qidx,
    pos_tol,
    axis_tol,
    max_iter,
    damping,
    max_step,
    stall_window,
    stall_gain,
):
    """Damped least squares from every seed in lock step (the semantics of
    ``FetchKinematics.ik``): stop at the first iteration where any seed is within
    ``pos_tol`` m and ``axis_tol`` rad, or when the best seed's error has stalled. Returns
    (q (S,n), done (S,), position errors (S,), axis errors (S,), iterations)."""
    s_n, n = seeds.shape
    q = np.empty((s_n, n))
    for s in range(s_n):
        for k in range(n):
            q[s, k] = min(max(seeds[s, k], lower[k]), upper[k])
    jac = np.empty((6, n))
    jacs = np.empty((s_n, 6, n))
    errs = np.empty((s_n, 6))
    pos_err = np.empty(s_n)
    ang = np.empty(s_n)
    done = np.zeros(s_n, np.bool_)
    best = np.empty(max_iter)
    it = 0
    lam2 = damping * damping
    while it < max_iter:
        it += 1
        any_done = False
        b = np.inf
        for s in range(s_n):
            p, x = _fk_jac(q[s], base_r, base_p, kinds, o_rot, o_pos, axes, qidx, jac)
            jacs[s] = jac
            e0, e1, e2 = target[0] - p[0], target[1] - p[1], target[2] - p[2]
            errs[s, 0], errs[s, 1], errs[s, 2] = e0, e1, e2
            # the axis error has no component along the axis: the roll stays free
            errs[s, 3] = x[1] * approach[2] - x[2] * approach[1]
            errs[s, 4] = x[2] * approach[0] - x[0] * approach[2]
            errs[s, 5] = x[0] * approach[1] - x[1] * approach[0]
            pos_err[s] = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            dot = x[0] * approach[0] + x[1] * approach[1] + x[2] * approach[2]
            ang[s] = np.arccos(min(1.0, max(-1.0, dot)))
            done[s] = pos_err[s] < pos_tol and ang[s] < axis_tol
            any_done = any_done or done[s]
            b = min(b, pos_err[s] + 0.1 * ang[s])
        if any_done:
            break
        best[it - 1] = b
        if it > stall_window and b >= stall_gain * best[it - 1 - stall_window]:
            break
        for s in range(s_n):
            jm = jacs[s]
            a = np.empty((6, 6))
            for i in range(6):
                for j in range(i + 1):
                    acc = 0.0
                    for k in range(n):
                        acc += jm[i, k] * jm[j, k]
                    a[i, j] = acc
                    a[j, i] = acc
                a[i, i] += lam2
            y = _chol_solve(a, errs[s])
            dq = np.zeros(n)
            for k in range(n):
                for i in range(6):
                    dq[k] += jm[i, k] * y[i]
            big = 1e-12
            for k in range(n):
                big = max(big, abs(dq[k]))
            scale = min(1.0, max_step / big)
            for k in range(n):
                q[s, k] = min(max(q[s, k] + dq[k] * scale, lower[k]), upper[k])
    return q, done, pos_err, ang, it
