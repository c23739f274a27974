"""Saved learners (issue 15): the file format, its round trip, and every kind of bad file refused."""

from __future__ import annotations

import json
import math
import zipfile
from collections import deque

import numpy as np
import pytest
from test_ch4_agent import FAST, ToyWorld, drive

from lab.agent import run_trial
from lab.config import load_scenario
from lab.errors import UserError
from lab.experiments import ch3, ch4
from lab.learn.snapshots import SplitEvent
from lab.learnerfile import (
    FORMAT_VERSION,
    LearnerFileError,
    _decode,
    _encode,
    _Packer,
    load_learner,
    read_learner,
    read_manifest,
    save_learner,
    scenario_of,
)
from lab.sim import Simulation, seeded
from lab.simstate import restore_simulation
from lab.world.commands import MoveRobot, SetBallDiameter

# -- the encoding -----------------------------------------------------------------------------------------


def _round(obj):
    pk = _Packer()
    structure = json.loads(json.dumps(_encode(obj, pk, "state")))
    return _decode(structure, pk.buffers())


def test_nested_values_come_back_with_their_types():
    obj = {"q": np.arange(12.0).reshape(3, 4), "ids": np.array([3, 1, 2], np.int64), "mask": np.array([True, False]),
           "img": np.zeros((2, 3, 3), np.uint8), "empty": np.zeros((0, 5)), "i32": np.arange(3, dtype=np.int32),
           "t": (1, 2.5, None, "x"), "l": [np.float64(0.1), np.int64(7), np.bool_(True)],
           "int_keys": {3: "a", (1, 2): [1]}, "dollar": {"$a": 1}, "nan": math.nan, "inf": -math.inf,
           "big": 2**127 + 3, "d": deque([1, 2], maxlen=5), "s": {(1, 2), (3, 4)},
           "split": SplitEvent(1, 2, 3, 4, "model", None, 5, 6, np.eye(2)),
           "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)), "big_endian": np.arange(3, dtype=">f8")}
    rng = np.random.default_rng(0)
    rec = [(rng.integers(0, 9, k % 4), rng.random(k % 4), k, k / 7, np.array(k)) for k in range(40)]
    assert "$cols" in _encode(rec, _Packer(), "rec")
    obj["record"] = rec  # stored column by column: many small arrays cost a few buffers
    obj["record_q"] = deque(rec[:30], maxlen=35)
    obj["mixed"] = [(k, None if k % 2 else k) for k in range(20)]  # not columnar: stored item by item
    out = _round(obj)
    for got in (out["record"], list(out["record_q"])):
        assert len(got) == len(rec[:len(got)]) and isinstance(got[0], tuple)
        for a, b in zip(got, rec, strict=False):
            assert [type(x) for x in a] == [type(x) for x in b]
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x, y)
    assert out["record_q"].maxlen == 35 and out["mixed"] == obj["mixed"]
    for k in ("q", "ids", "mask", "img", "empty", "i32", "fortran", "big_endian"):
        assert out[k].dtype == obj[k].dtype.newbyteorder("=") and out[k].shape == obj[k].shape
        np.testing.assert_array_equal(out[k], obj[k])
    assert out["t"] == (1, 2.5, None, "x") and isinstance(out["t"], tuple)
    assert [type(v) for v in out["l"]] == [np.float64, np.int64, np.bool_] and out["l"][0] == 0.1
    assert out["int_keys"] == {3: "a", (1, 2): [1]} and out["dollar"] == {"$a": 1}
    assert math.isnan(out["nan"]) and out["inf"] == -math.inf and out["big"] == 2**127 + 3
    assert isinstance(out["d"], deque) and out["d"].maxlen == 5 and list(out["d"]) == [1, 2]
    assert out["s"] == {(1, 2), (3, 4)}
    assert isinstance(out["split"], SplitEvent) and out["split"].criterion == "model"
    np.testing.assert_array_equal(out["split"].transfer, np.eye(2))
    out["q"][0, 0] = 99.0  # arrays are copies, not views of one buffer
    assert out["q"][0, 0] == 99.0 and obj["q"][0, 0] == 0.0


def test_values_a_file_cannot_hold_are_refused_with_where_they_are():
    with pytest.raises(TypeError, match=r"state\.bad: a object cannot be saved"):
        _encode({"bad": object()}, _Packer(), "state")
    with pytest.raises(TypeError, match=r"state\.arr: arrays of dtype object cannot be saved"):
        _encode({"arr": np.array([None])}, _Packer(), "state")


# -- round trips: the next 1,000 steps are the original's ------------------------------------------------


def _agent_sim(name, overrides, seed=0, factory=None):
    sc = load_scenario(name, overrides)
    sim = Simulation(sc, seed)
    (rng,) = seeded(seed + 1, 1)
    agent = (factory or ch4.make_agent)(sc, rng)
    return sc, sim, agent


@pytest.mark.parametrize("reading", ["region", "policy"])
def test_ch4_round_trip_next_1000_steps_identical(tmp_path, reading):
    """With ``action_reading = "policy"`` a running higher action also carries its lower modules' agreement."""
    sc, sim, agent = _agent_sim("ch4-navigate", FAST + [f"learner.action_reading={reading!r}"])
    step = sim.reset()
    agent.begin_trial(step)
    for _ in range(2500):
        step = sim.step(agent.act(step))
    sim.request(MoveRobot(-1.0, 0.5, 3.0))  # a pending command is part of the world's state
    path = tmp_path / "l.npz"
    m = save_learner(path, agent, sc, 0, {"steps": 2500, "trials": 0}, sim=sim)
    assert m["agent"]["kind"] == "ch4" and m["scenario"]["name"] == "ch4-navigate" and m["steps"] == 2500
    f = read_learner(path, expect_kind="ch4", expect_scenario="ch4-navigate")
    sc2 = scenario_of(f.manifest)
    assert sc2.to_dict() == sc.to_dict()
    sim2 = Simulation(sc2, 0)
    agent2 = ch4.make_agent(sc2, np.random.default_rng(12345))  # another generator: its state is in the file
    agent2.restore(f.agent)
    assert restore_simulation(sim2, f.world) is True
    step2 = sim2.last
    assert step2.snapshot == step.snapshot
    segs = [(c1.seg, c2.seg) for c1, c2 in zip(agent.h.clocks, agent2.h.clocks, strict=True) if c1 and c1.seg]
    for a, b in segs:
        assert (a.agree is None) == (b.agree is None)
        if a.agree is not None:
            np.testing.assert_array_equal(a.agree, b.agree)
    assert any(a.agree is not None for a, _ in segs) == (reading == "policy")
    for _ in range(1000):
        t1, t2 = agent.act(step), agent2.act(step2)
        np.testing.assert_array_equal(t1, t2)
        step, step2 = sim.step(t1), sim2.step(t2)
        assert step.snapshot == step2.snapshot
    assert agent.modules_per_layer() == agent2.modules_per_layer()
    for a, b in zip(agent.h.layers, agent2.h.layers, strict=True):
        np.testing.assert_array_equal(a.Q, b.Q)


def test_ch4_hierarchy_of_several_layers_round_trip(tmp_path):
    sc = load_scenario("ch4-navigate", FAST)
    agent = ch4.make_agent(sc, np.random.default_rng(3))
    world = ToyWorld(1)
    drive(agent, world, 3000)
    assert len(agent.modules_per_layer()) >= 2  # clocks, records and higher layers are in the file
    save_learner(tmp_path / "h.npz", agent, sc, 0, {"steps": 3000, "trials": 0})
    state, manifest = load_learner(tmp_path / "h.npz", expect_kind="ch4")
    other = ch4.make_agent(sc, np.random.default_rng(99))
    other.restore(state)
    w2 = ToyWorld(1)
    w2.bearing, w2.dist = world.bearing, world.dist
    assert np.array_equal(drive(agent, world, 1000), drive(other, w2, 1000))
    for a, b in zip(agent.h.layers, other.h.layers, strict=True):
        np.testing.assert_array_equal(a.Q, b.Q)


def test_ch4_round_trip_while_pursuing_a_target(tmp_path):
    from lab.agent import SetTarget

    sc = load_scenario("ch4-navigate", FAST)
    agent = ch4.make_agent(sc, np.random.default_rng(3))
    world = ToyWorld(1)
    drive(agent, world, 3000)
    agent.handle(SetTarget(centroids={"omni/goal": (0.5, 0.25)}))
    drive(agent, world, 60)  # the strategy holds a module, may have found some unable
    save_learner(tmp_path / "p.npz", agent, sc, 0, {"steps": 3060, "trials": 0})
    other = ch4.make_agent(sc, np.random.default_rng(5))
    other.restore(load_learner(tmp_path / "p.npz")[0])
    assert agent.strategy._came  # regions the robot came from (no_return), kept in the file
    assert other.strategy.save_progress() == agent.strategy.save_progress()
    assert (other.strategy._came, other.strategy._dominant) == (agent.strategy._came, agent.strategy._dominant)
    w2 = ToyWorld(1)
    w2.bearing, w2.dist = world.bearing, world.dist
    assert np.array_equal(drive(agent, world, 500), drive(other, w2, 500))
    assert list(agent.events) == list(other.events)


def test_ch3_round_trip_mid_trial_next_1000_steps_identical(tmp_path):
    sc, sim, agent = _agent_sim("ch3-shoot", ["task.time_limit=4.0"], seed=2, factory=ch3.make_agent)
    for _ in range(3):
        run_trial(sim, agent)
    sim.request(SetBallDiameter(0.3))  # the ball is rebuilt: its shapes' ids must match after loading
    step = sim.reset()
    agent.begin_trial(step)
    for _ in range(50):  # mid-trial, the robot and the ball moving
        step = sim.step(agent.act(step))
    save_learner(tmp_path / "c.npz", agent, sc, 2, {"steps": 0, "trials": 3}, sim=sim)
    f = read_learner(tmp_path / "c.npz", expect_kind="ch3")
    sim2 = Simulation(scenario_of(f.manifest), 2)
    agent2 = ch3.make_agent(scenario_of(f.manifest), np.random.default_rng(7))
    agent2.restore(f.agent)
    assert restore_simulation(sim2, f.world) is True
    step2 = sim2.last
    for _ in range(1000):  # across trial ends: the learner learns and re-segments at each
        step, step2 = _advance(sim, agent, step), _advance(sim2, agent2, step2)
        assert step.snapshot == step2.snapshot and step.outcome == step2.outcome
    np.testing.assert_array_equal(agent.Q, agent2.Q)
    assert agent.n_states == agent2.n_states and agent.trial == agent2.trial > 3


def _advance(sim, agent, step):
    """One control step, or the end of the trial and the start of the next."""
    if step.outcome.done:
        agent.end_trial(step)
        step = sim.reset()
        agent.begin_trial(step)
        return step
    return sim.step(agent.act(step))


# -- writing is atomic -----------------------------------------------------------------------------------


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    sc = load_scenario("ch4-navigate", FAST)
    agent = ch4.make_agent(sc, np.random.default_rng(0))
    path = tmp_path / "learner.npz"
    save_learner(path, agent, sc, 0, {"steps": 1, "trials": 0})
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np.lib.format, "write_array", boom)
    with pytest.raises(OSError, match="disk full"):
        save_learner(path, agent, sc, 0, {"steps": 2, "trials": 0})
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["learner.npz"]
    monkeypatch.undo()
    with pytest.raises(UserError, match="already exists"):
        save_learner(path, agent, sc, 0, {"steps": 2, "trials": 0}, replace=False)
    assert read_manifest(path)["steps"] == 1


# -- bad files: one line naming the file and what is wrong ------------------------------------------------


@pytest.fixture(scope="module")
def good_file(tmp_path_factory):
    sc = load_scenario("ch4-navigate", FAST)
    agent = ch4.make_agent(sc, np.random.default_rng(0))
    drive(agent, ToyWorld(0), 300)
    path = tmp_path_factory.mktemp("good") / "learner.npz"
    save_learner(path, agent, sc, 0, {"steps": 300, "trials": 0})
    return path


def rewrite_manifest(src, dst, **changes):
    """A copy of a learner file with manifest entries changed (e.g. the format version)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "manifest.json":
                m = json.loads(data)
                for k, v in changes.items():
                    if "." in k:
                        a, b = k.split(".")
                        m[a][b] = v
                    else:
                        m[k] = v
                data = json.dumps(m).encode()
            zout.writestr(item, data)
    return dst


def bad_files(good, folder):
    """(name, path, what the message must say) for every kind of bad file."""
    data = good.read_bytes()
    (folder / "truncated.npz").write_bytes(data[: len(data) // 2])
    flipped = bytearray(data)
    mid = len(flipped) // 2
    flipped[mid:mid + 64] = bytes(b ^ 0x5A for b in flipped[mid:mid + 64])
    (folder / "corrupt.npz").write_bytes(bytes(flipped))
    (folder / "text.npz").write_text("not a learner\n")
    (folder / "empty.npz").write_bytes(b"")
    np.save(folder / "array.npy", np.zeros(3))
    return [
        ("missing", folder / "nothing.npz", "no such file"),
        ("truncated", folder / "truncated.npz", "truncated or corrupt"),
        ("corrupt", folder / "corrupt.npz", "corrupt"),
        ("not an archive", folder / "text.npz", r"not a learner file \(not a zip archive\)"),
        ("empty", folder / "empty.npz", r"empty \(0 bytes\)"),
        ("a plain array", folder / "array.npy", "not a learner file"),
        ("other version", rewrite_manifest(good, folder / "v2.npz", format_version=FORMAT_VERSION + 1),
         f"format version {FORMAT_VERSION + 1}; this lab .* reads version {FORMAT_VERSION}"),
        ("other format", rewrite_manifest(good, folder / "other.npz", format="something"), "not a learner file"),
    ]


def test_every_bad_file_is_refused_in_one_line_naming_the_file(good_file, tmp_path):
    for name, path, what in bad_files(good_file, tmp_path):
        with pytest.raises(LearnerFileError, match=what) as e:
            read_learner(path)
        msg = str(e.value)
        assert str(path) in msg and "\n" not in msg, (name, msg)


def test_a_learner_of_another_scenario_or_agent_kind_is_refused(good_file):
    with pytest.raises(LearnerFileError, match=r"a learner of scenario 'ch4-navigate', not 'ch3-shoot'"):
        read_learner(good_file, expect_scenario="ch3-shoot")
    with pytest.raises(LearnerFileError, match=r"holds a 'ch4' agent, not a 'ch3' one"):
        load_learner(good_file, expect_kind="ch3")
    assert read_learner(good_file.parent).path == good_file  # a run folder means its learner.npz
