"""The twin's object screen: presets draw only models the cup can pick (sim.objects.screen),
recorded in the run's summary and log."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from deploy.cli import PRESET_SCREEN, app
from deploy.log.trial_log import read_trials
from deploy.robot.twin import SimFetch, TwinConfig
from sim.errors import ConfigError
from sim.objects import screen

runner = CliRunner()


def test_a_screened_level2_scene_holds_only_models_that_passed(tmp_path):
    log = tmp_path / "run.mcap"
    res = runner.invoke(
        app,
        ["pick-all", "--num-objects", "8", "--level", "2", "--screen", "0.5", "--scene", "3"]
        + ["--max-attempts", "0", "--log", str(log), "--json"],
    )
    assert res.exit_code == 0, res.output
    rec = json.loads(res.stdout)["scene"]["screen"]
    assert rec["min_share"] == 0.5 and rec["models"] == 21  # every level-2 model was tried
    passed = {k for k, v in rec["shares"].items() if v >= 0.5}
    assert len(passed) == rec["passed"] and 0 < rec["passed"] < 21
    # no torus has a patch the 1.5 cm cup seals on: the rings are all screened out
    assert all(rec["shares"][f"procedural:ring/{i}"] == 0.0 for i in range(3))
    meta = read_trials(log).metadata
    assert len(meta["objects"]) == 8
    cats = {k.split(":")[1].split("/")[0] for k in passed}
    assert {o["category"] for o in meta["objects"].values()} <= cats
    assert meta["screen"]["passed"] == rec["passed"]
    # the whole twin config is logged, the screen with it: replay rebuilds the same scene
    assert meta["run"]["twin"]["screen"] == 0.5


def test_no_screen_without_a_preset_and_the_presets_default():
    assert PRESET_SCREEN == 0.5
    tw = SimFetch(TwinConfig(seed=3, num_objects=2, level="2"))
    try:
        assert tw.screened is None
    finally:
        tw.close()


def test_a_screen_no_model_passes_is_a_clear_error(monkeypatch):
    def none_pass(library, cup, cfg, cache=True):
        return screen.ScreenResult([], {s.source: 0.0 for s in library})

    monkeypatch.setattr(screen, "screen_library", none_pass)
    with pytest.raises(ConfigError, match=r"screen 0.9: none of the 21 level-2 object models"):
        SimFetch(TwinConfig(seed=3, num_objects=2, level="2", screen=0.9))
