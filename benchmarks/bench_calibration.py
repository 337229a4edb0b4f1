"""Calibration in the twin against its truth, over seeds of calibration error (issue 14).

Per seed ``s`` (the twin's believed camera is off by 4 mm / 0.3 deg / 0.5 % focal / 1 px
principal point in directions drawn from ``s``; Carmine depth and colour noise):

1. intrinsics: 30 views of the ChArUco board ``charuco:7x5:0.04:0.03`` held in front of
   the head camera (``calibration intrinsics --robot sim``);
2. board pose: a 3 x 4 AprilTag board (5 cm tags, A4) held facing the camera (tilt <= 30
   deg) at 0.6, 0.9 and 1.2 m, the head tilted up so that 1.2 m is above the table; its
   pose from the image with the calibrated intrinsics, and refined with depth;
3. head camera: the 2 x 2 tag plate on the cup at 14 planned poses
   (``calibration head-camera --robot sim``), with the calibrated intrinsics.

Prints a table (median and worst over seeds) and writes one JSON record per seed to
``<cache>/bench/calibration/seed_<s>.json`` (a rerun skips the seeds done; ``--fresh``
redoes them). Usage: ``python benchmarks/bench_calibration.py [--seeds 0-9]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import numpy as np

from calibration.board_pose import estimate_board_pose
from calibration.boards import TagBoard, board_extent, board_image, load_board
from calibration.procedures import (
    DEFAULT_BOARD,
    DEFAULT_PLATE,
    intrinsics_error,
    pose_error,
    rig_frames,
    run_head_camera,
    run_intrinsics,
)
from deploy.calibrate import SimRig
from sim.files import atomic_write_text
from sim.paths import cache_dir

DISTANCES = (0.6, 0.9, 1.2)


def board_pose_errors(rig: SimRig, K, dist, seed: int) -> dict:
    """Tag board at each distance: (mm, deg) error of the image-only and depth-refined pose."""
    import sapien

    t = rig.twin
    board = TagBoard.grid(3, 4, 0.05, 0.012)
    ppm = rig.px_per_m
    picture, extent = board_image(board, ppm), board_extent(board, px_per_m=ppm)
    x0, y0, x1, y1 = extent
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    head = t.head_positions()
    t.drive_head(np.array([head[0], 0.25]))  # look further ahead: 1.2 m stays above the table
    t.wait(1.5)
    cam = t.camera_pose()
    rng = np.random.default_rng([seed, 53])
    out, ent = {}, None
    for d in DISTANCES:
        for _ in range(200):
            axis = np.array([*rng.normal(size=2), 0.0])
            axis /= np.linalg.norm(axis)
            from scipy.spatial.transform import Rotation

            r = Rotation.from_rotvec(np.radians(rng.uniform(0, 30)) * axis).as_matrix()
            c = np.array([*rng.uniform(-0.12, 0.12, 2) * d, d])
            cam_T_board = np.eye(4)
            cam_T_board[:3, :3] = r
            cam_T_board[:3, 3] = c - r @ centre
            corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
            pc = corners @ cam_T_board[:3, :3].T + cam_T_board[:3, 3]
            z = (pc @ cam[:3, :3].T + cam[:3, 3])[:, 2]
            uv = pc[:, :2] / pc[:, 2:] * K[0, 0] + K[:2, 2]
            if z.min() > 0.03 and np.all((uv > 5) & (uv < [635, 475])):
                break
        world_T_board = cam @ cam_T_board
        if ent is None:
            ent = t.show_picture(picture, extent, world_T_board)
        else:
            ent.set_pose(sapien.Pose(world_T_board))
        obs = t.observe()
        img = estimate_board_pose(obs.rgb, K, dist, board)
        dep = estimate_board_pose(obs.rgb, K, dist, board, depth=obs.depth)
        e_img, e_dep = (
            pose_error(img.cam_T_board, cam_T_board),
            pose_error(dep.cam_T_board, cam_T_board),
        )
        out[f"{d:.1f}"] = dict(
            image_mm=e_img[0] * 1e3,
            image_deg=e_img[1],
            depth_mm=e_dep[0] * 1e3,
            depth_deg=e_dep[1],
            used_depth=bool(dep.used_depth),
            sigma_mm=float(np.linalg.norm(img.sigma_translation) * 1e3),
        )
    ent.remove_from_scene()
    t.drive_head(head)
    t.wait(1.5)
    return out


def run_seed(seed: int, views: int, poses: int, head_camera: bool = True) -> dict:
    rec: dict = dict(seed=seed)
    t0 = time.perf_counter()
    rig = SimRig(error_seed=seed)
    out = cache_dir("bench/calibration") / f"seed_{seed}_{time.time_ns()}.yaml"
    out.unlink(missing_ok=True)
    try:
        truth = rig.truth()
        frames = [
            (f.name, f.rgb)
            for f in rig_frames(rig, "board", load_board(DEFAULT_BOARD), views, seed)
        ]
        res, cal = run_intrinsics(
            frames, load_board(DEFAULT_BOARD), rig.source, rig.robot, rig.camera_frame, out, True
        )
        rec["intrinsics"] = dict(
            after=intrinsics_error(res.K, truth.K),
            before=intrinsics_error(truth.believed_K, truth.K),
            views=len(res.accepted),
            rms_px=res.rms,
        )
        rec["t_intrinsics_s"] = time.perf_counter() - t0
        K, dist = res.K, res.dist
        rec["board_pose"] = board_pose_errors(rig, K, dist, seed)
        if not head_camera:
            rec["seconds"] = time.perf_counter() - t0
            return rec
        t1 = time.perf_counter()
        plate = load_board(DEFAULT_PLATE)
        pframes = rig_frames(rig, "plate", plate, poses, seed)
        he, cal, refused = run_head_camera(
            pframes,
            plate,
            K,
            dist,
            rig.source,
            rig.robot,
            rig.camera_frame,
            rig.camera_mount,
            out,
            True,
        )
        after = pose_error(cal.extrinsics.parent_T_camera, truth.mount_T_camera)
        before = pose_error(truth.believed_mount_T_camera, truth.mount_T_camera)
        rec["head_camera"] = dict(
            before_mm=before[0] * 1e3,
            before_deg=before[1],
            after_mm=after[0] * 1e3,
            after_deg=after[1],
            poses_taken=len(pframes),
            poses_used=he.n_poses_used,
            rms_px=he.rms_px,
        )
        rec["t_head_camera_s"] = time.perf_counter() - t1
    finally:
        rig.close()
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def table(recs: list[dict]) -> str:
    def med_max(vals):
        v = np.abs(np.array(vals, float))
        return f"{np.median(v):.3g} / {v.max():.3g}"

    rows = ["| quantity | median / worst over seeds | goal |", "|---|---|---|"]
    for k, unit, scale in (("fx", "%", 100), ("fy", "%", 100), ("cx", "px", 1), ("cy", "px", 1)):
        before = med_max([r["intrinsics"]["before"][k] * scale for r in recs])
        after = med_max([r["intrinsics"]["after"][k] * scale for r in recs])
        goal = "0.5 %" if unit == "%" else "-"
        rows.append(
            f"| intrinsics {k} error ({unit}), before -> after | {before} -> {after} | {goal} |"
        )
    for d in DISTANCES:
        key = f"{d:.1f}"
        for src in ("image", "depth"):
            mm = med_max([r["board_pose"][key][f"{src}_mm"] for r in recs])
            deg = med_max([r["board_pose"][key][f"{src}_deg"] for r in recs])
            rows.append(
                f"| board pose at {key} m, {src} (mm; deg) | {mm}; {deg} | 2 mm / 0.5 deg |"
            )
    hc = [r["head_camera"] for r in recs if "head_camera" in r]
    if not hc:
        return "\n".join(rows)
    rows.append(
        f"| head camera before (mm; deg) | {med_max([h['before_mm'] for h in hc])}; "
        f"{med_max([h['before_deg'] for h in hc])} | - |"
    )
    rows.append(
        f"| head camera after (mm; deg) | {med_max([h['after_mm'] for h in hc])}; "
        f"{med_max([h['after_deg'] for h in hc])} | 3 mm / 0.3 deg |"
    )
    rows.append(
        f"| plate poses used / taken | {med_max([h['poses_used'] for h in hc])} / {med_max([h['poses_taken'] for h in hc])} | - |"
    )
    rows.append(f"| wall time per seed (s) | {med_max([r['seconds'] for r in recs])} | - |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--views", type=int, default=30)
    ap.add_argument("--poses", type=int, default=14)
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--no-head-camera", action="store_true", help="intrinsics and board pose only")
    ap.add_argument("--tag", default="", help="name the records (seed_<s><tag>.json)")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    folder = cache_dir("bench/calibration")
    recs = []
    for s in _seeds(a.seeds):
        f = folder / f"seed_{s}{a.tag}.json"
        if f.is_file() and not a.fresh:
            recs.append(json.loads(f.read_text()))
            continue
        rec = run_seed(s, a.views, a.poses, not a.no_head_camera)
        atomic_write_text(f, json.dumps(rec, indent=1))
        recs.append(rec)
        hc = rec.get("head_camera")
        done = f", head camera {hc['after_mm']:.2f} mm / {hc['after_deg']:.3f} deg" if hc else ""
        print(
            f"seed {s}: fx {rec['intrinsics']['after']['fx']:+.3%}{done}, {rec['seconds']:.0f} s",
            flush=True,
        )
    print(table(recs))
    print(f"seeds {a.seeds}: {len(recs)} runs; records in {folder}")


if __name__ == "__main__":
    main()
