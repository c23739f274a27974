"""compose = "auto" (chapter 6's future work): the test of dependence on synthetic activation streams, and a
layer of the graph that gets its composition from it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_ch5_graph import P, _event, chain_values

from lab.config import load_scenario
from lab.errors import UserError
from lab.learn.cq import Contribution
from lab.learn.dependence import choose, entropy, mutual_information
from lab.learn.graph import LayerGraph, LayerSpec


def test_mutual_information_on_hand_computed_cases():
    a = np.array([0, 0, 1, 1])
    assert mutual_information(a, a) == pytest.approx(1.0)  # one bit: each determines the other
    assert mutual_information(a, np.array([0, 1, 0, 1])) == pytest.approx(0.0)
    assert entropy(np.array([0, 1, 2, 3])) == pytest.approx(2.0)
    # p(a, b) = [[1/2, 0], [1/4, 1/4]]: I = H(B) - H(B | A) = H(1/4) - 1/2 * H(1/2) = 0.3113 bits
    assert mutual_information(np.array([0, 0, 1, 1]), np.array([0, 0, 0, 1])) == pytest.approx(0.311278, abs=1e-5)


def test_independent_streams_are_composed_multiplicatively():
    rng = np.random.default_rng(1)
    a = rng.integers(-1, 6, 3000)  # -1: no active module
    b = rng.integers(-1, 9, 3000)
    c = choose(a, b)
    assert c.compose == "multiplicative"
    assert c.statistic < 0.02 and c.p_value > 0.01
    assert "independent" in c.reason() and "threshold 0.1" in c.reason()


def test_dependent_streams_are_composed_complementarily():
    """One layer's output predicts the other's "to some extent" (5.3.2): the same object in two cameras, the
    second seeing it (a fixed map of the first's module) 70 % of the time, another module otherwise."""
    rng = np.random.default_rng(2)
    a = rng.integers(-1, 8, 3000)
    mapped = (a * 3 + 1) % 11
    b = np.where(rng.random(3000) < 0.7, mapped, rng.integers(0, 11, 3000))
    c = choose(a, b)
    assert c.compose == "complementary" and c.statistic >= 0.1 and c.p_value < 0.01
    assert "dependent" in c.reason()


def test_a_faint_but_significant_dependence_stays_multiplicative():
    """With many samples a faint dependence (the ball and the goal both out of view at a wall) is significant;
    the threshold on the normalised mutual information asks for a dependence large enough to predict by."""
    rng = np.random.default_rng(3)
    n = 20000
    wall = rng.random(n) < 0.2
    a = np.where(wall & (rng.random(n) < 0.5), -1, rng.integers(-1, 6, n))
    b = np.where(wall & (rng.random(n) < 0.5), -1, rng.integers(-1, 6, n))
    c = choose(a, b)
    assert c.p_value < 0.01 and 0 < c.statistic < 0.1 and c.compose == "multiplicative"


def _dwelling(rng: np.random.Generator, n: int, labels: int, mean_stay: float) -> np.ndarray:
    """A layer's dominant module over time: the robot stays in a region for a while (geometric stays)."""
    out, i = np.empty(n, np.int64), 0
    while i < n:
        k = int(rng.geometric(1 / mean_stay))
        out[i:i + k] = rng.integers(-1, labels)
        i += k
    return out


def test_independent_layers_that_dwell_stay_multiplicative():
    """Two independent layers whose outputs stay put for ~80 samples (the robot in one region): 3,000 samples
    are only ~40 visits each, and their plug-in I is far above that of independent samples. The surrogates
    shift B in time, keeping that structure: the layers come out independent; shuffled surrogates called
    them dependent (statistic above 0.1)."""
    rng = np.random.default_rng(5)
    a, b = _dwelling(rng, 3000, 8, 80.0), _dwelling(rng, 3000, 8, 80.0)
    c = choose(a, b)
    assert c.compose == "multiplicative" and c.statistic < 0.1
    # the same outputs in time order but linked (b follows a's region): still dependent
    linked = np.where(rng.random(3000) < 0.7, (a * 3 + 1) % 11, b)
    assert choose(a, linked).compose == "complementary"


def auto_graph() -> LayerGraph:
    params = replace(P, auto_after=0, auto_samples=300, auto_every=1)
    specs = [LayerSpec("ball pers.", space="perspective/ball"), LayerSpec("other", space="omni/ball"),
             LayerSpec("auto", (0, 1), "auto")]
    g = LayerGraph(specs, [6, 6], 2, params)
    for b in (0, 1):
        chain_values(g.layers[b], (0, 5), 6)
        for m in range(2):
            g._changed(_event(g, b, m))
    return g


@pytest.mark.parametrize("linked,expect,states", [(True, "complementary", 2 + 2), (False, "multiplicative", 2 * 2)])
def test_an_auto_layer_is_built_by_the_test_of_dependence(linked, expect, states):
    g = auto_graph()
    assert g.layers[2].n_states == 0  # undecided: no states yet
    rng = np.random.default_rng(4)
    events = []
    for _ in range(300):
        s = int(rng.integers(0, 6))
        t = s if linked else int(rng.integers(0, 6))
        events += g.observe_all([Contribution.one(s), Contribution.one(t)], Contribution.one(0), learn=True,
                                distribute=False)
    said = [e for e in events if isinstance(e, str) and "auto chose" in e]
    assert len(said) == 1 and expect in said[0] and "threshold 0.1" in said[0]
    assert g.specs[2].compose == expect and g.layers[2].n_states == states
    assert g.auto_choices[2]["compose"] == expect and g.auto_choices[2]["inputs"] == ["ball pers.", "other"]


def test_auto_needs_two_inputs():
    with pytest.raises(UserError, match="an auto layer reads exactly two lower layers"):
        load_scenario("ch5-navigate", ['graph.layers=["a = perspective/ball", "b = auto(a)"]',
                                       "graph.max_modules=[10, 10]"])
