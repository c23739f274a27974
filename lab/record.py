"""rerun recordings of runs and live sessions: one explicit ``rr.RecordingStream`` per session, to a file.

Entity paths (rerun examples' style, hierarchical):

* ``world/field`` (static walls, goal and lines), ``world/robot`` (box with heading), ``world/ball``,
  ``world/torques/left|right``;
* ``camera/perspective/image``, ``camera/omni/image`` (JPEG) with ``.../detections`` (centroids, outlines);
* ``features/<camera>/<object>/x|y|area|seen`` (normalised centroids, 4.3.1 / 5.5.1);
* ``learner/...``: reward, trial, and what the learner's snapshot holds (``learner/n_states``, per-layer
  goal state and behavior activations, Q-table sizes, the exploration rate...);
* ``events``: text logs (trial end, split, module added / moved / deleted, escalation).

Timelines: ``step`` (control steps), ``trial`` and ``sim_time`` (simulated seconds).

A recording survives a crash: the file is created new (never over an existing file, never through a
symlink: :func:`lab.paths.create_new`) and flushed at most every ``flush_s`` seconds (1 s) while it is
written, so a session killed with SIGKILL loses at most the last second or two. Such a file has no footer:
``RrdReader(path).stream()`` reads its chunks (``.store()`` needs the footer that :meth:`FileRecorder.close`
writes).
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from lab.config import Scenario
from lab.paths import create_new
from lab.sim import Step
from lab.world.field import build_field

OBJECT_COLORS = {"ball": (255, 140, 0), "goal": (40, 90, 255)}


def learner_values(snapshot: Any) -> dict[str, float | np.ndarray]:
    """A learner snapshot flattened to named scalars and vectors (what the recorder plots)."""
    from lab.learn.snapshots import Ch3Snapshot, HierarchySnapshot

    out: dict[str, float | np.ndarray] = {}
    if isinstance(snapshot, Ch3Snapshot):
        out["n_states"] = float(len(snapshot.states))
        out["epsilon"] = float(snapshot.epsilon)
        out["n_segments"] = float(len(snapshot.segments))
        if snapshot.current_state is not None:
            out["current_state"] = float(snapshot.current_state)
        if snapshot.current_action is not None:
            out["current_action"] = float(snapshot.current_action)
        for i, n in enumerate(snapshot.n_data):
            name = snapshot.action_names[i] if i < len(snapshot.action_names) else str(i)
            out[f"data/{name}"] = float(n)
    elif isinstance(snapshot, HierarchySnapshot):
        out["n_layers"] = float(len(snapshot.layers))
        for layer, size in zip(snapshot.layers, snapshot.q_table_sizes, strict=False):
            key = f"layer{layer.index}"
            out[f"{key}/n_modules"] = float(len(layer.module_ids))
            out[f"{key}/q_table_size"] = float(size)
            out[f"{key}/goal_activation"] = np.asarray(layer.goal_activation, float)
            out[f"{key}/behavior_activation"] = np.asarray(layer.behavior_activation, float)
            out[f"{key}/active"] = float(layer.active) if layer.active is not None else math.nan
        for name, rate in getattr(snapshot, "following", {}).items():  # ch. 5 (Ch5Snapshot)
            out[f"following/{name}"] = float(rate)
            out[f"learned_now/{name}"] = float(snapshot.learned_now.get(name, False))
        if hasattr(snapshot, "chain"):
            out["chain"] = np.asarray(snapshot.chain, float)  # layers of the chain of command, top first
            out["chain_length"] = float(len(snapshot.chain))
            out["targets_reached"] = float(snapshot.trips)
    elif isinstance(snapshot, Mapping):
        for k, v in snapshot.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[str(k)] = float(v)
            elif isinstance(v, (tuple, list, np.ndarray)) and len(v) and all(
                    isinstance(x, (int, float, np.floating, np.integer)) for x in np.ravel(v)):
                out[str(k)] = np.asarray(v, float).ravel()
    return out


class FileRecorder:
    """Records a run (``lab run --record``) or a live session into an .rrd file; the Recorder protocol of
    :mod:`lab.experiments.base`. Images are JPEG-compressed and logged every ``image_every`` steps."""

    def __init__(self, path: str | Path, scenario: Scenario, *, image_every: int = 1, jpeg_quality: int = 75,
                 application: str = "lab", flush_s: float = 1.0):
        self.path = create_new(Path(path))  # exclusive, no symlink followed: a UserError if it exists
        self.scenario = scenario
        self.image_every = max(1, int(image_every))
        self.jpeg_quality = jpeg_quality
        self.flush_s = flush_s
        self._flushed = time.monotonic()
        self.flushes = 0
        self.rec = rr.RecordingStream(application, recording_id=str(uuid.uuid4()))
        self.rec.save(str(self.path))
        self._step = 0
        self._trial = 0
        self._time = 0.0
        self._closed = False
        self._static()

    # -- what does not change ---------------------------------------------------------------------------
    def _static(self) -> None:
        rec, sc = self.rec, self.scenario
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        g = build_field(sc.field)
        walls = [np.array([[a[0], a[1], 0.0], [b[0], b[1], 0.0]]) for a, b in g.wall_segments]
        rec.log("world/field/walls", rr.LineStrips3D(walls, colors=(200, 200, 200)), static=True)
        if len(g.line_segments):
            rec.log("world/field/lines", rr.LineStrips3D(list(g.line_segments), colors=(255, 255, 255)),
                    static=True)
        goal = [np.vstack([q, q[:1]]) for q in g.goal_quads]
        color = (40, 90, 255) if sc.field.goal_color == "blue" else (235, 205, 20)
        rec.log("world/field/goal", rr.LineStrips3D(goal, colors=color), static=True)
        rec.log("events", rr.TextLog(f"scenario {sc.name}: {sc.scenario.description}", level="INFO"),
                static=True)

    def _time_at(self, step: int, trial: int, sim_time: float) -> None:
        self._step, self._trial, self._time = step, trial, sim_time
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("trial", sequence=trial)
        self.rec.set_time("sim_time", duration=sim_time)

    # -- the Recorder protocol --------------------------------------------------------------------------
    def step(self, step: Step, trial: int, learner: Mapping[str, Any] | Any = None) -> None:
        """One control step: the world, the images, the features, the reward and optional learner values
        (a mapping of names to numbers / vectors, or a learner snapshot of lab.learn.snapshots)."""
        rec, s = self.rec, step.snapshot
        self._time_at(s.step, trial, s.time)
        r = s.robot
        rc = self.scenario.robot
        half = np.array([rc.length / 2, rc.width / 2, 0.1])
        q = rr.RotationAxisAngle(axis=(0, 0, 1), radians=r.heading)
        rec.log("world/robot", rr.Boxes3D(centers=[[r.x, r.y, 0.1]], half_sizes=[half], rotation_axis_angles=[q],
                                          colors=(60, 60, 60)))
        rec.log("world/robot/heading", rr.Arrows3D(origins=[[r.x, r.y, 0.2]],
                                                   vectors=[[0.4 * math.cos(r.heading), 0.4 * math.sin(r.heading),
                                                             0.0]], colors=(255, 50, 50)))
        if s.ball is not None:
            rad = s.ball_diameter / 2
            rec.log("world/ball", rr.Points3D([[s.ball[0], s.ball[1], rad]], radii=rad, colors=(255, 120, 0)))
        rec.log("world/torques/left", rr.Scalars(s.torques[0]))
        rec.log("world/torques/right", rr.Scalars(s.torques[1]))
        rec.log("learner/reward", rr.Scalars(step.outcome.reward))
        if step.outcome.done:
            rec.log("events", rr.TextLog(f"trial {trial} ended: {step.outcome.result}", level="INFO"))
        if step.percept is not None:
            self._percept(step, s.step % self.image_every == 0)
        if learner is not None:
            self._values(learner if isinstance(learner, Mapping) else learner_values(learner))
        self.tick()

    def _percept(self, step: Step, images: bool) -> None:
        rec = self.rec
        for cam, view in step.percept.views.items():
            w, h = view.size
            if images:
                rec.log(f"camera/{cam}/image", rr.Image(view.image).compress(jpeg_quality=self.jpeg_quality))
            pts, colors, labels, strips = [], [], [], []
            for obj, b in view.blobs.items():
                base = f"features/{cam}/{obj}"
                rec.log(f"{base}/seen", rr.Scalars(1.0 if b.seen else 0.0))
                if b.seen:
                    rec.log(f"{base}/x", rr.Scalars((b.cx + 0.5) / w))
                    rec.log(f"{base}/y", rr.Scalars((b.cy + 0.5) / h))
                    rec.log(f"{base}/area", rr.Scalars(b.area))
                    pts.append((b.cx, b.cy))
                    colors.append(OBJECT_COLORS.get(obj, (255, 255, 255)))
                    labels.append(obj)
                    if b.contour is not None and len(b.contour) > 1:
                        strips.append(np.vstack([b.contour, b.contour[:1]]).astype(float))
                else:
                    rec.log(f"{base}/lost", rr.Scalars(float(b.lost)))
            rec.log(f"camera/{cam}/image/detections", rr.Points2D(pts, colors=colors, labels=labels, radii=2.0)
                    if pts else rr.Clear(recursive=False))
            rec.log(f"camera/{cam}/image/outlines", rr.LineStrips2D(strips) if strips else rr.Clear(recursive=False))

    def _values(self, values: Mapping[str, Any]) -> None:
        for k, v in values.items():
            if isinstance(v, np.ndarray):
                if v.size:
                    self.rec.log(f"learner/{k}", rr.BarChart(v))
            elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                self.rec.log(f"learner/{k}", rr.Scalars(float(v)))

    def learner(self, snapshot: Any, step: int | None = None, trial: int | None = None) -> None:
        """A learner snapshot (lab.learn.snapshots, or an agent's dict) as learner/... values."""
        if step is not None:
            self._time_at(step, self._trial if trial is None else trial, self._time)
        self._values(learner_values(snapshot))

    def event(self, text: str, level: str = "INFO") -> None:
        self.rec.log("events", rr.TextLog(text, level=level))
        self.tick()

    def tick(self) -> None:
        """Flush to the file if ``flush_s`` has passed since the last flush (called every step, and by the
        live loop while it waits): what a SIGKILL can lose is bounded by that period."""
        now = time.monotonic()
        if not self._closed and now - self._flushed >= self.flush_s:
            self._flushed = now
            self.rec.flush(timeout_sec=5.0)
            self.flushes += 1

    def close(self) -> None:
        """Flush and close the file (the reader needs its footer)."""
        if not self._closed:
            self._closed = True
            self.rec.flush()
            self.rec.disconnect()

    @property
    def size_bytes(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0
