"""The chapter-5 learner on the dashboard and in recordings: the layer graph view on a real snapshot, the
picture of the graph with the chain of command, the recorded learner values (no browser)."""

from __future__ import annotations

import numpy as np
import pytest

from lab.config import load_scenario
from lab.learn.snapshots import Ch5Snapshot
from lab.server.views import view_for
from lab.server.views.ch5 import Ch5View, graph_image


@pytest.fixture(scope="module")
def agent():
    from lab.experiments import ch5
    from lab.sim import Simulation, seeded

    sc = load_scenario("ch5-navigate")
    sim = Simulation(sc)
    (rng,) = seeded(1, 1)
    a = ch5.make_agent(sc, rng)
    step = sim.reset()
    a.begin_trial(step)
    for _ in range(300):
        step = sim.step(a.act(step))
    return a


@pytest.fixture(scope="module")
def server():
    import viser

    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_the_snapshot_holds_the_graph_the_chain_and_both_following_rates(agent):
    s = agent.snapshot()
    assert isinstance(s, Ch5Snapshot) and view_for(s) is Ch5View
    assert [lay.name for lay in s.layers] == ["ball", "goal", "ball x goal"]
    assert s.compose == ("bottom", "bottom", "multiplicative") and s.layers[2].inputs == (0, 1)
    assert set(s.following) == {"hierarchy", "monolithic"} and s.driver == "hierarchy"
    assert s.task in ("ball", "goal") and set(s.monolithic) == {"ball", "goal"}
    assert s.layers[2].n_states == len(s.layers[0].module_ids) * len(s.layers[1].module_ids)


def test_the_graph_picture_highlights_the_chain_of_command(agent):
    import dataclasses

    s = agent.snapshot()
    s = dataclasses.replace(s, chain=(2, 0))
    img = graph_image(s)
    red = (img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)
    assert red.sum() > 200  # the ball x goal and the ball boxes and the arrow between them
    plain = graph_image(dataclasses.replace(s, chain=()))
    red0 = (plain[..., 0] > 200) & (plain[..., 1] < 60) & (plain[..., 2] < 60)
    assert red0.sum() == 0


def test_the_view_shows_the_graph_the_rates_and_the_activations_over_time(agent, server):
    v = Ch5View(server.gui)
    s = agent.snapshot()
    v.update(s)
    assert "**Following rate** hierarchy" in v.status.content and "monolithic" in v.status.content
    assert "**Chain of command**" in v.status.content
    assert set(v.timelines) == {0, 1, 2} and v.graph.image.shape == (220, 360, 3)
    import dataclasses

    v.update(dataclasses.replace(s, step=s.step + 1, following={"hierarchy": 0.5, "monolithic": 0.25}))
    assert len(v.rates) == 2 and v.plot.data[1][-1] == 0.5 and v.plot.data[2][-1] == 0.25
    assert v.layers[2].goal.image is not None  # the chapter-4 panels follow below
    v.remove()


def test_recordings_carry_the_chain_and_the_following_rates(agent):
    from lab.record import learner_values

    vals = learner_values(agent.snapshot())
    assert {"following/hierarchy", "following/monolithic", "learned_now/hierarchy", "chain_length",
            "targets_reached"} <= set(vals)
    assert isinstance(vals["layer2/goal_activation"], np.ndarray) and vals["layer2/goal_activation"].size == 2
