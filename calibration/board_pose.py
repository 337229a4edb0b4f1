"""The pose of a calibration board in a calibrated camera's frame, with its uncertainty,
optionally refined with a registered depth image.

Image only: ``solvePnP`` with IPPE (both planar solutions tried), then
``solvePnPRefineLM``. The covariance is ``s^2 (J^T J)^-1`` with ``J`` the Jacobian of the
reprojections with respect to a small rotation about the camera axes and a translation,
and ``s^2`` the residual variance (sum of squared residuals over 2N - 6).

With depth: the depth pixels inside the detected board region are back-projected, a
plane is fitted robustly (Huber-weighted, then a 3.5-sigma cut), and the pose is the
joint weighted least squares of the reprojections (weight ``1 / s``) and the depth
residuals ``z_measured - z_board_plane`` along each pixel's ray (weight
``1 / depth_sigma(z)``). The default depth noise is the twin's structured-light model
(:meth:`sim.depth_model.CarmineDepthConfig.sigma_measured`: Nguyen et al. 2012 axial
noise ``1.2 mm + 1.9 mm (z - 0.4)^2`` plus 1/8-pixel disparity quantisation at a 75 mm
baseline), about 2.7 mm at 1.2 m. Depth pixels are treated as independent, which the
twin's model is; a real sensor's depth is correlated over a few pixels and its scale may
be off by a fraction of a percent, so the depth term can only be trusted as far as the
depth camera's own calibration (``depth_offset`` shows how far the depth plane and the
image-only pose disagree).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.boards import Board
from calibration.detect import Detection, detect
from calibration.errors import CalibrationInputError, DetectionError


@dataclass(frozen=True, eq=False)
class BoardPose:
    """A board's pose in the camera (OpenCV) frame and its 1-sigma uncertainty."""

    cam_T_board: np.ndarray  #: (4,4), m
    sigma_translation: np.ndarray  #: (3,) m, along the camera's x, y, z
    sigma_rotation: np.ndarray  #: (3,) rad, small rotations about the camera's x, y, z
    rms_px: float  #: reprojection RMS of the board points (px)
    n_points: int  #: board points used
    used_depth: bool  #: whether the depth term entered the pose
    #: (6,6) covariance of (rotation about camera x y z in rad, translation in m)
    covariance: np.ndarray
    n_depth_points: int = 0  #: depth pixels used (inliers of the plane fit)
    depth_rms: float = 0.0  #: m, RMS of the depth residuals at the final pose
    #: m, the depth plane's distance from the image-only board plane at the board points'
    #: centre, along the board normal (positive: depth sees the board farther away)
    depth_offset: float = 0.0
    #: what became of the depth: "not given", "used", or why it was not used
    depth_status: str = "not given"


def _skew(v: np.ndarray) -> np.ndarray:
    """(N,3,3) cross-product matrices of (N,3) vectors."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], -1),
            np.stack([v[:, 2], z, -v[:, 0]], -1),
            np.stack([-v[:, 1], v[:, 0], z], -1),
        ],
        1,
    )


def _reprojection(R, t, obj, img, K, dist):
    """Residuals (2N,) px and Jacobian (2N,6) w.r.t. (left rotation, translation)."""
    pc = obj @ R.T + t
    proj, jac = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), K, dist)
    r = (proj.reshape(-1, 2) - img).ravel()
    Jp = jac[:, 3:6].reshape(-1, 2, 3)  # d uv / d p_cam
    Jr = np.einsum("nij,njk->nik", Jp, -_skew(pc - t))  # d p / d theta = -[R X]x
    return r, np.concatenate([Jr, Jp], axis=2).reshape(-1, 6)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(w, np.float64).reshape(3))[0]


def _pnp(det: Detection, K, dist) -> tuple[np.ndarray, np.ndarray, float]:
    """IPPE (both solutions) + LM refinement: the best (R, t, rms)."""
    obj = det.object_points.astype(np.float64)
    img = det.image_points.astype(np.float64)
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if n == 0:
        raise DetectionError(
            "board pose: PnP found no solution for the detected points; check K and the board"
        )
    best = None
    for rv, tv in zip(rvecs, tvecs, strict=True):
        rv, tv = cv2.solvePnPRefineLM(obj, img, K, dist, rv.copy(), tv.copy())
        R, t = _rodrigues(rv), tv.ravel()
        if (obj @ R.T + t)[:, 2].min() <= 0:
            continue
        r, _ = _reprojection(R, t, obj, img, K, dist)
        rms = float(np.sqrt(np.mean(r.reshape(-1, 2) ** 2 * 2)))
        if best is None or rms < best[2]:
            best = (R, t, rms)
    if best is None:
        raise DetectionError("board pose: every PnP solution puts the board behind the camera")
    return best


def default_depth_sigma(z: np.ndarray) -> np.ndarray:
    """The twin's structured-light depth noise (m) at depth ``z`` (m), facing the camera."""
    from sim.depth_model import CarmineDepthConfig

    return CarmineDepthConfig().sigma_measured(np.asarray(z, np.float64))


def _board_mask(det: Detection, shape: tuple[int, int], erode_px: int = 2) -> np.ndarray:
    hull = cv2.convexHull(det.image_points.astype(np.float32)).astype(np.int32)
    mask = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    if erode_px > 0:
        mask = cv2.erode(mask, np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8))
    return mask.astype(bool)


def _plane_fit(q: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Robust plane (unit normal n towards +z, offset d with n.q = d) through points q
    (M,3), residuals scaled by ``sigma``: Huber IRLS, then inliers within 3.5 sigma."""
    w = 1.0 / sigma**2
    inl = np.ones(len(q), bool)
    for it in range(8):
        ww = w * inl
        c = (ww[:, None] * q).sum(0) / ww.sum()
        A = (q - c) * np.sqrt(ww)[:, None]
        n = np.linalg.svd(A, full_matrices=False)[2][-1]
        n = n if n[2] > 0 else -n
        r = ((q - c) @ n) / sigma
        s = max(1.4826 * np.median(np.abs(r[inl])), 1e-9) if it < 4 else 1.0
        a = np.abs(r) / s
        w = np.where(a <= 1.5, 1.0, 1.5 / np.maximum(a, 1e-12)) / sigma**2
        if it >= 4:
            inl = np.abs(r) < 3.5
    return n, float(n @ c), inl


def estimate_board_pose(
    image: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray | None,
    board: Board,
    depth: np.ndarray | None = None,
    depth_sigma: Callable[[np.ndarray], np.ndarray] | None = None,
    *,
    detection: Detection | None = None,
    min_points: int = 4,
    min_depth_points: int = 50,
    depth_gate: float = 5.0,
) -> BoardPose:
    """The pose of ``board`` seen in ``image`` by a camera with intrinsics ``K`` (3,3) px
    and distortion ``dist`` (OpenCV order, None = none).

    ``depth`` (H,W) float32 m, 0 = no return, registered to ``image`` (same K, dist and
    size), refines the pose with the board plane; ``depth_sigma(z)`` gives the depth noise
    (m) at depth z (m), default :func:`default_depth_sigma`. With fewer than
    ``min_depth_points`` depth pixels on the board, or a depth plane farther than
    ``depth_gate`` sigmas (of the image-only pose, at least 0.5 mm) from the image-only
    board plane (a depth scale error, or depth not registered to the image), the
    image-only pose is returned with ``used_depth`` False and the reason in
    ``depth_status``. ``detection`` skips detecting again.
    """
    K = np.asarray(K, np.float64)
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    det = detection if detection is not None else detect(image, board, min_points=min_points)
    if det.n_points < max(4, min_points):
        raise DetectionError(
            f"too few corners: {det.n_points} board points, need {max(4, min_points)} for a pose"
        )
    obj, img = det.object_points, det.image_points
    R, t, _ = _pnp(det, K, dist)
    r, J = _reprojection(R, t, obj, img, K, dist)
    dof = max(len(r) - 6, 1)
    s2 = float(r @ r) / dof
    JtJ = J.T @ J
    cov = s2 * np.linalg.pinv(JtJ)
    rms = float(np.sqrt(np.mean(r**2) * 2))
    if depth is None:
        return _result(R, t, cov, rms, det.n_points, False)

    depth = np.asarray(depth)
    w, h = det.image_size
    if depth.shape != (h, w):
        raise CalibrationInputError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]}, the image {w}x{h}: pass depth "
            "registered to the colour image"
        )
    sig_fn = depth_sigma or default_depth_sigma
    mask = _board_mask(det, (h, w)) & np.isfinite(depth) & (depth > 0)
    vv, uu = np.nonzero(mask)
    if len(uu) < min_depth_points:
        why = f"too few depth pixels on the board ({len(uu)} < {min_depth_points})"
        return _result(R, t, cov, rms, det.n_points, False, status=why)
    z = depth[vv, uu].astype(np.float64)
    m = cv2.undistortPoints(np.column_stack([uu, vv]).astype(np.float64), K, dist).reshape(-1, 2)
    m = np.column_stack([m, np.ones(len(m))])  # rays with unit z
    sig = np.asarray(sig_fn(z), np.float64) * np.ones_like(z)
    if not np.all(np.isfinite(sig) & (sig > 0)):
        raise CalibrationInputError("depth_sigma(z) must return positive finite noise (m)")
    n_d, d_d, inl = _plane_fit(m * z[:, None], sig)
    if inl.sum() < min_depth_points:
        why = f"too few depth pixels fit the board plane ({inl.sum()} < {min_depth_points})"
        return _result(R, t, cov, rms, det.n_points, False, status=why)
    m, z, sig = m[inl], z[inl], sig[inl]
    # image-only plane vs depth plane at the board points' centre
    centre = obj.mean(0) @ R.T + t
    n_i = R[:, 2]
    ray = centre / np.linalg.norm(centre)
    along = (d_d / (n_d @ ray)) - np.linalg.norm(centre)  # depth-plane hit minus image one
    depth_offset = float(along * abs(n_i @ ray))
    # image-only uncertainty of the board plane there: d centre = -[R c]x theta + dt
    Jc = np.concatenate([-_skew((R @ obj.mean(0))[None])[0], np.eye(3)], axis=1)
    sigma_n = float(np.sqrt(n_i @ Jc @ cov @ Jc.T @ n_i))
    gate = max(depth_gate * sigma_n, 5e-4)
    if abs(depth_offset) > gate:
        why = (
            f"depth plane {depth_offset * 1000:+.1f} mm from the image-only board plane (gate "
            f"{gate * 1000:.1f} mm): depth not used; check the depth scale and registration"
        )
        return _result(
            R, t, cov, rms, det.n_points, False, n_depth=0, depth_offset=depth_offset, status=why
        )

    s_px = np.sqrt(max(s2, 1e-6))
    for _ in range(10):
        r_img, J_img = _reprojection(R, t, obj, img, K, dist)
        r_z, J_z = _depth_residuals(R, t, m, z)
        res = np.concatenate([r_img / s_px, r_z / sig])
        Jw = np.concatenate([J_img / s_px, J_z / sig[:, None]])
        step = np.linalg.lstsq(Jw, -res, rcond=None)[0]
        R = _rodrigues(step[:3]) @ R
        t = t + step[3:]
        if np.linalg.norm(step[:3]) < 1e-10 and np.linalg.norm(step[3:]) < 1e-10:
            break
    r_img, J_img = _reprojection(R, t, obj, img, K, dist)
    r_z, J_z = _depth_residuals(R, t, m, z)
    res = np.concatenate([r_img / s_px, r_z / sig])
    Jw = np.concatenate([J_img / s_px, J_z / sig[:, None]])
    chi2 = float(res @ res) / max(len(res) - 6, 1)
    cov = np.linalg.pinv(Jw.T @ Jw) * max(1.0, chi2)
    rms = float(np.sqrt(np.mean(r_img**2) * 2))
    return _result(
        R,
        t,
        cov,
        rms,
        det.n_points,
        True,
        n_depth=len(z),
        depth_rms=float(np.sqrt(np.mean(r_z**2))),
        depth_offset=depth_offset,
        status="used",
    )


def _depth_residuals(R, t, m, z):
    """z_measured - z_plane along rays ``m`` (unit z) and the Jacobian w.r.t. the pose."""
    n = R[:, 2]
    nm = m @ n
    d = n @ t
    zp = d / nm
    # n' = n + theta x n, t' = t + dt: dz = (theta.(n x t) + n.dt)/nm - zp theta.(n x m)/nm
    dth = np.cross(n, t)[None] / nm[:, None] - zp[:, None] * np.cross(n[None], m) / nm[:, None]
    dt = n[None] / nm[:, None]
    return z - zp, -np.concatenate([dth, dt], axis=1)


def _result(
    R, t, cov, rms, n, used, n_depth=0, depth_rms=0.0, depth_offset=0.0, status="not given"
) -> BoardPose:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    return BoardPose(
        cam_T_board=T,
        sigma_translation=sd[3:].copy(),
        sigma_rotation=sd[:3].copy(),
        rms_px=rms,
        n_points=int(n),
        used_depth=used,
        covariance=cov,
        n_depth_points=int(n_depth),
        depth_rms=depth_rms,
        depth_offset=depth_offset,
        depth_status=status,
    )
