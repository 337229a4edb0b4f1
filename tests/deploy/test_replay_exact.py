"""``deploy replay --execute`` moves the twin through the run's states bit for bit: the loop
executes its plan as the log keeps it (:func:`deploy.log.trial_log.as_logged`), and the
replay makes the further views' head and arm moves again, which step the physics."""

import warnings

import numpy as np


def test_a_replay_moves_the_pile_as_the_run_did(tmp_path, monkeypatch):
    """A pile of eight objects in the bin, every attempt with its three head views: after
    every arm and head move of the replay, every object stands exactly where it stood at
    that move in the run. Before, the replay's plans differed from the run's by under a
    nanosecond and one rounding, and the pile was off by up to 2 mm after the first
    approach; the head moves of the further views were not made again at all."""
    from deploy.log.replay import replay_log
    from deploy.log.trial_log import TrialLogger
    from deploy.pick import PickConfig, RunConfig, pick_all
    from deploy.robot.twin import SimFetch, TwinConfig
    from deploy.views import ViewConfig
    from policy.segmentation.base import SegmenterConfig

    warnings.filterwarnings("ignore")
    states: dict[str, list] = {"run": [], "replay": []}
    now = ["run"]
    execute, point_head = SimFetch.execute, SimFetch.point_head

    def pile(t):
        return np.concatenate(
            [np.r_[o.entity.pose.p, o.entity.pose.q] for _, o in sorted(t.objects.items())]
        )

    def recorded_execute(self, traj, until=None):
        out = execute(self, traj, until)
        states[now[0]].append(("arm", len(traj), pile(self)))
        return out

    def recorded_head(self, q):
        out = point_head(self, q)
        states[now[0]].append(("head", 0, pile(self)))
        return out

    monkeypatch.setattr(SimFetch, "execute", recorded_execute)
    monkeypatch.setattr(SimFetch, "point_head", recorded_head)
    t = SimFetch(TwinConfig(seed=3, num_objects=8, level="2", depth_model="carmine"))
    cfg = PickConfig(max_attempts=2, views=ViewConfig(mode="always"))
    run = RunConfig("sim", "test", cfg, SegmenterConfig("geometric"), "bellows_15mm", t.cfg)
    meta = dict(run=run.to_dict(), sensing=dict(depth_model="carmine"))
    meta.update(workspace=t.workspace.to_dict(), cup=t.cup.to_dict())
    log = tmp_path / "pile.mcap"
    with TrialLogger(log, meta) as logger:
        res = pick_all(t, t.cup, cfg, on_attempt=logger.write, oracle=t)
    t.close()
    assert len(res.attempts) == 2
    assert all(len(a.views) == 2 for a in res.attempts)  # head moves in every attempt
    now[0] = "replay"
    rows = replay_log(log, execute=True)["rows"]
    assert [r["replayed_success"] for r in rows] == [a.success for a in res.attempts]
    run_states, replay_states = states["run"], states["replay"]
    assert [s[:2] for s in replay_states] == [s[:2] for s in run_states]
    for k, (a, b) in enumerate(zip(run_states, replay_states, strict=True)):
        assert np.array_equal(a[2], b[2]), (k, a[0], np.abs(a[2] - b[2]).max())
