"""A Simulation's whole state for saved learners: the world (keyframe + inputs, :mod:`lab.world.state`),
the senses (generator, noise, the lost-object memory), the task's clock and the last step (its percept is
what the agent acts on next).

``restore_simulation(Simulation(scenario, seed), save_simulation(sim))`` continues exactly as ``sim``.
"""

from __future__ import annotations

from typing import Any

from lab.sim import Simulation


def save_simulation(sim: Simulation) -> dict[str, Any]:
    out: dict[str, Any] = {"world": sim.tracker.state(), "last": sim.last,
                           "task": {k: v for k, v in vars(sim.task).items() if k not in ("cfg", "field")}}
    s = sim.senses
    if s is not None:
        out["senses"] = {"rng": s.rng.bit_generator.state, "pixel_sigma": s.pixel_sigma, "miss_prob": s.miss_prob,
                         "banks": {k: (b.pos, b.neg) for k, b in s._banks.items()},
                         "last_side": dict(s._last_side)}
    return out


def restore_simulation(sim: Simulation, st: dict[str, Any]) -> bool:
    """Set a freshly built Simulation (same scenario) to a saved state; True if the world is bit-exact."""
    from lab.sense.senses import _NoiseBank

    exact = sim.tracker.restore(st["world"])
    for k, v in st["task"].items():
        setattr(sim.task, k, v)
    s, ss = sim.senses, st.get("senses")
    if s is not None and ss is not None:
        s.rng.bit_generator.state = ss["rng"]
        s.pixel_sigma, s.miss_prob = float(ss["pixel_sigma"]), float(ss["miss_prob"])
        s._banks = {}
        for k, (pos, neg) in ss["banks"].items():
            bank = object.__new__(_NoiseBank)
            bank.pos, bank.neg = pos, neg
            s._banks[k] = bank
        s._last_side = dict(ss["last_side"])
    sim.last = st["last"]
    sim.percept = None if sim.last is None else sim.last.percept
    return exact
