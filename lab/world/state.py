"""The world's state for saved learners: a keyframe of the physics plus the inputs since, replayed on load.

pymunk keeps state that its API cannot set back: contact caches (warm-started impulses), bias velocities of
resolved penetrations, the order of its collision pairs. A world rebuilt from bodies' positions and
velocities alone continues exactly only while nothing touches. So a :class:`WorldTracker` keeps

* a **keyframe** -- bodies, counters, the generator, pending commands -- taken where a rebuilt world is
  exact: right after a reset (every trial's start), and, during a long trial, at a step without any contact
  once ``every`` steps have passed since the last one;
* the **inputs since** -- the wheel torques of every step and the world commands requested.

The inputs are a history, so they are bounded (issue 14): after ``max_replay`` steps without a contact-free
step (a robot stuck against a wall or the ball in random-walk kept 1,800 more a second in fast mode, without
end) a keyframe is taken anyway; a world restored from it continues from a nearby state, and
:meth:`WorldTracker.restore` says so by returning False.

Restoring builds the world from its configuration, applies the keyframe and replays the inputs through the
same :meth:`World.step`, so the result is the original's to the last bit (checked against the saved last
snapshot). Measured: keyframes after resets were exact in 99 of 99 ch3 trials; in worlds with a ball a
contact-free keyframe inside a trial was not (1 of 39 differed after 137 steps: pymunk's pair order), so
there the tracker waits ``every_with_ball`` steps before taking one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pymunk._chipmunk_cffi import lib

from lab.world.physics import G, World


def _body(b) -> list[float]:
    return [float(b.position.x), float(b.position.y), float(b.angle), float(b.velocity.x), float(b.velocity.y),
            float(b.angular_velocity)]


def _set_body(world: World, b, st: list[float]) -> None:
    b.position, b.angle = (st[0], st[1]), st[2]
    b.velocity, b.angular_velocity = (st[3], st[4]), st[5]
    world.space.reindex_shapes_for_body(b)


def _hashids(world: World) -> dict[str, Any]:
    return {"robot": world.robot_shape._hashid,
            "ball": None if world.ball_shape is None else world.ball_shape._hashid,
            "sensor": None if world.sensor is None else world.sensor._hashid}


def keyframe(world: World) -> dict[str, Any]:
    """What a rebuilt world needs to continue as this one (exact when nothing touches)."""
    sp = world.space._space
    return {"robot": _body(world.robot_body),
            "ball": None if world.ball_body is None else _body(world.ball_body),
            "diameter": world.diameter, "rolling_friction": world.rolling_friction,
            "motor_sigma": world.motor_sigma, "step_count": world.step_count, "time": world.time,
            "torques": world._torques, "rng": world.rng.bit_generator.state, "pending": list(world._pending),
            "snapshot": world.snapshot, "hashids": _hashids(world),
            "space": [int(lib.cpSpaceGetTimestamp(sp)), float(lib.cpSpaceGetCurrentTimeStep(sp)),
                      int(lib.cpSpaceGetShapeIDCounter(sp))]}


def apply_keyframe(world: World, k: dict[str, Any]) -> None:
    """Set a freshly built world (same configuration) to a keyframe."""
    sp = world.space._space
    if world.ball_body is not None and (k["diameter"] != world.diameter
                                        or k["hashids"]["ball"] != world.ball_shape._hashid):
        # the ball was rebuilt (a diameter change): rebuild it under the same shape ids
        lib.cpSpaceSetShapeIDCounter(sp, k["hashids"]["ball"])
        world._add_ball(k["diameter"])
    if k["ball"] is not None and world.ball_body is not None:
        _set_body(world, world.ball_body, k["ball"])
    _set_body(world, world.robot_body, k["robot"])
    world.rolling_friction = k["rolling_friction"]
    if world.ball_body is not None:
        world._ball_joints[0].max_force = k["rolling_friction"] * world.ball_cfg.mass * G
    world.motor_sigma = k["motor_sigma"]
    world.step_count, world.time = int(k["step_count"]), float(k["time"])
    world._torques = tuple(k["torques"])
    world.rng.bit_generator.state = k["rng"]
    world._pending = list(k["pending"])
    world._events = []
    world.snapshot = k["snapshot"]
    stamp, dt, ids = k["space"]
    lib.cpSpaceSetTimestamp(sp, stamp)
    lib.cpSpaceSetCurrentTimeStep(sp, dt)
    lib.cpSpaceSetShapeIDCounter(sp, ids)


class WorldTracker:
    """Keeps a keyframe of a world and the inputs since (see the module docstring).

    :class:`~lab.sim.Simulation` calls :meth:`reset` after every ``world.reset``, :meth:`request` for
    every command and :meth:`step` with every step's torques."""

    def __init__(self, world: World, every: int = 200, every_with_ball: int = 3000, max_replay: int = 20000):
        self.world = world
        self.every = every_with_ball if world.ball_body is not None else every
        self.max_replay = max(int(max_replay), self.every)  # the inputs kept at most
        # one array, grown by doubling up to the bound and kept across keyframes: a float pair per step as Python
        # objects was 112 bytes each (2.2 MiB at the bound), long-lived small objects made between the
        # dashboard's transient ones (issue 14); this is 16 bytes a step
        self._buf = np.empty((max(min(self.max_replay, 4096), 1), 2), float)
        self.n = 0
        self.reset()

    def reset(self) -> None:
        self.key = keyframe(self.world)
        self.n = 0
        self.requests: list[tuple[int, Any]] = []  # (index of the step it precedes, command)

    @property
    def torques(self) -> np.ndarray:
        """The wheel torques of the steps since the keyframe (a view, one row a step)."""
        return self._buf[:self.n]

    def request(self, command: Any) -> None:
        self.requests.append((self.n, command))

    def step(self, torques: Any) -> None:
        if self.n == len(self._buf):
            grown = np.empty((min(2 * self.n, max(self.max_replay, self.n + 1)), 2), float)
            grown[:self.n] = self._buf
            self._buf = grown
        self._buf[self.n] = float(torques[0]), float(torques[1])
        self.n = n = self.n + 1
        if n >= self.every and (n >= self.max_replay or not self.world.space._get_arbiters()):
            self.reset()

    def state(self) -> dict[str, Any]:
        return {"keyframe": self.key, "torques": self.torques.copy(),
                "requests": list(self.requests), "final": self.world.snapshot}

    def restore(self, st: dict[str, Any]) -> bool:
        """Rebuild this (fresh) world's state from :meth:`state`; True if the replay ended exactly on the saved
        last snapshot (it does unless pymunk's hidden state mattered at the keyframe)."""
        w = self.world
        apply_keyframe(w, st["keyframe"])
        torques = np.asarray(st["torques"], float).reshape(-1, 2)
        requests = list(st["requests"])
        j = 0
        for i in range(len(torques) + 1):
            while j < len(requests) and requests[j][0] == i:
                w.request(requests[j][1])
                j += 1
            if i < len(torques):
                w.step((float(torques[i, 0]), float(torques[i, 1])))
        self.key = st["keyframe"]
        if len(torques) > len(self._buf):  # saved with a larger bound
            self._buf = np.empty((len(torques), 2), float)
        self._buf[:len(torques)] = torques
        self.n = len(torques)
        self.requests = requests
        return w.snapshot == st["final"]
