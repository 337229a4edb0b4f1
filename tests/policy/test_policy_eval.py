"""The online evaluation: its physics oracle agrees with the dataset's labels, the cuts,
and the commands end to end."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from policy.cli import app
from policy.evaluate import Oracle, cut_sizes
from sim.grasp import Grasps
from sim.scene_dir import read_scene
from sim.suction.cup import load_cup

runner = CliRunner()


def test_cut_sizes_follow_the_paper():
    assert cut_sizes(0) == {"top-1": 0, "top-1%": 0, "top-5%": 0, "top-10%": 0}
    assert cut_sizes(50) == {"top-1": 1, "top-1%": 1, "top-5%": 3, "top-10%": 5}
    assert cut_sizes(1000)["top-1%"] == 10


def test_oracle_agrees_with_the_dataset_labels(annotated_scene):
    rec = read_scene(annotated_scene)
    a = rec.grasps()
    g = Grasps(a["object_id"], a["position"], a["rotation"])
    oracle = Oracle(
        annotated_scene,
        load_cup(),
        dynamics=True,
        lift=__import__("sim.suction.dynamics", fromlist=["LiftConfig"]).LiftConfig(),
    )
    ok = oracle.check(g)
    static = (a["q_collision"] == 1) & (a["q_seal"] == 1)
    # collision and seal are the same geometry: exact agreement where they fail
    assert not ok[~static].any()
    # the lift runs in the scene rebuilt from the recorded settled poses
    q = a["q"] == 1
    assert q.sum() >= 3
    agree = np.mean(ok[static] == q[static])
    assert agree >= 0.8, agree
    # a grasp in mid-air (5 cm above a positive) fails
    i = int(np.nonzero(q)[0][0])
    air = Grasps([a["object_id"][i]], [a["position"][i] + [0, 0, 0.05]], [a["rotation"][i]])
    assert not oracle.check(air)[0]


def test_policy_eval_command_prints_table_iv_and_writes_csv(annotated_scene, tmp_path):
    csv_path = tmp_path / "t4.csv"
    res = runner.invoke(
        app, ["eval", "--data", str(annotated_scene.parent), "--csv", str(csv_path), "--json"]
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    table = out["table"]["similar"]
    assert set(table) == {"analytic", "baseline", "dexnet"}
    for cell in table.values():
        assert cell["frames"] == 1
        assert all(0.0 <= cell[k] <= 1.0 for k in ("top-1", "top-1%", "top-5%", "top-10%"))
    assert csv_path.read_text().startswith("set,policy,top-1")
    res = runner.invoke(
        app,
        [
            "eval",
            "--data",
            str(annotated_scene.parent),
            "--csv",
            str(csv_path),
            "--policies",
            "analytic",
        ],
    )
    assert res.exit_code == 0 and "| analytic |" in res.stdout


def test_policy_predict_command(annotated_scene, tmp_path):
    png = tmp_path / "p.png"
    res = runner.invoke(
        app,
        [
            "predict",
            "--cloud",
            str(annotated_scene),
            "--policy",
            "baseline",
            "--top",
            "3",
            "--out",
            str(png),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert len(out["grasps"]) == 3 and png.stat().st_size > 0
    s = [g["score"] for g in out["grasps"]]
    assert out["n_best"] >= 1
    a = np.array(out["grasps"][0]["approach"])
    assert abs(np.linalg.norm(a) - 1) < 1e-6
    assert s[0] >= max(s[out["n_best"] :], default=0)
    bad = runner.invoke(app, ["predict", "--cloud", str(tmp_path / "nope.npz")])
    assert bad.exit_code == 2 and "no such file" in bad.output
    bad = runner.invoke(app, ["predict", "--cloud", str(annotated_scene), "--policy", "magic"])
    assert bad.exit_code == 2 and "unknown policy" in bad.output


def test_predict_on_a_cloud_file_without_masks(annotated_scene, tmp_path):
    rec = read_scene(annotated_scene)
    c = rec.cloud()
    f = tmp_path / "cloud.npz"
    np.savez(f, points=c.points)  # no normals, no masks
    res = runner.invoke(app, ["predict", "--cloud", str(f), "--policy", "analytic", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert len(out["grasps"]) >= 1 and out["grasps"][0]["score"] > 0
