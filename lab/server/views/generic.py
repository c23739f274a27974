"""The view of any agent whose snapshot is a mapping (scripted agents such as random-walk and approach)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import viser


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, (tuple, list, np.ndarray)):
        return "(" + ", ".join(_fmt(x) for x in list(np.ravel(v))[:8]) + ")"
    return str(v)


class GenericView:
    """A table of the snapshot's fields."""

    def __init__(self, gui: viser.GuiApi):
        self.folder = gui.add_folder("Agent state")
        with self.folder:
            self.md = gui.add_markdown("")
        self._text = ""

    def update(self, snapshot: Any) -> None:
        if isinstance(snapshot, Mapping):
            rows = "\n".join(f"| {k} | {_fmt(v)} |" for k, v in snapshot.items())
            text = "| field | value |\n| --- | --- |\n" + rows if rows else "(no state)"
        else:
            text = f"`{type(snapshot).__name__}`"
        if text != self._text:
            self._text = text
            self.md.content = text

    def remove(self) -> None:
        self.folder.remove()
