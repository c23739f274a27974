"""The layered learner of chapters 4/5 on the dashboard: the bottom modules' goal states over both image
spaces (Figs. 4.8, 4.9), goal state and behavior activations per layer as bars and a scrolling timeline
(Fig. 4.10), the active module and Q-table size of each layer, and the task strategy's escalation (4.2.6)."""

from __future__ import annotations

from collections import deque

import numpy as np
import viser

from lab.learn.snapshots import Escalation, HierarchySnapshot, LayerSnapshot
from lab.server.draw import bars_image, image_space_image, timeline_image

TIMELINE = 240  # samples kept per layer (at the dashboard's rate)


def _outcome(e: Escalation) -> str:
    """What the strategy (4.2.6) decided at one layer, as the dashboard says it."""
    if e.activated:
        return "**activated** (keeps control: the action it commanded runs)" if e.held else "**activated**"
    return "passed over (a higher module keeps control)" if e.held else "escalate"


class _LayerPanel:
    """Bars and timelines of one layer."""

    def __init__(self, gui: viser.GuiApi, layer: LayerSnapshot):
        self.folder = gui.add_folder(f"Layer {layer.index}: {layer.name}")
        with self.folder:
            self.goal = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="goal state activation", format="png")
            self.behavior = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="behavior activation",
                                          format="png")
            self.timeline = gui.add_image(np.zeros((8, 8, 3), np.uint8),
                                          label="timeline (rows: modules; dark: active)", format="png")
        self.ids: list[int] = []
        self.history: deque[dict[int, float]] = deque(maxlen=TIMELINE)

    def update(self, layer: LayerSnapshot) -> None:
        ids = [int(i) for i in layer.module_ids]
        for i in ids:
            if i not in self.ids:
                self.ids.append(i)
        labels = [str(i) for i in ids]
        hi = ids.index(layer.active) if layer.active in ids else None
        self.goal.image = bars_image(layer.goal_activation, labels, hi)
        self.behavior.image = bars_image(layer.behavior_activation, labels, hi)
        self.history.append(dict(zip(ids, np.asarray(layer.behavior_activation, float).tolist(), strict=False)))
        if len(self.ids) > 2 * len(ids) + 16:  # modules deleted long ago leave the timeline (bounded rows)
            alive = set().union(*self.history)
            self.ids = [i for i in self.ids if i in alive]
        h = np.array([[row.get(i, np.nan) for i in self.ids] for row in self.history], float)
        self.timeline.image = timeline_image(h)

    def remove(self) -> None:
        self.folder.remove()


class HierarchyView:
    """Figs. 4.8-4.10 and the layer table of a :class:`HierarchySnapshot`."""

    def __init__(self, gui: viser.GuiApi):
        self.gui = gui
        self.folder = gui.add_folder("Ch. 4: learning modules")
        with self.folder:
            self.table = gui.add_markdown("")
            self.strategy = gui.add_markdown("")
            self.spaces_folder = gui.add_folder("Bottom modules' goal states (Figs. 4.8, 4.9)")
            self.layers_folder = gui.add_folder("Activations (Fig. 4.10)")
            self.events = gui.add_markdown("")
        self.spaces: dict[tuple[str, str], viser.GuiImageHandle] = {}
        self.layers: dict[int, _LayerPanel] = {}
        self._text: dict[str, str] = {}

    def _set(self, name: str, handle, text: str) -> None:
        if self._text.get(name) != text:
            self._text[name] = text
            handle.content = text

    def update(self, s: HierarchySnapshot) -> None:
        rows = []
        for layer, size in zip(s.layers, list(s.q_table_sizes) + [0] * len(s.layers), strict=False):
            rows.append(f"| {layer.index} {layer.name} | {len(layer.module_ids)} | "
                        f"{layer.active if layer.active is not None else '-'} | {size} |")
        self._set("table", self.table, "| layer | modules | active module | Q-table size |\n"
                  "| --- | --- | --- | --- |\n" + "\n".join(rows))
        target = ", ".join(f"{k} ({x:.2f}, {y:.2f})" for k, (x, y) in (s.target or {}).items())
        chain = "\n".join(f"- layer {e.layer}: module {e.module}, Q {e.q:.2f} "
                          f"{'≥' if e.q >= e.threshold else '<'} {e.threshold:.2f} → {_outcome(e)}" for e in s.strategy)
        self._set("strategy", self.strategy, f"**Target** {target or 'none'}  \n" + (chain or "(no strategy running)"))
        bottom_active = [s.layers[0].active] if s.layers and s.layers[0].active is not None else []
        for sp in s.spaces:
            key = (sp.camera, sp.obj)
            if key not in self.spaces:
                with self.spaces_folder:
                    self.spaces[key] = self.gui.add_image(np.zeros((8, 8, 3), np.uint8), format="png",
                                                          label=f"{sp.camera} image: {sp.obj} centroid")
            tgt = (s.target or {}).get(f"{sp.camera}/{sp.obj}")
            self.spaces[key].image = image_space_image(sp.grid, sp.goal_xy, sp.module_ids, sp.current_xy, tgt,
                                                       bottom_active)
        for key in [k for k in self.spaces if k not in {(sp.camera, sp.obj) for sp in s.spaces}]:
            self.spaces.pop(key).remove()
        for layer in s.layers:
            if layer.index not in self.layers:
                with self.layers_folder:
                    self.layers[layer.index] = _LayerPanel(self.gui, layer)
            self.layers[layer.index].update(layer)
        for idx in [i for i in self.layers if i not in {layer.index for layer in s.layers}]:
            self.layers.pop(idx).remove()
        ev = "\n".join(f"- {e}" for e in reversed(s.events[-8:]))
        self._set("events", self.events, "**Module events** (newest first)  \n" + (ev or "none yet"))

    def remove(self) -> None:
        self.folder.remove()
