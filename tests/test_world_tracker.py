"""The world tracker's replay (saved learners' world state) is a bounded history (issue 14)."""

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
