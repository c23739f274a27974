"""The chapter-3 learner on the dashboard: the state-space projection of Fig. 3.7 with the current state,
segments and stored data per action primitive (3.6), and re-segmentations as they happen (3.6, 3.8, 3.11)."""

from __future__ import annotations

import numpy as np
import viser

from lab.learn.snapshots import Ch3Snapshot
from lab.server.draw import ACTION_COLORS, projection_image


def _hex(rgb: np.ndarray) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


class Ch3View:
    """Fig. 3.7 and the segmentation tables of a :class:`Ch3Snapshot`."""

    def __init__(self, gui: viser.GuiApi):
        self.folder = gui.add_folder("Ch. 3: state space")
        with self.folder:
            self.summary = gui.add_markdown("")
            self.projection = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="Fig. 3.7 projection",
                                            format="png")
            self.axes = gui.add_markdown("")
            self.segments = gui.add_markdown("")
            self.splits = gui.add_markdown("")
        self._key: tuple | None = None
        self._text: dict[str, str] = {}

    def _set(self, name: str, handle, text: str) -> None:
        if self._text.get(name) != text:
            self._text[name] = text
            handle.content = text

    def update(self, s: Ch3Snapshot) -> None:
        names = s.action_names
        cur_a = names[s.current_action] if s.current_action is not None and s.current_action < len(names) else "-"
        self._set("summary", self.summary,
                  f"**states** {len(s.states)} &nbsp; **segments** {len(s.segments)} &nbsp; "
                  f"**exploration** {s.epsilon:.2f}  \n**current state** "
                  f"{s.current_state if s.current_state is not None else '-'} &nbsp; **action** {cur_a} "
                  f"&nbsp; (step {s.step}, trial {s.trial})")
        p = s.projection
        if p is not None:
            key = (id(p), s.current_state)
            if key != self._key:
                self._key = key
                cell = max(2, 320 // max(len(p.x_values), 1))
                self.projection.image = projection_image(p.action, p.state, s.current_state, cell)
                legend = " ".join(f"<span style='color:{_hex(ACTION_COLORS[i % len(ACTION_COLORS)])}'>■</span> "
                                  f"{n}" for i, n in enumerate(names))
                fixed = ", ".join(f"{k} = {v:.2g}" for k, v in p.fixed.items())
                self._set("axes", self.axes,
                          f"x: **{p.x_feature}** [{p.x_values[0]:.2g}, {p.x_values[-1]:.2g}], y: **{p.y_feature}** "
                          f"[{p.y_values[0]:.2g}, {p.y_values[-1]:.2g}]" + (f"; {fixed}" if fixed else "")
                          + f"  \ngreedy action: {legend}; black: state borders; white: current state")
        else:
            self._set("axes", self.axes, "(no projection yet)")
        n_prim = len(s.n_data)
        per = np.bincount([seg.primitive for seg in s.segments], minlength=n_prim)[:n_prim] if s.segments \
            else np.zeros(n_prim, int)
        rows = "\n".join(f"| {names[i] if i < len(names) else i} | {per[i]} | {s.n_data[i]} |"
                         for i in range(n_prim))
        self._set("segments", self.segments, "| primitive | segments | data |\n| --- | --- | --- |\n" + rows)

        def name(i: int) -> str:
            return names[i] if i < len(names) else str(i)

        lines = [f"- step {e.step} (trial {e.trial}): **{name(e.primitive)}** region {e.region} split by "
                 f"{e.criterion}, states {e.n_states_before} → {e.n_states_after}"
                 for e in reversed(s.splits[-8:])]
        self._set("splits", self.splits, "**Splits** (newest first)  \n" + ("\n".join(lines) if lines else "none yet"))

    def remove(self) -> None:
        self.folder.remove()
