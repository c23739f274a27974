"""The layer graph of chapter 5 on the dashboard: the layers with their module counts and active modules, the
chain of command highlighted (5.7: one chain of activated modules drives the wheels), each layer's goal state
activations over time (Figs. 5.9-5.11), the policy-following rate of each learner live (Fig. 5.12), and, below,
the chapter-4 panels of the same layers (goal states over the image spaces, activations, the escalation)."""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np
import viser
import viser.uplot as vu

from lab.learn.snapshots import Ch5Snapshot
from lab.server.draw import timeline_image
from lab.server.views.hierarchy import HierarchyView

HISTORY = 600  # following-rate samples kept (at the dashboard's rate)
TIMELINE = 240
CHAIN = (220, 30, 30)
SYMBOL = {"bottom": "", "single": "", "multiplicative": " (x)", "complementary": " (+)", "auto": " (auto: ?)"}


def table_5_1(s: Ch5Snapshot) -> str:
    """Table 5.1 live (markdown): per layer its states, actions, Q table size, modules and memory (the size of
    its Q array, as recorded in the snapshot), and the total."""
    level: dict[int, int] = {}
    rows = []
    for lay, mem in zip(s.layers, list(s.q_table_sizes) + [0] * len(s.layers), strict=False):
        level[lay.index] = 1 if not lay.inputs else 1 + max(level.get(i, 1) for i in lay.inputs)
        rows.append(f"| {level[lay.index]} | {lay.name} | {lay.n_states:,} | {lay.n_actions:,} | "
                    f"{lay.n_states * lay.n_actions:,} | {len(lay.module_ids)} | {mem:,} |")
    total_m = sum(len(lay.module_ids) for lay in s.layers)
    total = sum(int(x) for x in s.q_table_sizes)
    return ("**Table 5.1 (live)**  \n| level | layer | states A | actions B | Q table C = A x B | modules D | memory "
            "C x D |\n| --- | --- | --- | --- | --- | --- | --- |\n" + "\n".join(rows)
            + f"\n| | **total** | | | | **{total_m}** | **{total:,}** |")


def graph_image(s: Ch5Snapshot, size: tuple[int, int] = (360, 220)) -> np.ndarray:
    """The layers as boxes by level (bottom layers at the bottom), arrows from each layer's inputs; the layers
    of the chain of command and the arrows between them red; each box: name, composition, modules, active."""
    W, H = size
    img = np.full((H, W, 3), 250, np.uint8)
    layers = s.layers
    if not layers:
        return img
    level: dict[int, int] = {}
    for lay in layers:
        level[lay.index] = 0 if not lay.inputs else 1 + max(level.get(i, 0) for i in lay.inputs)
    n_levels = max(level.values()) + 1
    rows: dict[int, list[int]] = {}
    for lay in layers:
        rows.setdefault(level[lay.index], []).append(lay.index)
    bw, bh = min(150, (W - 10) // max(len(r) for r in rows.values()) - 10), 56
    pos: dict[int, tuple[int, int]] = {}
    for lv, idx in rows.items():
        y = int(H - 8 - bh / 2 - lv * (H - 16 - bh) / max(n_levels - 1, 1))
        for j, k in enumerate(idx):
            pos[k] = (int((j + 1) * W / (len(idx) + 1)), y)
    chain = set(s.chain)
    links = set(zip(s.chain[1:], s.chain[:-1], strict=False))  # (lower, upper) along the chain
    by_index = {lay.index: lay for lay in layers}
    for lay in layers:
        for i in lay.inputs:
            if i in pos and lay.index in pos:
                (x0, y0), (x1, y1) = pos[i], pos[lay.index]
                on = (i, lay.index) in links
                cv2.arrowedLine(img, (x0, y0 - bh // 2), (x1, y1 + bh // 2), CHAIN if on else (150, 150, 150),
                                3 if on else 1, cv2.LINE_AA, tipLength=0.06)
    compose = dict(zip([lay.index for lay in layers], s.compose, strict=False))
    for k, (x, y) in pos.items():
        lay = by_index[k]
        on = k in chain
        cv2.rectangle(img, (x - bw // 2, y - bh // 2), (x + bw // 2, y + bh // 2), (255, 255, 255), -1)
        cv2.rectangle(img, (x - bw // 2, y - bh // 2), (x + bw // 2, y + bh // 2), CHAIN if on else (90, 90, 90),
                      3 if on else 1)
        lines = [f"{lay.name}{SYMBOL.get(compose.get(k, ''), '')}"[:22],
                 f"{len(lay.module_ids)} modules, {lay.n_states} states",
                 f"active: {lay.active if lay.active is not None else '-'}",
                 f"Q: {int(s.q_table_sizes[k]):,}" if k < len(s.q_table_sizes) else ""]
        for n, text in enumerate(lines):
            cv2.putText(img, text, (x - bw // 2 + 4, y - bh // 2 + 12 + 13 * n), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                        (20, 20, 20), 1, cv2.LINE_AA)
    return img


class Ch5View(HierarchyView):
    """The layer graph, goal state activations over time and the following rates, then the ch. 4 panels."""

    def __init__(self, gui: viser.GuiApi):
        self.gui5 = gui
        self.folder5 = gui.add_folder("Ch. 5: layer graph")
        with self.folder5:
            self.status = gui.add_markdown("")
            self.graph = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="layers (red: the chain of command)",
                                       format="png")
            self.table51 = gui.add_markdown("")
            self.plot = gui.add_uplot(
                (np.zeros(1), np.zeros(1), np.zeros(1)),
                (vu.Series(label="step"), vu.Series(label="hierarchy", stroke="#e63946", width=2),
                 vu.Series(label="monolithic", stroke="#457b9d", width=2)),
                title="learned policy following rate (last 100 steps)",
                scales={"x": vu.Scale(time=False), "y": vu.Scale(range=(0.0, 1.0))}, aspect=2.0)
            self.g_folder = gui.add_folder("Goal state activations over time (Figs. 5.9-5.11)")
        self.timelines: dict[int, viser.GuiImageHandle] = {}
        self.g_history: dict[int, deque[dict[int, float]]] = {}
        self.g_ids: dict[int, list[int]] = {}
        self.rates: deque[tuple[float, float, float]] = deque(maxlen=HISTORY)
        self._last_step = -1
        self._text5 = ""
        super().__init__(gui)

    def update(self, s: Ch5Snapshot) -> None:  # type: ignore[override]
        if s.step != self._last_step:
            self._last_step = s.step
            self.rates.append((float(s.step), s.following.get("hierarchy", np.nan),
                               s.following.get("monolithic", np.nan)))
        r = np.array(self.rates, float)
        self.plot.data = (r[:, 0], np.nan_to_num(r[:, 1], nan=0.0), np.nan_to_num(r[:, 2], nan=0.0))
        rates = ", ".join(f"{n} {v:.2f}{' (now: learned)' if s.learned_now.get(n) else ''}"
                          for n, v in s.following.items())
        names = {lay.index: lay.name for lay in s.layers}
        chain = " -> ".join(f"{names.get(k, k)}" for k in s.chain) or "none (the initial controller drives)"
        mono = ", ".join(f"{t} {g:.2f}" for t, g in s.monolithic.items())
        text = (f"**Task** {s.task or '-'} (targets reached {s.trips}), **driver** {s.driver}  \n"
                f"**Following rate** {rates}  \n**Chain of command** {chain}"
                + (f"  \n**Monolithic** task modules' g: {mono}" if mono else ""))
        structure = getattr(s, "structure", ())
        if structure:  # the graph's own changes: layers added while it runs, the choices of `auto`
            text += "  \n**The graph's changes** (newest first)  \n" + "  \n".join(f"- {e}" for e in
                                                                                   reversed(structure[-6:]))
        if text != self._text5:
            self._text5 = text
            self.status.content = text
        wide = len(s.layers) > 6  # Fig. 5.18's ten layers
        self.graph.image = graph_image(s, (620, 300) if wide else (360, 220))
        table = table_5_1(s)
        if table != getattr(self, "_table51", ""):
            self._table51 = table
            self.table51.content = table
        for lay in s.layers:
            k = lay.index
            if k not in self.timelines:
                with self.g_folder:
                    self.timelines[k] = self.gui5.add_image(np.zeros((8, 8, 3), np.uint8), format="png",
                                                            label=f"{lay.name} (rows: modules)")
                self.g_history[k] = deque(maxlen=TIMELINE)
                self.g_ids[k] = []
            ids = [int(i) for i in lay.module_ids]
            for i in ids:
                if i not in self.g_ids[k]:
                    self.g_ids[k].append(i)
            self.g_history[k].append(dict(zip(ids, np.asarray(lay.goal_activation, float).tolist(), strict=False)))
            h = np.array([[row.get(i, np.nan) for i in self.g_ids[k]] for row in self.g_history[k]], float)
            self.timelines[k].image = timeline_image(h)
        for k in [k for k in self.timelines if k not in {lay.index for lay in s.layers}]:
            self.timelines.pop(k).remove()
        super().update(s)

    def remove(self) -> None:
        self.folder5.remove()
        super().remove()
