"""Pictures of a prediction: grasps drawn over the camera image, or over a top-down view of
the cloud when there is no image."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from policy.layer import Prediction
from policy.observation import Observation


def draw_prediction(obs: Observation, pred: Prediction, out: str | Path, top: int = 10) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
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
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
