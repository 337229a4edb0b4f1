from __future__ import annotations

import json

from typer.testing import CliRunner

from sim.cli import app


def test_scene_and_show_commands(tmp_path):
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "scene",
            "--seed",
            "3",
            "-n",
            "3",
            "--level",
            "1",
            "--views",
            "2",
            "--out",
            str(tmp_path),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["objects"] + out["removed"] == 3
    assert (tmp_path / "scene_000003" / "cloud.npz").is_file()
    res = runner.invoke(app, ["show", out["path"], "--out", str(tmp_path / "pics"), "--json"])
    assert res.exit_code == 0, res.output
    pics = json.loads(res.stdout.strip().splitlines()[-1])["pictures"]
    assert any(p.endswith("cloud_top_objects.png") for p in pics)


def test_bad_objects_folder_is_a_clear_error_not_a_traceback(tmp_path):
    (tmp_path / "empty.obj").write_text("")
    res = CliRunner().invoke(
        app, ["scene", "--objects", str(tmp_path), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2
    assert "no valid mesh" in res.output
    assert "Traceback" not in res.output
