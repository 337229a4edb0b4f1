"""Segmentation on the twin's head camera (issue 12): instance recall / precision, prompt
accuracy and time per frame, per backend.

Frames: held-out twin scenes (seeds 2000.., never used to tune the segmenter nor in
Table III), the paper's presets (level1: 20 primitives on the table, level2: 40 objects
in a bin, mix: 60 in a bin), the realistic head camera (Carmine depth and RGB model,
calibration error), the arm at home. Each frame is what the pick loop's segmenter gets:
the arm removed with its collision spheres, nothing outside the workspace box. Frames are
cached (``<cache>/bench_segmentation/``), so a rerun only adds what is missing.

Ground truth: the renderer's masks where the camera returned depth; objects with at least
``min_pixels`` (150) such pixels. A prediction matches an object at IoU >= 0.5 (one to one,
best IoU first). Prompt accuracy: for level-1 frames, prompts "the <colour> <noun>" (and
synonyms: "crimson", "navy", "cube", "orb", ...) naming one visible object whose colour and
category are unique in the frame; right when the best instance has IoU >= 0.5 with it.

  .venv/bin/python benchmarks/bench_segmentation.py --scenes 10 [--backends geometric,sim]
      [--gdsam-random full]   # time Grounding DINO + SAM at their real sizes (random weights)
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

PRESETS = {"level1": (20, "1"), "level2": (40, "2"), "mix": (60, "mix")}
SYNONYMS = {  # prompt word -> the catalogue word it stands for
    "red": ["red", "crimson", "scarlet"],
    "blue": ["blue", "navy"],
    "green": ["green", "emerald"],
    "yellow": ["yellow", "golden"],
    "purple": ["purple", "violet"],
    "grey": ["grey", "gray"],
    "box": ["box", "cube", "block"],
    "ball": ["ball", "sphere", "orb"],
    "cylinder": ["cylinder", "can"],
}


def frame_path(root: Path, preset: str, seed: int) -> Path:
    return root / f"{preset}_{seed}.npz"


def make_frame(preset: str, seed: int, out: Path) -> None:
    """Build the twin scene, observe once, save what the segmenter gets and the truth."""
    from deploy.pick import perceive
    from deploy.planning.planner import make_planner
    from deploy.robot.twin import SimFetch, TwinConfig
    from sim.files import atomic_open
    from sim.suction.cup import load_cup

    n, level = PRESETS[preset]
    cup = load_cup()
    robot = SimFetch(TwinConfig(seed=seed, num_objects=n, level=level), cup)
    obs = robot.observe()
    planner = make_planner(robot.workspace, cup)
    depth = perceive(obs, planner, robot.workspace.crop).workspace
    truth = np.where(depth > 0, obs.seg, 0).astype(np.int32)
    with atomic_open(out, "wb") as f:
        np.savez_compressed(
            f,
            rgb=obs.rgb,
            depth=depth,
            K=obs.K,
            truth=truth,
            catalogue=json.dumps({str(k): v for k, v in robot.catalogue().items()}),
        )


def frame_from_log(mcap: Path, out: Path) -> None:
    """The first frame of a pick-all log (the scene before any pick), made what the loop's
    segmenter got: the arm filtered with the twin's collision spheres, the workspace crop."""
    from deploy.log.replay import logged_workspace
    from deploy.log.trial_log import read_trials
    from deploy.pick import perceive
    from deploy.planning.planner import make_planner
    from sim.files import atomic_open
    from sim.suction.cup import load_cup

    tf = read_trials(mcap)
    obs = tf.attempts[0].observation
    ws = logged_workspace(tf.metadata, mcap)
    planner = make_planner(ws, load_cup())
    depth = perceive(obs, planner, ws.crop).workspace
    truth = np.where(depth > 0, obs.seg, 0).astype(np.int32)
    cat = {
        str(k): dict(name=v["name"], color=v["color"], category=v["category"])
        for k, v in tf.metadata["objects"].items()
    }
    with atomic_open(out, "wb") as f:
        np.savez_compressed(
            f, rgb=obs.rgb, depth=depth, K=obs.K, truth=truth, catalogue=json.dumps(cat)
        )


#: px: a truth object this large is "well seen" (about a 6 cm square at 1.1 m): in a bin,
#: half the objects are slivers between others, which no pick targets before they are
#: uncovered; recall is also given over the well-seen ones
WELL_SEEN_PX = 2000


def match(pred: np.ndarray, truth: np.ndarray, min_pixels: int) -> tuple[int, int, int, int, int]:
    """(objects, predictions, matched at IoU >= 0.5 (one to one), well-seen objects (of
    :data:`WELL_SEEN_PX` or more), well-seen matched)."""
    gt = [
        i
        for i, c in zip(*np.unique(truth[truth > 0], return_counts=True), strict=True)
        if c >= min_pixels
    ]
    pr = [i for i in np.unique(pred) if i > 0]
    pairs = []
    for g in gt:
        gm = truth == g
        for p in np.unique(pred[gm]):
            if p == 0:
                continue
            pm = pred == p
            iou = (gm & pm).sum() / (gm | pm).sum()
            if iou >= 0.5:
                pairs.append((iou, g, p))
    used_g, used_p = set(), set()
    for _, g, p in sorted(pairs, reverse=True):
        if g not in used_g and p not in used_p:
            used_g.add(g)
            used_p.add(p)
    big = {g for g in gt if (truth == g).sum() >= WELL_SEEN_PX}
    return len(gt), len(pr), len(used_g), len(big), len(big & used_g)


def prompts_for(truth: np.ndarray, cat: dict, rng: np.random.Generator, k: int, min_px: int):
    """Up to ``k`` (prompt, object id) naming a visible object unique by colour + noun."""
    ids, counts = np.unique(truth[truth > 0], return_counts=True)
    vis = [int(i) for i, c in zip(ids, counts, strict=True) if c >= 4 * min_px]
    keys = {}
    for i in vis:
        o = cat[str(i)]
        keys.setdefault((o["color"], o["category"]), []).append(i)
    unique = [(key, v[0]) for key, v in keys.items() if len(v) == 1]
    rng.shuffle(unique)
    out = []
    for (colour, noun), oid in unique[:k]:
        c = rng.choice(SYNONYMS.get(colour, [colour]))
        w = rng.choice(SYNONYMS.get(noun, [noun]))
        out.append((f"the {c} {w}", oid))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=10, help="scenes per preset")
    ap.add_argument("--seed0", type=int, default=2000)
    ap.add_argument(
        "--logs",
        type=Path,
        help="also take the first frame of each pick-all log in LOGS/<preset>/scene*.mcap "
        "(e.g. runs/deploy/realistic/analytic)",
    )
    ap.add_argument("--presets", default="level1,level2,mix")
    ap.add_argument("--backends", default="geometric,sim")
    ap.add_argument("--prompts", type=int, default=30, help="attribute prompts (level 1)")
    ap.add_argument("--gdsam-random", choices=["none", "tiny", "full"], default="none")
    ap.add_argument("--json", type=Path, help="write the results here too")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")

    from policy.segmentation import SegmenterConfig, get_segmenter, label_image
    from sim.paths import cache_dir

    root = cache_dir("bench_segmentation")
    presets = args.presets.split(",")
    for preset in presets:
        for s in range(args.scenes):
            f = frame_path(root, preset, args.seed0 + s)
            if not f.is_file():
                t = time.perf_counter()
                make_frame(preset, args.seed0 + s, f)
                print(f"frame {f.name}: {time.perf_counter() - t:.0f} s", flush=True)

    backends = {}
    for name in args.backends.split(","):
        if name == "sim":
            backends[name] = None  # built per frame from its truth
        else:
            backends[name] = get_segmenter(SegmenterConfig(name))
    if args.gdsam_random != "none":
        from policy.segmentation.random_models import write_random_models

        w = write_random_models(root / f"random_{args.gdsam_random}", size=args.gdsam_random)
        cfg = SegmenterConfig("groundingdino-sam", weights=str(w))
        backends["groundingdino-sam (random weights)"] = get_segmenter(cfg)

    log_frames: dict[str, list[Path]] = {p: [] for p in presets}
    if args.logs is not None:
        for preset in presets:
            for mcap in sorted((args.logs / preset).glob("scene*.mcap")):
                if not Path(str(mcap) + ".done").is_file():
                    continue
                f = root / f"log_{args.logs.parent.name}_{preset}_{mcap.stem}.npz"
                if not f.is_file():
                    frame_from_log(mcap, f)
                log_frames[preset].append(f)

    def frames(preset):
        paths = [frame_path(root, preset, args.seed0 + s) for s in range(args.scenes)]
        for f in paths + log_frames[preset]:
            z = np.load(f)
            yield f.stem, z, json.loads(str(z["catalogue"]))

    def run(name, z, cat, prompt):
        if backends[name] is None:
            seg = get_segmenter(
                SegmenterConfig("sim"),
                truth=lambda: z["truth"],
                catalogue={int(k): v for k, v in cat.items()},
            )
        else:
            seg = backends[name]
        t = time.perf_counter()
        inst = seg.segment(z["rgb"], z["depth"], z["K"], prompt)
        return inst, time.perf_counter() - t

    min_px = SegmenterConfig().min_pixels
    results: dict = {"instances": {}, "prompts": {}, "seconds": {}}
    for name in backends:
        secs = []
        for preset in presets:
            n_gt = n_pr = n_ok = n_big = n_big_ok = n_frames = 0
            for _seed, z, cat in frames(preset):
                inst, dt = run(name, z, cat, "all objects")
                secs.append(dt)
                g, p, m, b, bm = match(label_image(inst, z["depth"].shape), z["truth"], min_px)
                n_gt, n_pr, n_ok = n_gt + g, n_pr + p, n_ok + m
                n_big, n_big_ok, n_frames = n_big + b, n_big_ok + bm, n_frames + 1
            results["instances"][(name, preset)] = dict(
                frames=n_frames,
                objects=n_gt,
                predictions=n_pr,
                recall=n_ok / max(1, n_gt),
                precision=n_ok / max(1, n_pr),
                well_seen=n_big,
                recall_well_seen=n_big_ok / max(1, n_big),
            )
        results["seconds"][name] = float(np.median(secs))
        if "level1" in presets:
            rng = np.random.default_rng(0)
            right = total = 0
            wrong = []
            per_frame = max(1, -(-args.prompts // (args.scenes + len(log_frames["level1"]))))
            for _seed, z, cat in frames("level1"):
                for prompt, oid in prompts_for(z["truth"], cat, rng, per_frame, min_px):
                    if total >= args.prompts:
                        break
                    inst, _ = run(name, z, cat, prompt)
                    gm = z["truth"] == oid
                    ok = bool(inst) and (gm & inst[0].mask).sum() / (gm | inst[0].mask).sum() >= 0.5
                    right += ok
                    total += 1
                    if not ok:
                        wrong.append(f"{prompt} (scene {_seed}: {[i.label for i in inst[:3]]})")
            results["prompts"][name] = dict(right=right, total=total, wrong=wrong)

    print(
        "\n| backend | preset | frames | objects | predictions | recall | precision "
        f"| well seen (>= {WELL_SEEN_PX} px) | their recall |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for (name, preset), r in results["instances"].items():
        print(
            f"| {name} | {preset} | {r['frames']} | {r['objects']} | {r['predictions']} | "
            f"{100 * r['recall']:.1f} % | {100 * r['precision']:.1f} % | {r['well_seen']} | "
            f"{100 * r['recall_well_seen']:.1f} % |"
        )
    print("\n| backend | prompt accuracy | s / frame (median) |")
    print("| --- | ---: | ---: |")
    for name in backends:
        p = results["prompts"].get(name)
        acc = f"{p['right']} / {p['total']}" if p else "-"
        print(f"| {name} | {acc} | {results['seconds'][name]:.2f} |")
    for name, p in results["prompts"].items():
        for w in p["wrong"]:
            print(f"  {name} wrong: {w}")
    if args.json:
        out = dict(
            results, instances={f"{k[0]}/{k[1]}": v for k, v in results["instances"].items()}
        )
        args.json.write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
