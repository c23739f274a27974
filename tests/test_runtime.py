"""The one loop of lab.runtime: determinism, commands at step boundaries, modes, refused values, trials."""

from __future__ import annotations

import numpy as np
import pytest
from fake_learners import fake_hierarchy_factory

from lab.agent import SetExploration, SetTarget
from lab.config import load_scenario
from lab.errors import UserError
from lab.experiments.random_walk import RandomWalk
from lab.runtime import (
    LoadScenario,
    NewTrial,
    Pause,
    Play,
    Runtime,
    SetSpeed,
    StartRecording,
    StepOnce,
    StopRecording,
    new_items,
)
from lab.sim import Simulation, seeded
from lab.world.commands import MoveBall, SetBallDiameter


@pytest.fixture
def live():
    rt = Runtime("random-walk", seed=0, mode="paused").start()
    yield rt
    rt.stop()


def test_a_live_session_drives_exactly_as_the_headless_random_walk():
    rt = Runtime("random-walk", seed=3, mode="paused")
    f = rt.advance(150)
    sc = load_scenario("random-walk")
    sim = Simulation(sc, seed=3)
    walk = RandomWalk(sc.walk, seeded(4, 1)[0])
    walk.begin_trial(sim.reset())
    for _ in range(150):
        st = sim.step(walk.act())
    assert f.step == 150 and f.last.snapshot == st.snapshot
    again = Runtime("random-walk", seed=3, mode="paused").advance(150)
    assert np.array_equal(again.trail, f.trail)


def test_world_commands_wait_for_the_next_step_boundary(live):
    f0 = live.frame
    live.call(MoveBall(1.0, 0.5))
    assert live.frame.last.snapshot.ball == f0.last.snapshot.ball  # queued, not applied mid-step
    live.call(StepOnce(1))
    f = live.wait_for(lambda f: f.step == f0.step + 1)
    assert f.last.snapshot.ball == pytest.approx((1.0, 0.5), abs=0.02)
    assert "moved-ball" in f.last.snapshot.events


def test_pause_stops_the_counter_and_play_restarts_it(live):
    live.call(Play("fast"))
    live.wait_for(lambda f: f.step > 20 and f.mode == "fast")
    live.call(Pause())
    n = live.wait_for(lambda f: f.mode == "paused").step
    import time

    time.sleep(0.2)
    assert live.frame.step == n
    live.call(StepOnce(5))
    live.wait_for(lambda f: f.step == n + 5)
    live.call(SetSpeed(2.0))
    assert live.frame.mode == "paused"  # choosing a speed does not start the loop
    live.call(Play())
    f = live.wait_for(lambda f: f.step > n + 8)
    assert f.mode == "realtime" and f.speed == 2.0


def test_bad_values_are_refused_and_nothing_changes(live):
    d0, speed0, seed0 = live.frame.last.snapshot.ball_diameter, live.frame.speed, live.frame.seed
    with pytest.raises(UserError, match=r"ball diameter = 5.0: must be a number in \[0.05, 1\]"):
        live.call(SetBallDiameter(5.0))
    with pytest.raises(UserError, match="exploration rate = 1.5"):
        live.call(SetExploration(1.5))
    with pytest.raises(UserError, match="random-walk agent does not take"):
        live.call(SetExploration(0.2))
    with pytest.raises(UserError, match="speed = 100"):
        live.call(SetSpeed(100.0))
    with pytest.raises(UserError, match="unknown scenario 'nope'"):
        live.call(LoadScenario("nope"))
    with pytest.raises(UserError, match="seed = -1"):
        live.call(LoadScenario("random-walk", -1))
    with pytest.raises(UserError, match="outside the field"):
        live.call(MoveBall(40.0, 0.0))
    live.call(StepOnce(3))
    f = live.wait_for(lambda f: f.step >= 3)
    assert f.last.snapshot.ball_diameter == d0 and f.scenario.name == "random-walk"
    assert f.speed == speed0 and f.seed == seed0 and f.mode == "paused"
    assert "outside the field" in f.notice.text and f.notice.level == "warning"


def test_a_scenario_without_an_agent_runs_as_a_random_walk(live):
    live.call(LoadScenario("pca-goal", 2))
    f = live.frame
    assert f.scenario.name == "pca-goal" and f.seed == 2 and "random walk" in f.notice.text
    with pytest.raises(UserError, match="no ball"):
        live.call(MoveBall(0.0, 0.0))
    live.call(StepOnce(10))
    assert live.wait_for(lambda f: f.step == 10).last.snapshot.ball is None


def test_trials_end_reset_and_are_counted(tmp_path):
    toml = tmp_path / "short.toml"
    world = load_scenario("random-walk").path.parent / "_world.toml"
    toml.write_text(f'[scenario]\nkind = "approach"\nextends = "{world}"\n[task]\nkind = "reach"\n'
                    f'time_limit = 0.3\n[omni]\nenabled = false\n')
    rt = Runtime(toml, seed=0, mode="paused")
    f = rt.advance(35)
    # 0.3 s of 30 ms steps: 10 steps (11 when the float clock lands just below the limit)
    assert f.trial == 3 and len(f.history.trial) == 3 and set(f.history.steps.tolist()) <= {10, 11}
    assert any("trial 0 ended: timeout" in e.text for e in f.log)
    rt.apply(NewTrial())
    f = rt.advance(0)
    assert f.trial == 4 and f.trial_step == 0


def test_a_failing_agent_pauses_the_loop_with_a_message():
    class Broken(RandomWalk):
        def act(self, step=None):
            if self.rng.random() < 0.2:
                raise ValueError("boom")
            return super().act(step)

    def factory(scenario, sim, rng):
        return Broken(scenario.walk, rng), ""

    rt = Runtime("random-walk", 0, make_agent=factory, mode="fast").start()
    try:
        f = rt.wait_for(lambda f: f.mode == "paused" and f.notice is not None)
        assert "boom" in f.notice.text and f.notice.level == "error"
        rt.call(StepOnce(1))  # the loop still takes commands
    finally:
        rt.stop()


def test_agent_events_and_escalation_reach_the_log():
    rt = Runtime("random-walk", 0, make_agent=fake_hierarchy_factory, mode="paused")
    rt.apply(SetTarget(centroids={"perspective/goal": (0.72, 0.31)}))
    f = rt.advance(1)
    assert f.learner.layers[0].active == 1
    texts = [e.text for e in f.log]
    assert "target set: module 1 activated" in texts
    assert any(t.startswith("escalation: layer 0 module 1") for t in texts)
    with pytest.raises(UserError, match=r"x and y must be in \[0, 1\]"):
        rt.apply(SetTarget(centroids={"perspective/goal": (1.5, 0.2)}))
    with pytest.raises(UserError, match="camera/object"):
        rt.apply(SetTarget(centroids={"side/goal": (0.5, 0.2)}))


def test_recording_from_a_live_session(tmp_path, live):
    from rerun.chunk import RrdReader

    path = tmp_path / "live.rrd"
    live.call(StartRecording(str(path)))
    with pytest.raises(UserError, match="already recording"):
        live.call(StartRecording(str(tmp_path / "b.rrd")))
    live.call(StepOnce(20))
    live.wait_for(lambda f: f.step == 20)
    live.call(StopRecording())
    assert live.frame.recording.active is False and live.frame.recording.size_bytes > 1000
    paths = {c.entity_path for c in RrdReader(str(path)).store().stream()}
    assert {"/world/robot", "/camera/perspective/image", "/events"} <= paths
    with pytest.raises(UserError, match="must end in .rrd"):
        live.call(StartRecording(str(tmp_path / "x.txt")))


def test_new_items_of_a_sliding_window():
    assert new_items([1, 2, 3], [2, 3, 4, 5]) == [4, 5]
    assert new_items([], ["a"]) == ["a"]
    assert new_items(["a", "b"], ["a", "b"]) == []
    assert new_items([1, 2], [7, 8]) == [7, 8]


def test_a_live_ch3_session_runs_the_real_learner_and_its_view_draws_it():
    """The dashboard's loop drives the chapter-3 learner as `lab run ch3-shoot` would; its Fig. 3.7 view
    renders the learner's own snapshot."""
    from lab.learn.snapshots import Ch3Snapshot
    from lab.server.views import view_for

    rt = Runtime("ch3-shoot", seed=0, mode="paused")
    f = rt.advance(600)
    assert f.agent_name == "ch3" and isinstance(f.learner, Ch3Snapshot)
    assert f.step == 600 and f.trial >= 1  # 600 steps of 30 ms (18 s) outlast the 12 s time limit
    assert sum(f.learner.n_data) > 0 and f.learner.q.shape[0] == len(f.learner.states)
    assert view_for(f.learner).__name__ == "Ch3View"
