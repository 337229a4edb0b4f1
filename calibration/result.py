"""The calibration file: one versioned YAML per camera with an intrinsics and an extrinsics
section, each optional and each written by its own command.

::

    format: sim-suction-calibration/1
    robot: fetch_suction
    camera_frame: head_camera_rgb_optical_frame
    intrinsics:            # `calibration intrinsics`
      created: '2026-12-16T22:10:00Z'
      source: twin seed 0
      image_size: [640, 480]
      K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
      dist: [k1, k2, p1, p2, k3]
      rms_px: 0.12           # optional from here on
      views: 14
      per_view_rms_px: {view_000: 0.11}
    extrinsics:            # `calibration head-camera`
      created: '2026-12-16T22:40:00Z'
      source: 14 poses
      parent_frame: head_tilt_link
      translation: [x, y, z]           # parent_T_camera, m
      rotation_wxyz: [w, x, y, z]
      rms_px: 0.21           # optional from here on
      poses: 14
      dropped: [{index: 5, name: p05, rms_px: 7.1, reason: ...}]
      per_pose_rms_px: [...]
      sigma_translation_m: [...]       # 1-sigma, parent axes
      sigma_rotation_rad: [...]

Times are UTC. Floats are written with Python's ``repr``, so a file read back gives the same
numbers bit for bit.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import yaml

from calibration.errors import CalibrationFileError, CalibrationInputError
from calibration.hand_eye import DroppedPose, HandEyeResult
from sim.files import atomic_write_text
from sim.paths import cache_dir
from sim.transforms import matrix_to_quat_wxyz, quat_wxyz_to_matrix

FORMAT_NAME = "sim-suction-calibration"
FORMAT_VERSION = 1
FORMAT = f"{FORMAT_NAME}/{FORMAT_VERSION}"
#: A quaternion whose norm is off by more than this is refused rather than normalised.
QUATERNION_TOLERANCE = 1e-3
#: A rotation matrix whose R R^T is off the identity by more than this is refused.
ROTATION_TOLERANCE = 1e-6


class _Invalid(CalibrationInputError):
    """A field that fails its check; the loader turns it into a CalibrationFileError."""

    def __init__(self, key: str, problem: str):
        super().__init__(f"{key}: {problem}")
        self.key, self.problem = key, problem


def utc_now() -> datetime:
    """The current time in UTC, to the second (what ``created`` records)."""
    return datetime.now(timezone.utc).replace(microsecond=0)


@dataclass(frozen=True, eq=False)
class IntrinsicsCalibration:
    """The camera's pinhole intrinsics and OpenCV distortion."""

    created: datetime  #: UTC (timezone-aware)
    source: str  #: free text: "twin seed 0", "ros2", "images DIR"
    image_size: tuple[int, int]  #: (width, height) px
    K: np.ndarray  #: (3,3) px
    dist: np.ndarray  #: (4|5|8,) OpenCV coefficients
    rms_px: float | None = None  #: RMS reprojection error of the calibration
    views: int | None = None  #: number of views used
    per_view_rms_px: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _set(self, "created", _time(self.created, "created"))
        _set(self, "source", _text(self.source, "source", empty_ok=True))
        _set(self, "image_size", _image_size(self.image_size, "image_size"))
        _set(self, "K", _camera_matrix(self.K, "K"))
        _set(self, "dist", _dist(self.dist, "dist"))
        _set(self, "rms_px", _opt(_nonneg, self.rms_px, "rms_px"))
        _set(self, "views", _opt(_count, self.views, "views"))
        _set(self, "per_view_rms_px", _rms_map(self.per_view_rms_px, "per_view_rms_px"))


@dataclass(frozen=True, eq=False)
class ExtrinsicsCalibration:
    """The camera's pose on the link it is fixed to (``parent_T_camera``)."""

    created: datetime  #: UTC (timezone-aware)
    source: str  #: free text
    parent_frame: str  #: the link the camera is fixed to, e.g. head_tilt_link
    translation: np.ndarray  #: (3,) m, camera origin in the parent frame
    rotation_wxyz: np.ndarray  #: (4,) unit quaternion, camera axes in the parent frame
    rms_px: float | None = None  #: RMS reprojection residual of the solve
    poses: int | None = None  #: poses used
    dropped: tuple[DroppedPose, ...] = ()
    per_pose_rms_px: tuple[float, ...] = ()  #: every pose, input order
    sigma_translation_m: np.ndarray | None = None  #: (3,) 1-sigma, parent axes
    sigma_rotation_rad: np.ndarray | None = None  #: (3,) 1-sigma, parent axes

    def __post_init__(self) -> None:
        _set(self, "created", _time(self.created, "created"))
        _set(self, "source", _text(self.source, "source", empty_ok=True))
        _set(self, "parent_frame", _text(self.parent_frame, "parent_frame"))
        _set(self, "translation", _vector(self.translation, "translation", 3))
        _set(self, "rotation_wxyz", _quaternion(self.rotation_wxyz, "rotation_wxyz"))
        _set(self, "rms_px", _opt(_nonneg, self.rms_px, "rms_px"))
        _set(self, "poses", _opt(_count, self.poses, "poses"))
        _set(self, "dropped", _dropped(self.dropped, "dropped"))
        _set(self, "per_pose_rms_px", _rms_list(self.per_pose_rms_px, "per_pose_rms_px"))
        for name in ("sigma_translation_m", "sigma_rotation_rad"):
            _set(self, name, _opt(_sigmas, getattr(self, name), name))

    @property
    def parent_T_camera(self) -> np.ndarray:
        """(4,4) the camera (OpenCV optical frame) in the parent frame, m."""
        t = np.eye(4)
        t[:3, :3] = quat_wxyz_to_matrix(self.rotation_wxyz)
        t[:3, 3] = self.translation
        return t

    @classmethod
    def from_matrix(
        cls,
        parent_T_camera: np.ndarray,
        parent_frame: str,
        source: str,
        created: datetime | None = None,
        **optional,
    ) -> ExtrinsicsCalibration:
        """From a 4x4 pose; refuses a rotation that is not orthonormal (within
        :data:`ROTATION_TOLERANCE`) or a reflection. ``optional``: the optional fields."""
        rot, t = _rigid(parent_T_camera, "parent_T_camera")
        return cls(
            created=utc_now() if created is None else created,
            source=source,
            parent_frame=parent_frame,
            translation=t,
            rotation_wxyz=matrix_to_quat_wxyz(rot),
            **optional,
        )

    @classmethod
    def from_hand_eye(
        cls,
        result: HandEyeResult,
        base_T_parent: np.ndarray,
        parent_frame: str,
        source: str,
        created: datetime | None = None,
    ) -> ExtrinsicsCalibration:
        """From :func:`calibration.hand_eye.solve_head_camera`'s result and the parent link's
        pose in the base frame while the poses were taken (the head's forward kinematics).

        The uncertainty is carried into the parent frame (rotated with its full covariance).
        """
        rot_p, t_p = _rigid(base_T_parent, "base_T_parent")
        parent_T_base = np.eye(4)
        parent_T_base[:3, :3] = rot_p.T
        parent_T_base[:3, 3] = -rot_p.T @ t_p
        g = np.zeros((6, 6))
        g[:3, :3] = g[3:, 3:] = rot_p.T
        cov = g @ result.covariance @ g.T
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        return cls.from_matrix(
            parent_T_base @ result.base_T_cam,
            parent_frame,
            source,
            created,
            rms_px=result.rms_px,
            poses=result.n_poses_used,
            dropped=result.dropped,
            per_pose_rms_px=result.per_pose_rms,
            sigma_translation_m=sig[:3],
            sigma_rotation_rad=sig[3:],
        )


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """One camera's calibration file."""

    robot: str  #: the robot description's name
    camera_frame: str  #: e.g. head_camera_rgb_optical_frame
    intrinsics: IntrinsicsCalibration | None = None
    extrinsics: ExtrinsicsCalibration | None = None
    path: Path | None = None  #: where it was read from or written to

    def __post_init__(self) -> None:
        _set(self, "robot", _text(self.robot, "robot"))
        _set(self, "camera_frame", _text(self.camera_frame, "camera_frame"))
        for name, cls in (
            ("intrinsics", IntrinsicsCalibration),
            ("extrinsics", ExtrinsicsCalibration),
        ):
            v = getattr(self, name)
            if v is not None and not isinstance(v, cls):
                raise _Invalid(name, f"expected {cls.__name__} or None, got {type(v).__name__}")
        if self.path is not None:
            _set(self, "path", Path(self.path))


# --- files ------------------------------------------------------------------------------------


def default_calibration_path(robot_name: str) -> Path:
    """``<cache>/calibration/<robot_name>/head_camera.yaml`` (see :func:`sim.paths.cache_dir`)."""
    if not isinstance(robot_name, str) or not re.fullmatch(
        r"[A-Za-z0-9][A-Za-z0-9_.-]*", robot_name
    ):
        raise CalibrationInputError(
            f"robot name {robot_name!r} cannot name a folder: use letters, digits, '_', '-', '.'"
        )
    return cache_dir("calibration") / robot_name / "head_camera.yaml"


def load_calibration(path: str | Path) -> CameraCalibration:
    """Read and check a calibration file.

    Raises :class:`CalibrationFileError` naming the file and the key: missing file, bad YAML,
    another format or version, a missing, unknown or malformed key (K not a 3x3 camera
    matrix, a quaternion off unit norm by more than :data:`QUATERNION_TOLERANCE`, ...).
    A quaternion closer to unit norm than that is normalised.
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationFileError(
            f"{path}: no such calibration file; run `calibration intrinsics` and "
            "`calibration head-camera` to write it, or pass the right path"
        )
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise CalibrationFileError(
            f"{path}: not valid YAML{where} ({getattr(e, 'problem', None) or e}); fix the file "
            "or calibrate again"
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationFileError(f"{path}: unreadable ({e}); check the file") from None
    try:
        return _from_data(data, path)
    except _Invalid as e:
        raise CalibrationFileError(
            f"{path}: {e.key}: {e.problem}; fix that key or calibrate again"
        ) from None


def save_calibration(cal: CameraCalibration, path: str | Path | None = None) -> Path:
    """Write ``cal`` atomically to ``path`` (default: ``cal.path``), creating the folder.
    Returns the path written."""
    if path is None:
        path = cal.path
    if path is None:
        raise CalibrationInputError("save_calibration: no path given and cal.path is None")
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CalibrationFileError(
            f"{path}: cannot create its folder ({e.strerror or e}); pass a writable path"
        ) from None
    text = (
        f"# Sim-Suction camera calibration ({FORMAT}); times are UTC, lengths metres.\n"
        + yaml.safe_dump(_to_data(cal), sort_keys=False, default_flow_style=None, width=100)
    )
    atomic_write_text(path, text)
    return path


def update_calibration(
    path: str | Path,
    robot: str,
    camera_frame: str,
    intrinsics: IntrinsicsCalibration | None = None,
    extrinsics: ExtrinsicsCalibration | None = None,
    overwrite: bool = False,
) -> CameraCalibration:
    """Replace one section (or both) of the file at ``path`` and keep the other, atomically.

    A missing file is created. An existing file of another robot or camera frame, or one that
    cannot be read, is refused unless ``overwrite``, which replaces it whole (its other
    section is dropped). Returns what was written.
    """
    if intrinsics is None and extrinsics is None:
        raise CalibrationInputError("update_calibration: give intrinsics, extrinsics or both")
    path = Path(path)
    old = None
    if path.exists():
        try:
            old = load_calibration(path)
        except CalibrationFileError as e:
            if not overwrite:
                raise CalibrationFileError(
                    f"{e}; or pass overwrite=True (--overwrite) to replace it"
                ) from None
        if old is not None and (old.robot != robot or old.camera_frame != camera_frame):
            if not overwrite:
                raise CalibrationFileError(
                    f"{path}: belongs to robot {old.robot!r}, camera frame "
                    f"{old.camera_frame!r}, not {robot!r}, {camera_frame!r}; pass "
                    "overwrite=True (--overwrite) to replace it, or write to another path"
                )
            old = None
    cal = CameraCalibration(
        robot=robot,
        camera_frame=camera_frame,
        intrinsics=intrinsics if intrinsics is not None else (old.intrinsics if old else None),
        extrinsics=extrinsics if extrinsics is not None else (old.extrinsics if old else None),
        path=path,
    )
    save_calibration(cal, path)
    return cal


# --- checks for callers -------------------------------------------------------------------------


def calibration_age(cal: CameraCalibration, now: datetime | None = None) -> dict[str, timedelta]:
    """Age of each section present: ``{"intrinsics": ..., "extrinsics": ...}``.
    ``now`` must be timezone-aware (default: the current time)."""
    now = _now(now)
    return {
        name: now - sec.created
        for name, sec in (("intrinsics", cal.intrinsics), ("extrinsics", cal.extrinsics))
        if sec is not None
    }


def check_calibration(
    cal: CameraCalibration,
    robot: str,
    camera_frame: str,
    max_age_days: float = 30,
    now: datetime | None = None,
) -> list[str]:
    """Warnings for a caller to print (empty when all is well): another robot or camera
    frame, a missing section, a section older than ``max_age_days`` or dated in the future."""
    where = f"{cal.path}: " if cal.path is not None else ""
    out = []
    if cal.robot != robot:
        out.append(f"{where}calibrated for robot {cal.robot!r}, not {robot!r}")
    if cal.camera_frame != camera_frame:
        out.append(f"{where}calibrated for camera frame {cal.camera_frame!r}, not {camera_frame!r}")
    if cal.intrinsics is None:
        out.append(f"{where}no intrinsics: run `calibration intrinsics`")
    if cal.extrinsics is None:
        out.append(f"{where}no extrinsics: run `calibration head-camera`")
    for name, age in calibration_age(cal, now).items():
        days = age.total_seconds() / 86400
        if days > max_age_days:
            cmd = "intrinsics" if name == "intrinsics" else "head-camera"
            out.append(
                f"{where}{name} are {days:.0f} days old (more than {max_age_days:g}): "
                f"recalibrate with `calibration {cmd}`"
            )
        elif days < -1 / 24:
            out.append(f"{where}{name} are dated {-days:.1f} days in the future: check the clock")
    return out


# --- (de)serialisation ------------------------------------------------------------------------

_TOP = ("format", "robot", "camera_frame", "intrinsics", "extrinsics")
_INTRINSICS = {
    "required": ("created", "source", "image_size", "K", "dist"),
    "optional": ("rms_px", "views", "per_view_rms_px"),
}
_EXTRINSICS = {
    "required": ("created", "source", "parent_frame", "translation", "rotation_wxyz"),
    "optional": (
        "rms_px",
        "poses",
        "dropped",
        "per_pose_rms_px",
        "sigma_translation_m",
        "sigma_rotation_rad",
    ),
}
_DROPPED = ("index", "name", "rms_px", "reason")


def _from_data(data, path: Path) -> CameraCalibration:
    if data is None:
        raise _Invalid("format", "the file is empty")
    if not isinstance(data, dict):
        raise _Invalid("format", f"the file holds a {type(data).__name__}, not a mapping")
    _keys(data, "", ("format", "robot", "camera_frame"), _TOP[3:])
    fmt = data["format"]
    m = re.fullmatch(re.escape(FORMAT_NAME) + r"/(\d+)", fmt) if isinstance(fmt, str) else None
    if m is None:
        raise _Invalid(
            "format", f"expected {FORMAT!r}, got {fmt!r}: not a Sim-Suction calibration file"
        )
    if int(m.group(1)) != FORMAT_VERSION:
        newer = int(m.group(1)) > FORMAT_VERSION
        raise _Invalid(
            "format",
            f"version {m.group(1)}, this sim-suction reads version {FORMAT_VERSION}"
            + ("; upgrade sim-suction" if newer else "; calibrate again to rewrite it"),
        )
    sections = {}
    for name, cls, spec in (
        ("intrinsics", IntrinsicsCalibration, _INTRINSICS),
        ("extrinsics", ExtrinsicsCalibration, _EXTRINSICS),
    ):
        sec = data.get(name)
        if sec is None:
            sections[name] = None
            continue
        if not isinstance(sec, dict):
            raise _Invalid(name, f"must be a mapping, got {type(sec).__name__}")
        _keys(sec, name + ".", spec["required"], spec["optional"])
        kw = dict(sec)
        if name == "extrinsics" and "dropped" in kw:
            kw["dropped"] = _dropped_from_data(kw["dropped"], "extrinsics.dropped")
        try:
            sections[name] = cls(**kw)
        except _Invalid as e:
            raise _Invalid(f"{name}.{e.key}", e.problem) from None
    return CameraCalibration(data["robot"], data["camera_frame"], path=path, **sections)


def _keys(d: dict, prefix: str, required, optional) -> None:
    for k in required:
        if k not in d:
            raise _Invalid(prefix + k, "missing")
    for k in d:
        if k not in required and k not in optional:
            raise _Invalid(
                prefix + str(k), "unknown key (known: " + ", ".join((*required, *optional)) + ")"
            )


def _dropped_from_data(v, key: str) -> tuple[DroppedPose, ...]:
    if not isinstance(v, list):
        raise _Invalid(key, f"must be a list, got {type(v).__name__}")
    out = []
    for i, d in enumerate(v):
        k = f"{key}[{i}]"
        if not isinstance(d, dict):
            raise _Invalid(k, f"must be a mapping with {', '.join(_DROPPED)}")
        _keys(d, k + ".", _DROPPED, ())
        out.append(
            DroppedPose(
                index=_count(d["index"], k + ".index"),
                name=_text(d["name"], k + ".name", empty_ok=True),
                rms_px=_nonneg(d["rms_px"], k + ".rms_px"),
                reason=_text(d["reason"], k + ".reason", empty_ok=True),
            )
        )
    return tuple(out)


def _time_text(t: datetime) -> str:
    return (
        t.strftime("%Y-%m-%dT%H:%M:%S") + (f".{t.microsecond:06d}" if t.microsecond else "") + "Z"
    )


def _floats(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def _to_data(cal: CameraCalibration) -> dict:
    out: dict = {"format": FORMAT, "robot": cal.robot, "camera_frame": cal.camera_frame}
    i = cal.intrinsics
    if i is not None:
        d = {
            "created": _time_text(i.created),
            "source": i.source,
            "image_size": list(i.image_size),
            "K": _floats(i.K),
            "dist": _floats(i.dist),
        }
        if i.rms_px is not None:
            d["rms_px"] = i.rms_px
        if i.views is not None:
            d["views"] = i.views
        if i.per_view_rms_px:
            d["per_view_rms_px"] = dict(i.per_view_rms_px)
        out["intrinsics"] = d
    e = cal.extrinsics
    if e is not None:
        d = {
            "created": _time_text(e.created),
            "source": e.source,
            "parent_frame": e.parent_frame,
            "translation": _floats(e.translation),
            "rotation_wxyz": _floats(e.rotation_wxyz),
        }
        if e.rms_px is not None:
            d["rms_px"] = e.rms_px
        if e.poses is not None:
            d["poses"] = e.poses
        if e.dropped:
            d["dropped"] = [
                {"index": p.index, "name": p.name, "rms_px": p.rms_px, "reason": p.reason}
                for p in e.dropped
            ]
        if e.per_pose_rms_px:
            d["per_pose_rms_px"] = list(e.per_pose_rms_px)
        for name in ("sigma_translation_m", "sigma_rotation_rad"):
            if getattr(e, name) is not None:
                d[name] = _floats(getattr(e, name))
        out["extrinsics"] = d
    return out


# --- field checks (each returns the normalised value or raises _Invalid) ------------------------


def _set(obj, name: str, value) -> None:
    object.__setattr__(obj, name, value)


def _opt(check, v, key):
    return None if v is None else check(v, key)


def _now(now: datetime | None) -> datetime:
    if now is None:
        return datetime.now(timezone.utc)
    if not isinstance(now, datetime) or now.tzinfo is None:
        raise CalibrationInputError(
            f"now={now!r}: pass a timezone-aware datetime (e.g. datetime.now(timezone.utc))"
        )
    return now


def _text(v, key: str, empty_ok: bool = False) -> str:
    if not isinstance(v, str) or not (empty_ok or v.strip()):
        raise _Invalid(key, f"must be a {'' if empty_ok else 'non-empty '}string, got {v!r}")
    return v


def _time(v, key: str) -> datetime:
    t = v
    if isinstance(v, str):
        try:
            t = datetime.fromisoformat(v.strip().replace("Z", "+00:00"))
        except ValueError:
            raise _Invalid(
                key, f"{v!r} is not an ISO 8601 time (e.g. 2026-12-16T22:10:00Z)"
            ) from None
    if not isinstance(t, datetime):
        raise _Invalid(key, f"must be an ISO 8601 UTC time, got {v!r}")
    if t.tzinfo is None or t.utcoffset() is None:
        raise _Invalid(key, f"{v!s} has no time zone; write it in UTC with a trailing Z")
    return t.astimezone(timezone.utc)


def _number(v, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise _Invalid(key, f"must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise _Invalid(key, f"must be finite, got {v!r}")
    return x


def _nonneg(v, key: str) -> float:
    x = _number(v, key)
    if x < 0:
        raise _Invalid(key, f"must be >= 0, got {v!r}")
    return x


def _count(v, key: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
        raise _Invalid(key, f"must be a whole number >= 0, got {v!r}")
    return int(v)


def _array(v, key: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise _Invalid(key, f"must be numbers of shape {list(shape)}, got {v!r}") from None
    if a.shape != shape:
        raise _Invalid(key, f"must have shape {list(shape)}, got {list(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise _Invalid(key, "holds NaN or inf")
    a.setflags(write=False)
    return a


def _vector(v, key: str, n: int) -> np.ndarray:
    return _array(v, key, (n,))


def _sigmas(v, key: str) -> np.ndarray:
    a = _vector(v, key, 3)
    if np.any(a < 0):
        raise _Invalid(key, f"standard deviations must be >= 0, got {a.tolist()}")
    return a


def _image_size(v, key: str) -> tuple[int, int]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise _Invalid(key, f"must be [width, height] in px, got {v!r}")
    w, h = (_count(x, key) for x in v)
    if w == 0 or h == 0:
        raise _Invalid(key, f"must be positive [width, height], got {list(v)}")
    return (w, h)


def _camera_matrix(v, key: str) -> np.ndarray:
    k = _array(v, key, (3, 3))
    if not (k[0, 0] > 0 and k[1, 1] > 0 and k[0, 2] > 0 and k[1, 2] > 0):
        raise _Invalid(key, "fx, fy, cx and cy must be positive (px)")
    if k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise _Invalid(key, "must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    return k


def _dist(v, key: str) -> np.ndarray:
    try:
        n = len(v)
    except TypeError:
        raise _Invalid(key, f"must be a list of 4, 5 or 8 coefficients, got {v!r}") from None
    if n not in (4, 5, 8):
        raise _Invalid(key, f"must hold 4, 5 or 8 OpenCV coefficients, got {n}")
    return _vector(v, key, n)


def _quaternion(v, key: str) -> np.ndarray:
    q = _vector(v, key, 4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise _Invalid(
            key,
            f"norm {norm:.6g} is not 1 (within {QUATERNION_TOLERANCE:g}); write a unit "
            "quaternion [w, x, y, z]",
        )
    if abs(norm - 1.0) > 1e-12:  # left as is when already unit, so files round-trip exactly
        q = q / norm
        q.setflags(write=False)
    return q


def _rigid(t, key: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise CalibrationInputError(f"{key} must be a finite 4x4 matrix, got shape {t.shape}")
    r = t[:3, :3]
    off = float(np.abs(r @ r.T - np.eye(3)).max())
    if off > ROTATION_TOLERANCE or np.linalg.det(r) < 0:
        raise CalibrationInputError(
            f"{key}: rotation is not orthonormal (|R R^T - I| = {off:.2g}) or is a "
            "reflection; pass a rigid transform"
        )
    return r, t[:3, 3].copy()


def _rms_map(v, key: str) -> dict[str, float]:
    if not isinstance(v, Mapping):
        raise _Invalid(key, f"must map view names to px, got {type(v).__name__}")
    return {str(k): _nonneg(x, f"{key}.{k}") for k, x in v.items()}


def _rms_list(v, key: str) -> tuple[float, ...]:
    if isinstance(v, (str, bytes, Mapping)) or not hasattr(v, "__iter__"):
        raise _Invalid(key, f"must be a list of px values, got {type(v).__name__}")
    return tuple(_nonneg(x, f"{key}[{i}]") for i, x in enumerate(v))


def _dropped(v, key: str) -> tuple[DroppedPose, ...]:
    out = tuple(v)
    for i, d in enumerate(out):
        if not isinstance(d, DroppedPose):
            raise _Invalid(f"{key}[{i}]", f"expected a DroppedPose, got {type(d).__name__}")
    return out


def calibration_to_data(cal: CameraCalibration) -> dict:
    """The file's mapping (plain YAML/JSON types), e.g. to log it whole with a run."""
    return _to_data(cal)


def calibration_from_data(data, source: str | Path = "<logged calibration>") -> CameraCalibration:
    """A :class:`CameraCalibration` from :func:`calibration_to_data`'s mapping, checked as a
    file is (:class:`CalibrationFileError` naming ``source`` and the key)."""
    try:
        return _from_data(data, Path(str(source)))
    except _Invalid as e:
        raise CalibrationFileError(f"{source}: {e}") from None
