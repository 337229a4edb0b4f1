"""Table II in the twin: the seal models under test against an independent reference.

Per cell, a grid of suction candidates (positions across the cell where the whole cup fits,
a vertical approach and tilted ones). Each is judged by

- Sim-Suction's 960-ray model (``sim.suction.seal.simsuction_seal``) on the parts with
  their own ids, and DexNet's 8-spring model (``dexnet_seal``) on the merged board (a
  singulated object: it cannot tell touching parts apart), both on the exact geometry;
- the outcome, from neither model: :func:`sim.suction.reference.reference_seal` (a dense
  height field under the whole cup, a compliant lip, leak paths), then, for grasps on a loose
  part, the twin's lift with the D6 suction joint (``sim.suction.dynamics``). The base is
  taped to the table: a sealed cup on it holds by construction, so its outcome is the
  reference's verdict.

Candidates whose tool collides with the board (``collision_check``) are left out for both.
Table II counts, for each model, the candidates it predicts as sealed and how many held.
"""

from __future__ import annotations

import io
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from sim.grasp import Grasps, frame_from_approach
from sim.suction.collision_check import collision_check
from sim.suction.cup import CupSpec
from sim.suction.dynamics import REASONS as LIFT_REASONS
from sim.suction.dynamics import LiftConfig
from sim.suction.reference import REASONS as REF_REASONS
from sim.suction.reference import ReferenceConfig, reference_seal
from sim.suction.seal import REASONS as SEAL_REASONS
from sim.suction.seal import dexnet_seal, simsuction_seal
from testboard.scene import BASE_ID, BoardGeometry, board_geometry

MODELS = ("dexnet", "simsuction")


@dataclass(frozen=True)
class CandidateConfig:
    """The candidate grid of each cell."""

    spacing: float = 0.1  #: grid pitch, in cup radii
    tilts_deg: tuple[float, ...] = (0.0, 10.0)  #: approach tilts from vertical
    azimuths: int = 4  #: tilt directions per tilted approach
    inset: float = 1.05  #: the cup centre stays this many radii inside the cell edge


@dataclass(frozen=True)
class CompareConfig:
    """One ``testboard compare`` run in the twin (logged whole)."""

    cup: str = "bellows_15mm"
    cells: tuple[str, ...] | None = None  #: cell labels to score (None: all)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    lift: LiftConfig = field(default_factory=LiftConfig)
    dexnet_interior: bool = False  #: Dex-Net's optional "no hole inside the ring" test


@dataclass
class Candidates:
    grasps: Grasps  #: object ids of the parts (base 1, loose parts 2...)
    cell: np.ndarray  #: int (M,) index into board.cells
    tilt_deg: np.ndarray  #: float (M,)


@dataclass
class Comparison:
    """Per candidate verdicts, and the tables built from them."""

    config: CompareConfig
    cells: list[dict]  #: label, kind, expected of each cell
    candidates: Candidates
    collision_free: np.ndarray  #: bool (M,)
    predicted: dict[str, np.ndarray]  #: model -> bool (M,) predicted sealed (collision-free)
    model_reason: dict[str, np.ndarray]  #: model -> int8 (M,) seal reason codes
    reference_ok: np.ndarray  #: bool (M,)
    reference_reason: np.ndarray  #: int8 (M,)
    lift_reason: np.ndarray  #: int8 (M,), -1 where no lift was run (base, or no seal)
    held: np.ndarray  #: bool (M,) the outcome: reference seal and (loose parts) the lift
    world_T_board: np.ndarray  #: where the board stood (candidates are in the world frame)
    seconds: float

    def table(self) -> dict[str, dict]:
        """Table II: per model, predicted sealed, held, rate (%)."""
        out = {}
        for m in MODELS:
            p = self.predicted[m]
            n, k = int(p.sum()), int((p & self.held).sum())
            out[m] = {"predicted": n, "held": k, "rate": 100.0 * k / n if n else math.nan}
        return out

    def per_cell(self) -> list[dict]:
        rows = []
        for ci, c in enumerate(self.cells):
            sel = self.candidates.cell == ci
            if not sel.any():
                continue
            row = {**c, "candidates": int(sel.sum()), "held_any": int((sel & self.held).sum())}
            for m in MODELS:
                p = self.predicted[m] & sel
                row[m] = {"predicted": int(p.sum()), "held": int((p & self.held).sum())}
            rows.append(row)
        return rows

    def summary(self) -> dict:
        return {
            "config": asdict(self.config),
            "table": self.table(),
            "cells": self.per_cell(),
            "candidates": len(self.candidates.grasps),
            "collision_free": int(self.collision_free.sum()),
            "seconds": round(self.seconds, 1),
            "reasons": {
                "reference": _counts(self.reference_reason, REF_REASONS),
                **{m: _counts(self.model_reason[m], SEAL_REASONS) for m in MODELS},
                "lift": _counts(self.lift_reason[self.lift_reason >= 0], LIFT_REASONS),
            },
        }


def _counts(codes: np.ndarray, names: dict[int, str]) -> dict[str, int]:
    vals, n = np.unique(np.asarray(codes), return_counts=True)
    return {names.get(int(v), str(int(v))): int(k) for v, k in zip(vals, n, strict=True)}


def _tilted_approaches(cfg: CandidateConfig) -> list[tuple[float, np.ndarray]]:
    out = []
    for tilt in cfg.tilts_deg:
        t = math.radians(tilt)
        if tilt == 0:
            out.append((tilt, np.array([0.0, 0.0, -1.0])))
            continue
        for k in range(cfg.azimuths):
            phi = 2 * math.pi * k / cfg.azimuths
            out.append(
                (
                    tilt,
                    np.array(
                        [math.sin(t) * math.cos(phi), math.sin(t) * math.sin(phi), -math.cos(t)]
                    ),
                )
            )
    return out


def _disc(r: float, rings: int = 8, around: int = 32) -> np.ndarray:
    """(K, 2) in-plane offsets covering the lip disc: its centre, rings out to the lip."""
    rr = r * np.arange(1, rings + 1) / rings
    phi = 2 * np.pi * np.arange(around) / around
    ring = np.stack([np.outer(rr, np.cos(phi)).ravel(), np.outer(rr, np.sin(phi)).ravel()], 1)
    return np.concatenate([np.zeros((1, 2)), ring])


def cell_candidates(
    board, geom: BoardGeometry, cfg: CandidateConfig, cells: tuple[str, ...] | None = None
) -> Candidates:
    """The candidate grid on every cell, for each approach. A candidate is the cup where
    its lip first touches the board moving along the approach: its position is the cup
    centre in that plane (on a flat cell, the surface point under the centre; over a
    groove, a hole or a dimple, in the air above it; on a post, its top), which is where
    a robot's cup stops. Its object is the part under the centre, or, over a
    through-hole, the part first touched."""
    r = board.cup.radius
    T = geom.world_T_board
    pos, cell_idx = [], []
    chosen = None if cells is None else {board.cell(label).label for label in cells}
    for ci, c in enumerate(board.cells):
        if chosen is not None and c.label not in chosen:
            continue
        half = c.size / 2 - cfg.inset * r
        if half < 0:
            raise ValueError(f"cell {c.label}: {c.size} m is too small for the cup")
        n = int(math.floor(2 * half / (cfg.spacing * r) + 1e-9)) + 1
        g = np.linspace(-half, half, n) if n > 1 else np.zeros(1)
        xx, yy = np.meshgrid(c.center[0] + g, c.center[1] + g, indexing="ij")
        pos.append(np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, c.top_z)], axis=1))
        cell_idx.append(np.full(xx.size, ci))
    on_cell = np.concatenate(pos) @ T[:3, :3].T + T[:3, 3]  # world, at the cell's top
    cells_all = np.concatenate(cell_idx)
    disc = _disc(r)
    back = 0.05  # the rays start this far behind the cell top, above any feature
    P, ID, C, TL, A = [], [], [], [], []
    for tilt, a_board in _tilted_approaches(cfg):
        a = T[:3, :3] @ a_board
        frame = frame_from_approach(a[None])[0]
        m = len(on_cell)
        start = on_cell - back * a
        origins = (
            start[:, None, :]
            + disc[None, :, 0, None] * frame[:, 1]
            + disc[None, :, 1, None] * frame[:, 2]
        )
        hits = geom.geometry.cast(origins.reshape(-1, 3), np.broadcast_to(a, (m * len(disc), 3)))
        t = np.where(hits.ids >= BASE_ID, hits.t, np.inf).reshape(m, len(disc))
        ids = hits.ids.reshape(m, len(disc))
        first = t.argmin(axis=1)
        touch = t[np.arange(m), first]
        keep = np.isfinite(touch)
        centre_id = np.where(np.isfinite(t[:, 0]), ids[:, 0], ids[np.arange(m), first])
        P.append((start + touch[:, None] * a)[keep])
        ID.append(centre_id[keep])
        C.append(cells_all[keep])
        TL.append(np.full(int(keep.sum()), tilt))
        A.append(np.broadcast_to(frame, (int(keep.sum()), 3, 3)))
    grasps = Grasps(np.concatenate(ID), np.concatenate(P), np.concatenate(A))
    return Candidates(grasps, np.concatenate(C), np.concatenate(TL))


def _lift_loose(board, geom: BoardGeometry, grasps: Grasps, mask: np.ndarray, cup: CupSpec, lift):
    """The D6-joint lift for the masked grasps on loose parts, in a SAPIEN scene of the
    board; reason codes (-1 where not run)."""
    reason = np.full(len(grasps), -1, np.int8)
    if not mask.any():
        return reason
    from sim.suction.dynamics import DynamicsTester
    from sim.world import new_scene
    from testboard.scene import add_board

    scene = new_scene()
    bodies = add_board(scene, board, geom.world_T_board)
    loose = {i: bodies[i] for i in geom.loose_ids}
    tester = DynamicsTester(scene, loose, cup, lift)
    res = tester.run(grasps, mask)
    reason[mask] = res.reason[mask]
    return reason


def compare_in_twin(board, cfg: CompareConfig | None = None, world_T_board=None) -> Comparison:
    """Score every candidate of ``board`` by both models and by the reference (+ lift)."""
    cfg = cfg or CompareConfig(cup=board.cup.name)
    t0 = time.perf_counter()
    cup = board.cup
    geom = board_geometry(board, world_T_board)
    cand = cell_candidates(board, geom, cfg.candidates, cfg.cells)
    g = cand.grasps
    free = collision_check(geom.geometry, g, cup).ok
    ss = simsuction_seal(geom.geometry, g, cup)
    merged = Grasps(np.full(len(g), BASE_ID), g.position, g.rotation)
    dn = dexnet_seal(geom.merged, merged, cup, check_interior=cfg.dexnet_interior)
    ref = reference_seal(geom.geometry, g, cup, cfg.reference)
    on_loose = np.isin(g.object_id, geom.loose_ids)
    lift_reason = _lift_loose(board, geom, g, free & ref.ok & on_loose, cup, cfg.lift)
    held = free & ref.ok & (~on_loose | (lift_reason == 0))
    cells = [{"label": c.label, "kind": c.kind, "expected": c.expected} for c in board.cells]
    return Comparison(
        config=cfg,
        cells=cells,
        candidates=cand,
        collision_free=free,
        predicted={"dexnet": dn.ok & free, "simsuction": ss.ok & free},
        model_reason={"dexnet": dn.reason, "simsuction": ss.reason},
        reference_ok=ref.ok,
        reference_reason=ref.reason,
        lift_reason=lift_reason,
        held=held,
        world_T_board=geom.world_T_board,
        seconds=time.perf_counter() - t0,
    )


def table_markdown(cmp: Comparison) -> str:
    """Table II and the per-cell breakdown as markdown."""
    t = cmp.table()
    lines = [
        "| model | predicted sealed | held | held rate |",
        "|---|---|---|---|",
    ]
    for m, name in (("dexnet", "DexNet"), ("simsuction", "Sim-Suction")):
        lines.append(f"| {name} | {t[m]['predicted']} | {t[m]['held']} | {t[m]['rate']:.2f} % |")
    lines += [
        "",
        "| cell | kind | expected | candidates | held (any) | DexNet held / predicted | Sim-Suction held / predicted |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in cmp.per_cell():
        lines.append(
            f"| {r['label']} | {r['kind']} | {r['expected'] or '-'} | {r['candidates']} | "
            f"{r['held_any']} | {r['dexnet']['held']} / {r['dexnet']['predicted']} | "
            f"{r['simsuction']['held']} / {r['simsuction']['predicted']} |"
        )
    return "\n".join(lines)


def comparison_picture(board, cmp: Comparison, path) -> None:
    """Top view of the board, one panel per model: each vertical-approach candidate coloured
    by the model's verdict and the outcome (green: predicted sealed and held; red: predicted
    sealed, failed; blue: rejected, would have held; grey: rejected, fails)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    from sim.files import atomic_write_bytes

    T = np.linalg.inv(cmp.world_T_board)
    g = cmp.candidates.grasps
    xy = (g.position @ T[:3, :3].T + T[:3, 3])[:, :2] * 1000
    vertical = cmp.candidates.tilt_deg == 0
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.6))
    r_mm = board.cup.radius * 1000
    for ax, m, name in zip(axes, MODELS, ("DexNet", "Sim-Suction"), strict=True):
        p, h = cmp.predicted[m], cmp.held
        classes = [
            (p & h, "#2ca02c", "predicted sealed, held"),
            (p & ~h, "#d62728", "predicted sealed, failed"),
            (~p & h, "#1f77b4", "rejected, would hold"),
            (~p & ~h, "#bbbbbb", "rejected, fails"),
        ]
        for sel, colour, label in classes:
            s = sel & vertical
            ax.scatter(xy[s, 0], xy[s, 1], s=9, c=colour, label=label, linewidths=0)
        for c in board.cells:
            x0, y0 = (np.asarray(c.center) - c.size / 2) * 1000
            ax.add_patch(Rectangle((x0, y0), c.size * 1000, c.size * 1000, fill=False, lw=0.8))
            ax.add_patch(Circle(np.asarray(c.center) * 1000, r_mm, fill=False, lw=0.5, ls="--"))
            ax.text(x0 + 1, y0 + c.size * 1000 - 1, f"{c.label} {c.kind}", fontsize=7, va="top")
        tx0, ty0, tx1, ty1 = (v * 1000 for v in board.tag_sheet)
        ax.add_patch(Rectangle((tx0, ty0), tx1 - tx0, ty1 - ty0, fill=True, alpha=0.15, lw=0))
        ax.text((tx0 + tx1) / 2, (ty0 + ty1) / 2, "tag sheet", ha="center", va="center", fontsize=8)
        ax.set_xlim(0, board.size[0] * 1000)
        ax.set_ylim(0, board.size[1] * 1000)
        ax.set_aspect("equal")
        t = cmp.table()[m]
        ax.set_title(
            f"{name}: {t['held']} of {t['predicted']} predicted sealed held ({t['rate']:.1f} %)"
        )
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, markerscale=2)
    fig.suptitle(
        f"Testboard for {board.cup.name}: vertical-approach candidates (dashed: the cup at "
        "the cell centre); outcome from the reference seal model and the lift"
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


__all__ = [
    "CandidateConfig",
    "CompareConfig",
    "Comparison",
    "cell_candidates",
    "compare_in_twin",
    "comparison_picture",
    "table_markdown",
]
