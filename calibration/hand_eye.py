"""Head-camera extrinsics from a tag plate carried by the arm (eye-to-hand calibration).

The head is held still while the arm shows the plate in N poses. Known per pose ``i``: the
tool tip in the base frame, ``base_T_tip[i]`` (forward kinematics), and the plate corners
detected in the image. Unknown: ``base_T_cam`` (the camera in the base frame) and
``tip_T_plate`` (how the plate sits on the cup). A plate corner ``X`` is seen at

    u = project(K, dist, inv(base_T_cam) @ base_T_tip[i] @ tip_T_plate @ X)

:func:`solve_head_camera` starts from OpenCV's closed-form hand-eye solvers, refines both
unknowns jointly on all corners' reprojection errors with a robust loss, drops the poses
that disagree with the rest (a bad FK reading, a misdetection) and solves again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calibration.errors import CalibrationFailure, CalibrationInputError

#: OpenCV's closed-form solvers: ``calibrateHandEye`` (eye-to-hand arrangement) and
#: ``calibrateRobotWorldHandEye``.
INIT_METHODS: dict[str, tuple[str, int]] = {
    "tsai": ("hand_eye", cv2.CALIB_HAND_EYE_TSAI),
    "park": ("hand_eye", cv2.CALIB_HAND_EYE_PARK),
    "horaud": ("hand_eye", cv2.CALIB_HAND_EYE_HORAUD),
    "andreff": ("hand_eye", cv2.CALIB_HAND_EYE_ANDREFF),
    "daniilidis": ("hand_eye", cv2.CALIB_HAND_EYE_DANIILIDIS),
    "shah": ("robot_world", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH),
    "li": ("robot_world", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI),
}
_ROBUST_LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


@dataclass(frozen=True)
class HandEyeConfig:
    """How :func:`solve_head_camera` solves and which poses it drops."""

    min_poses: int = 6
    """Fewest poses accepted. Raise it for a calibration you will rely on; 12-15 is usual."""
    min_rotation_deg: float = 5.0
    """Least rotation spread (deg) of the tip about its second-strongest axis. Below it the
    camera translation is not observable; lower it only for testing."""
    min_corners: int = 4
    """Fewest plate corners per pose (PnP needs 4)."""
    init_method: str = "auto"
    """Initial guess: one of :data:`INIT_METHODS`, or ``auto`` (try all, keep the one with the
    lowest median reprojection error)."""
    refine: bool = True
    """False returns the closed-form initial guess as it is (for comparison)."""
    robust_loss: str = "soft_l1"
    """scipy ``least_squares`` loss; ``linear`` is plain least squares."""
    robust_scale_px: float = 1.0
    """Residual (px) where the robust loss starts to down-weight; about 3x the corner noise."""
    outlier_k: float = 3.0
    """A pose is an outlier when its RMS exceeds ``max(outlier_k * median, outlier_floor_px)``
    (median over the poses still used); the worst are dropped and the solve repeated until no
    pose exceeds it or ``max_drop_fraction`` is reached."""
    outlier_floor_px: float = 1.0
    """Residual (px) below which no pose is dropped, however good the others are."""
    max_drop_fraction: float = 0.3
    """At most this fraction of the poses is dropped (the worst first)."""
    max_nfev: int = 200
    """Iteration limit of each refinement."""

    def __post_init__(self) -> None:
        if self.min_poses < 3:
            raise CalibrationInputError(
                f"HandEyeConfig.min_poses={self.min_poses}: hand-eye needs at least 3 poses"
            )
        if self.min_corners < 4:
            raise CalibrationInputError(
                f"HandEyeConfig.min_corners={self.min_corners}: PnP needs at least 4 corners"
            )
        if self.init_method != "auto" and self.init_method not in INIT_METHODS:
            raise CalibrationInputError(
                f"HandEyeConfig.init_method={self.init_method!r}: use 'auto' or one of "
                + ", ".join(INIT_METHODS)
            )
        if self.robust_loss not in _ROBUST_LOSSES:
            raise CalibrationInputError(
                f"HandEyeConfig.robust_loss={self.robust_loss!r}: use one of "
                + ", ".join(_ROBUST_LOSSES)
            )
        if not 0.0 <= self.max_drop_fraction < 1.0:
            raise CalibrationInputError(
                f"HandEyeConfig.max_drop_fraction={self.max_drop_fraction}: must be in [0, 1)"
            )
        for name in ("robust_scale_px", "outlier_k", "outlier_floor_px"):
            if not getattr(self, name) > 0:
                raise CalibrationInputError(
                    f"HandEyeConfig.{name}={getattr(self, name)}: must be positive"
                )


@dataclass(frozen=True, eq=False)
class PoseObservation:
    """One arm pose and what the head camera saw of the plate in it."""

    base_T_tip: np.ndarray  #: (4,4) tool tip in the base frame, m, from forward kinematics
    image_points: np.ndarray  #: (M,2) px, detected plate corners
    object_points: np.ndarray  #: (M,3) m, the same corners in the plate frame
    name: str = ""  #: for messages and reports (e.g. the image file)

    def __post_init__(self) -> None:
        label = f"pose {self.name!r}" if self.name else "pose"
        t = np.array(self.base_T_tip, dtype=float)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise CalibrationInputError(
                f"{label}: base_T_tip must be a finite 4x4 matrix, got shape {t.shape}"
            )
        r = t[:3, :3]
        if (
            np.abs(r @ r.T - np.eye(3)).max() > 1e-6
            or np.linalg.det(r) < 0
            or np.abs(t[3] - [0, 0, 0, 1]).max() > 1e-9
        ):
            raise CalibrationInputError(
                f"{label}: base_T_tip is not a rigid transform (rotation not orthonormal or "
                "last row not [0, 0, 0, 1]); pass the forward kinematics' 4x4 pose in metres"
            )
        img = np.array(self.image_points, dtype=float)
        obj = np.array(self.object_points, dtype=float)
        # OpenCV's detectors hand out (M,1,2) and (M,1,3)
        img = img[:, 0] if img.ndim == 3 and img.shape[1] == 1 else img
        obj = obj[:, 0] if obj.ndim == 3 and obj.shape[1] == 1 else obj
        if (
            img.ndim != 2
            or img.shape[1] != 2
            or obj.ndim != 2
            or obj.shape[1] != 3
            or obj.shape[0] != img.shape[0]
        ):
            raise CalibrationInputError(
                f"{label}: object_points must be (M,3) matching image_points (M,2); got "
                f"{obj.shape} and {np.shape(self.image_points)}"
            )
        if not (np.all(np.isfinite(img)) and np.all(np.isfinite(obj))):
            raise CalibrationInputError(f"{label}: image or object points hold NaN or inf")
        for a in (t, img, obj):
            a.setflags(write=False)
        object.__setattr__(self, "base_T_tip", t)
        object.__setattr__(self, "image_points", img)
        object.__setattr__(self, "object_points", obj)


@dataclass(frozen=True)
class DroppedPose:
    """A pose left out of the final solve."""

    index: int  #: position in the input
    name: str
    rms_px: float  #: its RMS reprojection residual (px) in the solve that dropped it
    reason: str


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """Solved head-camera extrinsics.

    ``covariance`` is the 6x6 covariance of ``base_T_cam`` as ``[tx, ty, tz, rx, ry, rz]``:
    translation in m, rotation as a small rotation vector (rad) applied on the left, all
    along the base axes. ``sigma_translation`` / ``sigma_rotation`` are its diagonal's roots.
    """

    base_T_cam: np.ndarray  #: (4,4) camera (OpenCV optical frame) in the base frame
    tip_T_plate: np.ndarray  #: (4,4) plate frame in the tool tip frame
    rms_px: float  #: RMS reprojection residual (px, per corner) over the poses used
    per_pose_rms: tuple[float, ...]  #: px, for every input pose in input order
    dropped: tuple[DroppedPose, ...]
    sigma_translation: np.ndarray  #: (3,) m, 1-sigma, base axes
    sigma_rotation: np.ndarray  #: (3,) rad, 1-sigma, base axes
    covariance: np.ndarray  #: (6,6), see the class docstring
    n_poses_used: int
    init_method: str  #: the closed-form solver whose guess was refined
    warnings: tuple[str, ...] = ()  #: e.g. bad poses kept because of max_drop_fraction


def solve_head_camera(
    observations: Sequence[PoseObservation],
    K: np.ndarray,
    dist: np.ndarray | Sequence[float] | None,
    cfg: HandEyeConfig = HandEyeConfig(),
) -> HandEyeResult:
    """Solve ``base_T_cam`` and ``tip_T_plate`` from plate observations in N arm poses.

    Parameters
    ----------
    observations : the poses, in any order; the head must not have moved between them.
    K : (3,3) camera matrix, px.
    dist : OpenCV distortion coefficients (4, 5 or 8 of them; None for none).
    cfg : solver and outlier settings.

    Raises
    ------
    CalibrationInputError : too few poses or corners, bad intrinsics, poses without enough
        rotation variety, or a PnP that fails on a pose.
    CalibrationFailure : no closed-form solver gave a usable initial guess.
    """
    obs = list(observations)
    K, dist = _check_camera(K, dist)
    n = len(obs)
    if n < cfg.min_poses:
        raise CalibrationInputError(
            f"need at least {cfg.min_poses} poses, got {n}; move the arm through more poses "
            "(12-15 with varied tilts are usual)"
        )
    for i, o in enumerate(obs):
        if not isinstance(o, PoseObservation):
            raise CalibrationInputError(
                f"observation {i}: expected a PoseObservation, got {type(o).__name__}"
            )
        if len(o.image_points) < cfg.min_corners:
            raise CalibrationInputError(
                f"pose {_label(o, i)}: {len(o.image_points)} plate corners, need at least "
                f"{cfg.min_corners}; leave the pose out or show more of the plate"
            )
    _check_rotation_variety([o.base_T_tip for o in obs], cfg.min_rotation_deg)

    cam_T_plate = [_plate_pose(o, i, K, dist) for i, o in enumerate(obs)]
    problem = _Problem(obs, K, dist)
    X, Y, method = _initial_guess(obs, cam_T_plate, problem, cfg)

    dropped: list[DroppedPose] = []
    warnings: list[str] = []
    used = np.arange(n)
    if cfg.refine:
        X, Y = problem.refine(X, Y, used, cfg)
        allowed = max(min(int(math.floor(cfg.max_drop_fraction * n)), n - cfg.min_poses), 0)
        # Repeat, as a few bad poses pull the first solve and hide milder ones behind them.
        while True:
            rms = problem.per_pose_rms(X, Y)
            median = float(np.median(rms[used]))
            threshold = max(cfg.outlier_k * median, cfg.outlier_floor_px)
            bad = [int(i) for i in used[np.argsort(-rms[used])] if rms[i] > threshold]
            room = allowed - len(dropped)
            if not bad[:room]:
                warnings = [
                    f"pose {_label(obs[i], i)}: RMS {rms[i]:.2f} px > threshold "
                    f"{threshold:.2f} px but kept (at most {allowed} of {n} poses may be "
                    "dropped); check its forward kinematics and detection"
                    for i in bad
                ]
                break
            for i in bad[:room]:
                dropped.append(
                    DroppedPose(
                        i,
                        obs[i].name,
                        float(rms[i]),
                        f"RMS {rms[i]:.2f} px > threshold {threshold:.2f} px "
                        f"(max({cfg.outlier_k:g} x median {median:.2f}, "
                        f"{cfg.outlier_floor_px:g}))",
                    )
                )
            used = np.array(sorted(set(range(n)) - {d.index for d in dropped}))
            _check_rotation_variety([obs[i].base_T_tip for i in used], cfg.min_rotation_deg)
            X, Y = problem.refine(X, Y, used, cfg)

    rms = problem.per_pose_rms(X, Y)
    r = problem.residuals_at(X, Y, used)
    cov = problem.covariance(X, Y, used)
    return HandEyeResult(
        base_T_cam=X,
        tip_T_plate=Y,
        rms_px=float(np.sqrt(np.mean(np.sum(r.reshape(-1, 2) ** 2, axis=1)))),
        per_pose_rms=tuple(float(v) for v in rms),
        dropped=tuple(dropped),
        sigma_translation=np.sqrt(np.diag(cov)[:3]),
        sigma_rotation=np.sqrt(np.diag(cov)[3:]),
        covariance=cov,
        n_poses_used=len(used),
        init_method=method,
        warnings=tuple(warnings),
    )


# --- checks --------------------------------------------------------------------------------


def _label(o: PoseObservation, i: int) -> str:
    return f"{i} ({o.name!r})" if o.name else str(i)


def _check_camera(K, dist) -> tuple[np.ndarray, np.ndarray]:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CalibrationInputError(f"K must be a finite 3x3 camera matrix, got shape {K.shape}")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
        raise CalibrationInputError(
            "K must have positive fx, fy and last row [0, 0, 1]; pass the intrinsics' K (px)"
        )
    d = np.zeros(0) if dist is None else np.asarray(dist, dtype=float).ravel()
    if d.size not in (0, 4, 5, 8) or not np.all(np.isfinite(d)):
        raise CalibrationInputError(
            f"dist must hold 0, 4, 5 or 8 finite OpenCV coefficients, got {d.size}"
        )
    return K, d


def _check_rotation_variety(base_T_tips: Sequence[np.ndarray], min_deg: float) -> None:
    """Refuse poses whose tip rotations do not span two axes by ``min_deg`` at least: with
    one rotation axis (or none) the camera position along it is not observable."""
    r = np.array([t[:3, :3] for t in base_T_tips])
    rel = Rotation.from_matrix(np.einsum("ji,njk->nik", r[0], r[1:])).as_rotvec()
    s = np.linalg.svd(rel, compute_uv=False) / math.sqrt(len(rel)) if len(rel) else [0, 0]
    spread = np.degrees(s[:2])
    if spread[1] < min_deg:
        what = (
            "all poses have nearly the same rotation"
            if spread[0] < min_deg
            else "the poses rotate about one axis only"
        )
        raise CalibrationInputError(
            f"the poses lack rotation variety: {what} (RMS spread {spread[0]:.1f} deg and "
            f"{spread[1]:.1f} deg about the two strongest axes; need >= {min_deg:g} deg on "
            "both), so the camera position is unobservable; tilt the plate about two "
            "different axes (+-20-30 deg) between poses"
        )


# --- initial guess ---------------------------------------------------------------------------


def _plate_pose(o: PoseObservation, i: int, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """cam_T_plate of one pose by PnP (IPPE for a flat plate), refined by Levenberg-Marquardt."""
    obj, img = o.object_points, o.image_points
    centred = obj - obj.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    planar = sv[2] <= 1e-6 * max(sv[0], 1e-12)
    flags = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_ITERATIVE
    if not planar and len(obj) < 6:
        flags = cv2.SOLVEPNP_SQPNP
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=flags)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    except cv2.error as e:
        raise CalibrationInputError(
            f"pose {_label(o, i)}: PnP failed ({e.err}); check its corners and object points"
        ) from None
    if not ok or not np.all(np.isfinite(tvec)) or tvec[2, 0] <= 0:
        raise CalibrationInputError(
            f"pose {_label(o, i)}: PnP found no plate pose in front of the camera; check its "
            "corners and object points (metres, plate frame)"
        )
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return t


def _rt(ts: Sequence[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    return [t[:3, :3].copy() for t in ts], [t[:3, 3:4].copy() for t in ts]


def _to_T(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = np.ravel(t)
    return out


def _closed_form(
    method: str, base_T_tip: list[np.ndarray], cam_T_plate: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    kind, flag = INIT_METHODS[method]
    tip_T_base = [np.linalg.inv(t) for t in base_T_tip]
    if kind == "hand_eye":
        # Eye-to-hand: with the inverse robot poses as "gripper2base", OpenCV's constant
        # base_T_target = base_T_gripper[i] @ gripper_T_cam @ cam_T_target[i] becomes
        # tip_T_plate = tip_T_base[i] @ base_T_cam @ cam_T_plate[i]: "cam2gripper" is base_T_cam.
        r, t = cv2.calibrateHandEye(*_rt(tip_T_base), *_rt(cam_T_plate), method=flag)
        X = _to_T(r, t)
        ys = [b @ X @ c for b, c in zip(tip_T_base, cam_T_plate, strict=True)]
        Y = _to_T(
            Rotation.from_matrix([y[:3, :3] for y in ys]).mean().as_matrix(),
            np.mean([y[:3, 3] for y in ys], axis=0),
        )
    else:
        # OpenCV solves cTw @ wTb = cTg @ gTb; ours is plate_T_cam @ cam_T_base =
        # plate_T_tip @ tip_T_base, so its "camera" is our plate and its "world" our camera.
        plate_T_cam = [np.linalg.inv(c) for c in cam_T_plate]
        r_wb, t_wb, r_cg, t_cg = cv2.calibrateRobotWorldHandEye(
            *_rt(plate_T_cam), *_rt(tip_T_base), method=flag
        )
        X = np.linalg.inv(_to_T(r_wb, t_wb))
        Y = np.linalg.inv(_to_T(r_cg, t_cg))
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise CalibrationFailure(f"{method}: no finite solution")
    return X, Y


def _initial_guess(obs, cam_T_plate, problem: _Problem, cfg: HandEyeConfig):
    base_T_tip = [o.base_T_tip for o in obs]
    methods = list(INIT_METHODS) if cfg.init_method == "auto" else [cfg.init_method]
    best, errors = None, []
    for m in methods:
        try:
            with np.errstate(all="ignore"):  # a degenerate method's NaNs are handled below
                X, Y = _closed_form(m, base_T_tip, cam_T_plate)
        except (cv2.error, CalibrationFailure, np.linalg.LinAlgError, ValueError) as e:
            errors.append(f"{m}: {e}")
            continue
        with np.errstate(all="ignore"):
            score = float(np.median(problem.per_pose_rms(X, Y)))
        if not np.isfinite(score):
            errors.append(f"{m}: no finite solution")
            continue
        if best is None or score < best[0]:
            best = (score, X, Y, m)
    if best is None:
        raise CalibrationFailure(
            "no closed-form hand-eye solver gave an initial guess ("
            + "; ".join(errors)
            + "); check that base_T_tip and the detections belong to the same poses"
        )
    return best[1], best[2], best[3]


# --- refinement ---------------------------------------------------------------------------------


def _project(K: np.ndarray, dist: np.ndarray, p: np.ndarray) -> np.ndarray:
    """OpenCV's pinhole + radial/tangential (rational for 8 coefficients) projection."""
    k = np.zeros(8)
    k[: dist.size] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    z = np.maximum(p[:, 2], 1e-9)  # points behind the camera only arise in bad iterates
    x, y = p[:, 0] / z, p[:, 1] / z
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


def _perturb(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(d[3:]).as_matrix() @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + d[:3]
    return out


class _Problem:
    """All corners of all poses, stacked, and the reprojection residuals over them.

    Parameters are small increments ``[dt_X, dw_X, dt_Y, dw_Y]`` about a reference
    (X, Y) = (base_T_cam, tip_T_plate): ``R <- exp(dw) R``, ``t <- t + dt``.
    """

    def __init__(self, obs: Sequence[PoseObservation], K: np.ndarray, dist: np.ndarray):
        self.K, self.dist, self.n = K, dist, len(obs)
        self.pose = np.concatenate([np.full(len(o.image_points), i) for i, o in enumerate(obs)])
        self.obj = np.concatenate([o.object_points for o in obs])
        self.img = np.concatenate([o.image_points for o in obs])
        self.B = np.array([o.base_T_tip for o in obs])

    def _residuals(self, X, Y, mask) -> np.ndarray:
        obj, idx = self.obj[mask], self.pose[mask]
        tip = obj @ Y[:3, :3].T + Y[:3, 3]
        base = np.einsum("nij,nj->ni", self.B[idx, :3, :3], tip) + self.B[idx, :3, 3]
        cam = (base - X[:3, 3]) @ X[:3, :3]
        return (_project(self.K, self.dist, cam) - self.img[mask]).ravel()

    def _mask(self, used: np.ndarray) -> np.ndarray:
        return np.isin(self.pose, used)

    def residuals_at(self, X, Y, used) -> np.ndarray:
        return self._residuals(X, Y, self._mask(used))

    def per_pose_rms(self, X, Y) -> np.ndarray:
        r2 = np.sum(self._residuals(X, Y, slice(None)).reshape(-1, 2) ** 2, axis=1)
        return np.sqrt(np.bincount(self.pose, r2, self.n) / np.bincount(self.pose, None, self.n))

    def _fun(self, X0, Y0, mask):
        def f(d):
            return self._residuals(_perturb(X0, d[:6]), _perturb(Y0, d[6:]), mask)

        return f

    def refine(self, X0, Y0, used, cfg: HandEyeConfig) -> tuple[np.ndarray, np.ndarray]:
        f = self._fun(X0, Y0, self._mask(used))
        sol = least_squares(
            f,
            np.zeros(12),
            loss=cfg.robust_loss,
            f_scale=cfg.robust_scale_px,
            max_nfev=cfg.max_nfev,
            x_scale=np.full(12, 1e-2),
        )
        return _perturb(X0, sol.x[:6]), _perturb(Y0, sol.x[6:])

    def covariance(self, X, Y, used) -> np.ndarray:
        """Gauss-Newton covariance of the X increments: s^2 (J^T J)^-1, J by central
        differences, s^2 the residual variance per coordinate."""
        f = self._fun(X, Y, self._mask(used))
        r0 = f(np.zeros(12))
        h = 1e-6
        eye = np.eye(12) * h
        J = np.stack([(f(e) - f(-e)) / (2 * h) for e in eye], axis=1)
        jtj = J.T @ J
        w = np.linalg.eigvalsh(jtj)
        if w[0] <= 1e-12 * w[-1]:
            raise CalibrationInputError(
                "the poses lack rotation variety: the camera pose is unobservable from them "
                "(singular normal equations); tilt the plate about two different axes"
            )
        dof = max(r0.size - 12, 1)
        s2 = float(r0 @ r0) / dof
        return s2 * np.linalg.inv(jtj)[:6, :6]
