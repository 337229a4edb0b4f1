"""One run config, logged whole: it survives JSON exactly, and replay rebuilds it (also
from logs written before it existed)."""

from __future__ import annotations

import json

import pytest

from deploy.log.replay import logged_run
from deploy.pick import PickConfig, RunConfig
from deploy.planning.planner import PlanConfig
from deploy.robot.twin import CalibrationError, TwinConfig
from policy.layer import LayerConfig
from policy.segmentation.base import SegmenterConfig
from sim.errors import ConfigError


def _run() -> RunConfig:
    pick = PickConfig(
        policy="dexnet",
        prompt="the red box",
        top_k=7,
        layer=LayerConfig(per_object=12, min_score=0.3),
        fallback_layer=None,
        plan=PlanConfig(via_heights=(0.2,), carry_raise=(0.0, 0.1)),
    )
    twin = TwinConfig(
        seed=5, level="mix", calibration=CalibrationError(seed=3), clock_start_ns=7, substeps=3
    )
    return RunConfig("sim", "--robot sim", pick, SegmenterConfig("sim"), "bellows_15mm", twin)


def test_the_run_config_survives_json_exactly():
    run = _run()
    back = RunConfig.from_dict(json.loads(json.dumps(run.to_dict())))
    assert back == run
    assert back.pick.plan.via_heights == (0.2,) and back.twin.calibration.seed == 3
    assert logged_run({"run": run.to_dict()}, "x.mcap") == run


def test_a_logged_run_with_an_unknown_key_is_named():
    d = _run().to_dict()
    d["pick"]["layer"]["per_objet"] = 3
    with pytest.raises(ConfigError, match=r"run.pick.layer: unknown keys \['per_objet'\]"):
        RunConfig.from_dict(d)


def test_logs_before_the_run_config_still_give_their_settings():
    meta = dict(
        twin={
            k: v
            for k, v in json.loads(json.dumps(_run().to_dict()))["twin"].items()
            if k not in ("calibration", "clock_start_ns")
        }
        | {"seed": 9},
        pick=dict(policy="baseline", top_k=3, load_points=4, give_up_after=1),
        segmenter=dict(name="geometric"),
    )
    run = logged_run(meta, "old.mcap")
    assert run.twin.seed == 9 and run.twin.calibration == CalibrationError.none()
    assert run.pick.policy == "baseline" and run.pick.top_k == 3 and run.pick.load_points == 4
    assert run.pick.layer == PickConfig().layer  # not logged then: the defaults


def test_the_camera_calibration_is_logged_whole_and_rebuilt():
    import numpy as np

    from calibration.result import (
        CameraCalibration,
        ExtrinsicsCalibration,
        IntrinsicsCalibration,
        calibration_from_data,
        calibration_to_data,
        utc_now,
    )

    k = np.array([[571.2, 0, 320.1], [0, 571.0, 239.2], [0, 0, 1.0]])
    m = np.eye(4)
    m[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    m[:3, 3] = [0.055, 0.02, 0.0225]
    cal = CameraCalibration(
        "fetch_suction",
        "head_camera_rgb_optical_frame",
        IntrinsicsCalibration(utc_now(), "twin", (640, 480), k, np.zeros(5)),
        ExtrinsicsCalibration.from_matrix(m, "head_tilt_link", "twin"),
    )
    run = RunConfig(
        "sim",
        "--robot sim",
        PickConfig(),
        SegmenterConfig("sim"),
        "bellows_15mm",
        TwinConfig(),
        camera_calibration=calibration_to_data(cal),
        camera_calibration_file="cal.yaml",
    )
    back = logged_run({"run": json.loads(json.dumps(run.to_dict()))}, "x.mcap")
    assert back == run
    rebuilt = calibration_from_data(back.camera_calibration, back.camera_calibration_file)
    np.testing.assert_allclose(rebuilt.intrinsics.K, k)
    np.testing.assert_allclose(rebuilt.extrinsics.parent_T_camera, m, atol=1e-12)
    bad = dict(back.camera_calibration, format="sim-suction-calibration/9")
    with pytest.raises(ConfigError, match="cal.yaml: format"):
        calibration_from_data(bad, "cal.yaml")


def test_a_log_written_before_a_setting_existed_replays_as_it_ran():
    run = _run()
    data = json.loads(json.dumps(run.to_dict()))
    assert logged_run({"run": data}, "x.mcap") == run  # written today: as logged
    del data["pick"]["buried_depth"], data["pick"]["plan"]["carry_tilt"]
    del data["twin"]["substeps"]
    old = logged_run({"run": data}, "x.mcap")
    # before 2026-12-24 the loop did not order grasps by depth, nor bound the carry's turn,
    # and the twin stepped its physics once per control step, whatever the default is now
    assert old.pick.buried_depth is None and old.pick.plan.carry_tilt is None
    assert old.pick.buried_radius == run.pick.buried_radius
    assert old.twin.substeps == 1 and old.twin.seed == run.twin.seed
    # the oldest logs: the twin config alone
    legacy = {k: v for k, v in data["twin"].items() if k != "calibration"}
    assert logged_run({"twin": legacy}, "x.mcap").twin.substeps == 1


def test_bad_carry_bounds_are_refused():
    with pytest.raises(ConfigError, match="carry_tilt"):
        PlanConfig(carry_tilt=-0.1)
    with pytest.raises(ConfigError, match="carry_step"):
        PlanConfig(carry_step=0.0)
