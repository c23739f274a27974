"""The world tracker's replay (saved learners' world state) is a bounded history (issue 14)."""

import tracemalloc

import numpy as np

from lab.config import load_scenario
from lab.sim import Simulation
from lab.world.state import WorldTracker


def _pushing_into_a_wall(max_replay: int) -> tuple[int, int]:
    """Drive the robot straight ahead for 3,000 steps: it reaches a wall and keeps pushing (a contact that
    never ends). Returns the most inputs the tracker held and the steps spent in contact."""
    sim = Simulation(load_scenario("random-walk"), 0)
    world = sim.world
    tracker = WorldTracker(world, every=50, every_with_ball=50, max_replay=max_replay)
    most = in_contact = 0
    for _ in range(3000):
        world.step((1.0, 1.0))
        tracker.step((1.0, 1.0))
        most = max(most, len(tracker.torques))
        in_contact += bool(world.space._get_arbiters())
    return most, in_contact


def test_the_replay_stays_bounded_while_a_contact_lasts():
    most, in_contact = _pushing_into_a_wall(max_replay=400)
    assert in_contact > 1500  # the setting does what it says: most of the run against the wall
    assert most <= 400
    # the rule without the bound: the inputs pile up for as long as the contact lasts
    unbounded, _ = _pushing_into_a_wall(max_replay=10**9)
    assert unbounded > 1500


def test_the_inputs_cost_no_object_per_step():
    """The inputs are one array: stepping allocates nothing that stays (a list of float pairs kept 112 bytes a
    step of long-lived small objects, which fragment the heap between the dashboard's transient ones)."""
    sim = Simulation(load_scenario("random-walk"), 0)
    world = sim.world
    tracker = WorldTracker(world, every=50, every_with_ball=50, max_replay=20000)
    for _ in range(400):  # against the wall: the tracker keeps every input from now on
        world.step((1.0, 1.0))
    assert world.space._get_arbiters()
    tracker.reset()
    torques = np.random.default_rng(0).uniform(-1, 1, (3000, 2))
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for t in torques:
        tracker.step(t)
    kept = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert tracker.n == 3000
    assert kept < 16_000  # bytes; the list of pairs: 3,000 x 112
    assert np.array_equal(tracker.state()["torques"], torques)  # the inputs themselves, bit for bit
