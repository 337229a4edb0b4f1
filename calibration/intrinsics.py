"""Camera intrinsics from views of a calibration board (``cv2.calibrateCamera``), with
each unusable view refused for a stated reason, and pictures of what was detected and
where in the image the corners fell."""

from __future__ import annotations

import colorsys
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.boards import Board
from calibration.detect import Detection, detect, to_gray
from calibration.errors import CalibrationInputError, DetectionError


@dataclass(frozen=True)
class IntrinsicsConfig:
    """What makes a view usable, and which distortion terms are estimated."""

    #: fewer board corners than this in a view refuses it; raise it for a big board
    min_corners: int = 12
    #: a view whose board region has a Laplacian variance (grey levels^2, see
    #: :func:`sharpness`) below this is refused as blurred. Tuned on synthetic 640x480
    #: views of a 7x5 ChArUco board at 0.45-0.8 m (black 0 / white 255, noise sigma 2 grey
    #: levels, which alone gives 80): sharp (blur sigma 0.6 px) 2400-4800, blur sigma 1 px
    #: 700-1600, 1.5 px 330-530, 2 px 200-240; beyond ~2.5 px the board is not detected.
    #: Lower it for low-contrast prints or a soft lens, raise it for a noisy sensor.
    blur_threshold: float = 300.0
    #: a view whose board pose is within both of these of an accepted view's pose adds
    #: nothing (near-duplicate) and is refused; m and rad
    duplicate_translation: float = 0.02
    duplicate_rotation: float = float(np.radians(3.0))
    #: fewer accepted views than this refuses the calibration
    min_views: int = 6
    #: keep k3 at 0 (recommended unless the lens is wide angle and the views cover the corners)
    fix_k3: bool = False
    #: keep p1 = p2 = 0 (tangential distortion)
    zero_tangential: bool = False

    def __post_init__(self):
        if self.min_corners < 4:
            raise CalibrationInputError("IntrinsicsConfig.min_corners must be at least 4")
        if self.min_views < 3:
            raise CalibrationInputError("IntrinsicsConfig.min_views must be at least 3")
        if self.blur_threshold < 0 or self.duplicate_translation < 0 or self.duplicate_rotation < 0:
            raise CalibrationInputError("IntrinsicsConfig thresholds must not be negative")

    @property
    def flags(self) -> int:
        f = 0
        if self.fix_k3:
            f |= cv2.CALIB_FIX_K3
        if self.zero_tangential:
            f |= cv2.CALIB_ZERO_TANGENT_DIST
        return f


@dataclass(frozen=True, eq=False)
class IntrinsicsResult:
    """A calibration: ``K`` (3,3) px, ``dist`` (5,) OpenCV order k1 k2 p1 p2 k3."""

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]  #: (width, height) px
    rms: float  #: px, reprojection RMS over all accepted views' points
    per_view_rms: dict[str, float]  #: px, per accepted view
    accepted: tuple[str, ...]
    refused: dict[str, str]  #: view name -> reason
    cam_T_board: dict[str, np.ndarray]  #: (4,4) per accepted view, m
    detections: dict[str, Detection] = field(repr=False)  #: per accepted view
    #: 1-sigma of (fx, fy, cx, cy) px from the solver's covariance
    sigma_K: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @property
    def coverage(self) -> float:
        """Fraction of the image's cells (8 x 6 grid) holding a detected corner."""
        return coverage_fraction(self.detections.values(), self.image_size)

    def camera_intrinsics(self):
        """As :class:`sim.camera.CameraIntrinsics` (pinhole part)."""
        from sim.camera import CameraIntrinsics

        w, h = self.image_size
        K = self.K
        return CameraIntrinsics(
            w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        )


def sharpness(image: np.ndarray, detection: Detection) -> float:
    """Variance of the Laplacian (grey levels^2, 3x3 kernel) over the board's region: the
    convex hull of the detected points. Falls with blur roughly as 1 / sigma_blur^3."""
    gray = to_gray(image)
    lap = cv2.Laplacian(gray, cv2.CV_64F, ksize=1)
    hull = cv2.convexHull(detection.image_points.astype(np.float32)).astype(np.int32)
    mask = np.zeros(gray.shape, np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    vals = lap[mask.astype(bool)]
    return float(vals.var()) if vals.size > 8 else 0.0


def _pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    return T


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def _calibrate(dets: Sequence[Detection], size, cfg: IntrinsicsConfig, extended: bool = False):
    obj = [d.object_points.astype(np.float32) for d in dets]
    img = [d.image_points.astype(np.float32).reshape(-1, 1, 2) for d in dets]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    try:
        if extended:
            return cv2.calibrateCameraExtended(
                obj, img, size, None, None, flags=cfg.flags, criteria=crit
            )
        return cv2.calibrateCamera(obj, img, size, None, None, flags=cfg.flags, criteria=crit)
    except cv2.error as e:
        msg = str(e).strip().splitlines()[-1]
        raise CalibrationInputError(
            f"the solver failed on {len(dets)} views ({msg}); take views at more varied "
            "angles (tilt the board 20-40 deg) and distances"
        ) from None


def calibrate_intrinsics(
    views: Sequence[tuple[str, np.ndarray]],
    board: Board,
    cfg: IntrinsicsConfig = IntrinsicsConfig(),
) -> IntrinsicsResult:
    """Calibrate one camera from ``(name, image)`` views of ``board``.

    A view is refused, with its reason in ``refused``, when the board is not detected (the
    detection error), has fewer than ``cfg.min_corners`` corners, is blurred, or repeats
    the board pose of an accepted view. Raises :class:`CalibrationInputError` when the
    images differ in size, names repeat, or fewer than ``cfg.min_views`` views are left.
    """
    views = list(views)
    names = [n for n, _ in views]
    dup = sorted(n for n, c in Counter(names).items() if c > 1)
    if dup:
        raise CalibrationInputError(f"view names repeat: {dup}; give every view its own name")
    if not views:
        raise CalibrationInputError(f"no views given: pass at least {cfg.min_views} images")
    sizes = {n: (int(im.shape[1]), int(im.shape[0])) for n, im in views}
    common, _ = Counter(sizes.values()).most_common(1)[0]
    odd = {n: s for n, s in sizes.items() if s != common}
    if odd:
        listed = ", ".join(f"{n} ({s[0]}x{s[1]})" for n, s in odd.items())
        raise CalibrationInputError(
            f"images differ in size: most are {common[0]}x{common[1]}, the odd ones are "
            f"{listed}; calibrate one camera mode (resolution) at a time"
        )

    refused: dict[str, str] = {}
    candidates: list[tuple[str, Detection]] = []
    for name, image in views:
        try:
            det = detect(image, board, min_points=cfg.min_corners)
        except DetectionError as e:
            refused[name] = str(e)
            continue
        s = sharpness(image, det)
        if s < cfg.blur_threshold:
            refused[name] = (
                f"blurred: sharpness {s:.0f} below {cfg.blur_threshold:.0f} (variance of the "
                "Laplacian over the board); hold camera and board still and in focus"
            )
            continue
        candidates.append((name, det))

    def too_few(n_left: int) -> CalibrationInputError:
        lines = "; ".join(f"{n}: {r}" for n, r in refused.items()) or "none"
        return CalibrationInputError(
            f"only {n_left} usable view(s) of {len(views)}, need {cfg.min_views}; refused: "
            f"{lines}. Take more views of the whole board at varied angles and distances"
        )

    if len(candidates) < cfg.min_views:
        raise too_few(len(candidates))

    # first pass on all candidates gives every view's board pose for the duplicate check
    _, _, _, rvecs, tvecs = _calibrate([d for _, d in candidates], common, cfg)
    kept: list[tuple[str, Detection, np.ndarray]] = []
    for (name, det), r, t in zip(candidates, rvecs, tvecs, strict=True):
        T = _pose(r, t)
        for other, _, To in kept:
            dt = float(np.linalg.norm(T[:3, 3] - To[:3, 3]))
            da = _rotation_angle(T[:3, :3], To[:3, :3])
            if dt < cfg.duplicate_translation and da < cfg.duplicate_rotation:
                refused[name] = (
                    f"near-duplicate of {other}: board pose within {dt * 100:.1f} cm and "
                    f"{np.degrees(da):.1f} deg of it (limits {cfg.duplicate_translation * 100:g} "
                    f"cm, {np.degrees(cfg.duplicate_rotation):g} deg); move the board between views"
                )
                break
        else:
            kept.append((name, det, T))
    if len(kept) < cfg.min_views:
        raise too_few(len(kept))

    dets = [d for _, d, _ in kept]
    rms, K, dist, rvecs, tvecs, std_in, _, per_view = _calibrate(dets, common, cfg, extended=True)
    accepted = tuple(n for n, _, _ in kept)
    std = np.asarray(std_in, np.float64).ravel()
    return IntrinsicsResult(
        K=np.asarray(K, np.float64),
        dist=np.asarray(dist, np.float64).ravel()[:5],
        image_size=common,
        rms=float(rms),
        per_view_rms={n: float(e) for n, e in zip(accepted, np.ravel(per_view), strict=True)},
        accepted=accepted,
        refused=refused,
        cam_T_board={n: _pose(r, t) for n, r, t in zip(accepted, rvecs, tvecs, strict=True)},
        detections=dict(zip(accepted, dets, strict=True)),
        sigma_K=tuple(float(v) for v in std[:4]),
    )


def _as_detections(src) -> list[Detection]:
    if isinstance(src, IntrinsicsResult):
        return list(src.detections.values())
    if isinstance(src, Detection):
        return [src]
    if isinstance(src, Mapping):
        return list(src.values())
    return list(src)


def _cells_hit(dets: Iterable[Detection], size, grid) -> np.ndarray:
    w, h = size
    gx, gy = grid
    hit = np.zeros((gy, gx), bool)
    for d in dets:
        p = d.image_points
        cx = np.clip((p[:, 0] + 0.5) * gx / w, 0, gx - 1).astype(int)
        cy = np.clip((p[:, 1] + 0.5) * gy / h, 0, gy - 1).astype(int)
        inside = (p[:, 0] > -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] > -0.5) & (p[:, 1] < h - 0.5)
        hit[cy[inside], cx[inside]] = True
    return hit


def coverage_fraction(
    detections, size: tuple[int, int] | None = None, grid: tuple[int, int] = (8, 6)
) -> float:
    """Fraction of the image's ``grid`` (cols, rows) cells that hold a detected corner."""
    dets = _as_detections(detections)
    if size is None:
        if not dets:
            return 0.0
        size = dets[0].image_size
    return float(_cells_hit(dets, size, grid).mean())


def _colours(n: int) -> list[tuple[int, int, int]]:
    out = []
    for k in range(max(n, 1)):
        r, g, b = colorsys.hsv_to_rgb((k * 0.618034) % 1.0, 0.85, 0.95)
        out.append((int(b * 255), int(g * 255), int(r * 255)))
    return out


def coverage_image(
    detections, size: tuple[int, int] | None = None, grid: tuple[int, int] = (8, 6)
) -> np.ndarray:
    """A BGR (h, w, 3) picture of where corners fell: covered grid cells shaded green, the
    rest dark, one dot colour per view, and the covered fraction written on it.
    ``detections``: an :class:`IntrinsicsResult`, a Detection, or a list / dict of them."""
    dets = _as_detections(detections)
    if size is None:
        if not dets:
            raise CalibrationInputError("coverage_image: no detections and no size given")
        size = dets[0].image_size
    w, h = int(size[0]), int(size[1])
    gx, gy = grid
    hit = _cells_hit(dets, (w, h), grid)
    img = np.full((h, w, 3), 40, np.uint8)
    xs = np.linspace(0, w, gx + 1).round().astype(int)
    ys = np.linspace(0, h, gy + 1).round().astype(int)
    for j in range(gy):
        for i in range(gx):
            if hit[j, i]:
                img[ys[j] : ys[j + 1], xs[i] : xs[i + 1]] = (60, 110, 60)
    for x in xs:
        cv2.line(img, (min(int(x), w - 1), 0), (min(int(x), w - 1), h - 1), (90, 90, 90), 1)
    for y in ys:
        cv2.line(img, (0, min(int(y), h - 1)), (w - 1, min(int(y), h - 1)), (90, 90, 90), 1)
    r = max(2, round(min(w, h) / 240))
    for d, c in zip(dets, _colours(len(dets)), strict=False):
        for p in d.image_points:
            cv2.circle(img, (int(round(p[0])), int(round(p[1]))), r, c, -1, cv2.LINE_AA)
    text = f"covered {100 * hit.mean():.0f}% of {gx}x{gy} cells, {len(dets)} views"
    scale = max(0.4, min(w, h) / 800)
    cv2.putText(
        img,
        text,
        (8, int(24 * scale / 0.6)),
        cv2.FONT_HERSHEY_SIMPLEX,
        scale,
        (255, 255, 255),
        max(1, int(2 * scale)),
        cv2.LINE_AA,
    )
    return img


def detection_image(image: np.ndarray, detection: Detection) -> np.ndarray:
    """A BGR copy of ``image`` with the detected points and their ids drawn: ChArUco
    corners as dots with their corner id, tags as outlines (first corner marked) with
    their tag id at the centre."""
    gray = to_gray(image) if np.asarray(image).ndim == 2 else None
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR) if gray is not None else np.array(image[..., :3])
    img = np.ascontiguousarray(img)
    h, w = img.shape[:2]
    scale = max(0.3, min(w, h) / 1200)
    r = max(2, round(min(w, h) / 300))
    pts = detection.image_points
    if detection.kind == "tags":
        for k in range(0, len(pts), 4):
            q = np.round(pts[k : k + 4]).astype(np.int32)
            cv2.polylines(img, [q], True, (0, 255, 0), 1, cv2.LINE_AA)
            cv2.circle(img, tuple(int(v) for v in q[0]), r, (0, 0, 255), -1, cv2.LINE_AA)
            c = pts[k : k + 4].mean(0)
            cv2.putText(
                img,
                str(int(detection.ids[k])),
                (int(c[0]) - 6, int(c[1]) + 4),
                cv2.FONT_HERSHEY_SIMPLEX,
                scale,
                (255, 0, 255),
                1,
                cv2.LINE_AA,
            )
    else:
        for i, p in zip(detection.ids, pts, strict=True):
            q = (int(round(p[0])), int(round(p[1])))
            cv2.circle(img, q, r, (0, 0, 255), -1, cv2.LINE_AA)
            cv2.putText(
                img,
                str(int(i)),
                (q[0] + r + 1, q[1] - r - 1),
                cv2.FONT_HERSHEY_SIMPLEX,
                scale,
                (255, 128, 0),
                1,
                cv2.LINE_AA,
            )
    label = f"{detection.n_points} points ({detection.kind})"
    cv2.putText(
        img,
        label,
        (6, int(20 * max(scale, 0.5) / 0.5)),
        cv2.FONT_HERSHEY_SIMPLEX,
        max(scale, 0.5),
        (0, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return img
