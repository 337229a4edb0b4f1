"""Pictures of a prediction: grasps drawn over the camera image, or over a top-down view of
the cloud when there is no image."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from policy.layer import Prediction
from policy.observation import Observation
from sim.errors import ConfigError, OutputPathError
from sim.files import atomic_open, check_output_dir, check_output_file

#: picture formats by file suffix (matplotlib's writers that need no extra package)
FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg", ".jpg": "jpg", ".jpeg": "jpg"}


def picture_path(out: str | Path, name: str, option: str = "--out") -> Path:
    """The file a picture for ``out`` is written to, checked to be writable before any
    work: ``out`` itself when it has a picture suffix (.png, .pdf, .svg, .jpg; an existing
    picture is replaced), else ``out`` is a folder (made if missing) and the picture is
    ``out/<name>.png``. Raises :class:`OutputPathError` / :class:`ConfigError` naming
    ``option``."""
    out = Path(out)
    if out.suffix and not out.is_dir():
        if out.suffix.lower() not in FORMATS:
            raise ConfigError(
                f"{option} {out}: unknown picture format '{out.suffix}'; use "
                f"{', '.join(FORMATS)} or a folder"
            )
        return check_output_file(out, option, overwrite=True)
    if out.exists() and not out.is_dir():
        raise OutputPathError(
            f"{option} {out}: a file without a picture suffix; give a .png file name or a folder"
        )
    check_output_dir(out, option)
    return check_output_file(out / f"{name}.png", option, overwrite=True)


def draw_prediction(obs: Observation, pred: Prediction, out: str | Path, top: int = 10) -> Path:
    """Draw the ``top`` grasps of ``pred`` into the picture file ``out`` (its suffix picks
    the format, see :data:`FORMATS`), written atomically; returns the path written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    fmt = FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise ConfigError(f"{out}: unknown picture format '{out.suffix}'; use {', '.join(FORMATS)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    k = min(top, len(pred))
    g = pred.grasps
    tip = g.position[:k] - 0.04 * g.approach[:k]  # 4 cm back along the approach
    fig, ax = plt.subplots(figsize=(8, 6))
    v = obs.view
    if v is not None and getattr(v, "rgb", None) is not None:
        ax.imshow(v.rgb)
        w2c = np.linalg.inv(v.cam_to_world)

        def proj(p):
            pc = p @ w2c[:3, :3].T + w2c[:3, 3]
            uv = pc[:, :2] / pc[:, 2:3] * [v.K[0, 0], v.K[1, 1]] + [v.K[0, 2], v.K[1, 2]]
            return uv

        a, b = proj(g.position[:k]), proj(tip)
    else:
        rgb = obs.rgb if obs.rgb is not None else np.full((len(obs), 3), 128, np.uint8)
        ax.scatter(obs.points[:, 0], obs.points[:, 1], c=rgb / 255.0, s=0.5, linewidths=0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        a, b = g.position[:k, :2], tip[:, :2]
    for i in range(k):
        colour = "lime" if i < pred.n_best else "yellow"
        ax.annotate("", xy=a[i], xytext=b[i], arrowprops=dict(arrowstyle="->", color=colour, lw=2))
        ax.plot(*a[i], "o", color=colour, ms=5, mec="black")
        ax.text(*a[i], f" {i + 1}:{pred.scores[i]:.2f}", color="white", fontsize=7)
    ax.set_title(f"{pred.policy}: top {k} of {len(pred)} (green: best per object)")
    ax.axis("off") if v is not None else None
    fig.tight_layout()
    try:
        # the format is given, so matplotlib never appends a suffix to the name asked for
        with atomic_open(out, "wb") as f:
            fig.savefig(f, format=fmt, dpi=110)
    finally:
        plt.close(fig)
    return out


def draw_affordance(obs: Observation, scores: np.ndarray, out: str | Path) -> Path:
    """The point-wise affordance map: every observed point coloured by its score (viridis,
    0 to 1) over the camera image's pixels, or top-down without an image; written
    atomically to ``out`` (its suffix picks the format). Returns the path written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    fmt = FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise ConfigError(f"{out}: unknown picture format '{out.suffix}'; use {', '.join(FORMATS)}")
    scores = np.asarray(scores, np.float64)
    if scores.shape != (len(obs),):
        raise ConfigError(f"affordance: {scores.shape} scores for {len(obs)} points")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 6))
    v = obs.view
    order = np.argsort(scores)  # high scores drawn last, on top
    if v is not None and getattr(v, "rgb", None) is not None:
        ax.imshow(np.asarray(v.rgb).mean(axis=2), cmap="gray", vmin=0, vmax=255)
        w2c = np.linalg.inv(v.cam_to_world)
        pc = obs.points @ w2c[:3, :3].T + w2c[:3, 3]
        uv = pc[:, :2] / pc[:, 2:3] * [v.K[0, 0], v.K[1, 1]] + [v.K[0, 2], v.K[1, 2]]
        ax.axis("off")
    else:
        uv = obs.points[:, :2]
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    sc = ax.scatter(
        uv[order, 0],
        uv[order, 1],
        c=scores[order],
        s=1.0,
        cmap="viridis",
        vmin=0,
        vmax=1,
        linewidths=0,
    )
    fig.colorbar(sc, ax=ax, fraction=0.04, label="predicted suction score")
    ax.set_title(f"affordance of {len(obs)} points (mean {scores.mean():.2f})")
    fig.tight_layout()
    try:
        with atomic_open(out, "wb") as f:
            fig.savefig(f, format=fmt, dpi=110)
    finally:
        plt.close(fig)
    return out
