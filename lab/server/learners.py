"""The Learner tab's Save / Load panel: saved learners in the lab's own folder, picked by name, never by path.

A browser sends only a plain file name (Save) or one of the entries the server listed (Load); the server
checks the name (:func:`lab.paths.plain_name`), builds the path itself inside ``runs/learners/`` or
``runs/RUN/learner.npz``, re-lists the folder and refuses an entry that is not in it. The file work happens
on the loop thread (:class:`~lab.runtime.SaveLearner`, :class:`~lab.runtime.LoadLearner`): a callback never
touches the learner. Save never overwrites: an existing name is refused (the name field then proposes the
next free one).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from lab.errors import UserError
from lab.learnerfile import FILE_NAME, LearnerFileError, describe, read_manifest
from lab.paths import free_name, inside, plain_name
from lab.runtime import LoadLearner, SaveLearner

SAVED = "learners"  # runs/learners/NAME.npz
NONE = "(no saved learner yet)"


def listing(runs: Path) -> dict[str, Path]:
    """What Load offers: ``run: NAME`` for each run folder of ``runs`` with a learner.npz, ``saved: NAME.npz``
    for each file of ``runs/learners`` -- plain names only, no symbolic links, newest first."""
    found: list[tuple[float, str, Path]] = []
    if runs.is_dir():
        for d in runs.iterdir():
            f = d / FILE_NAME
            if d.is_dir() and not d.is_symlink() and d.name != SAVED and _plain(d.name, "") and f.is_file() \
                    and not f.is_symlink():
                found.append((f.stat().st_mtime, f"run: {d.name}", f))
        saved = runs / SAVED
        if saved.is_dir() and not saved.is_symlink():
            for f in saved.iterdir():
                if f.suffix == ".npz" and f.is_file() and not f.is_symlink() and _plain(f.name, ".npz"):
                    found.append((f.stat().st_mtime, f"saved: {f.name}", f))
    return {label: path for _, label, path in sorted(found, reverse=True)}


def _off_loop(fn: Callable[..., Any], *args: Any) -> bool:
    threading.Thread(target=fn, args=args, name="lab-learner-files", daemon=True).start()
    return True


def _plain(name: str, suffix: str) -> bool:
    try:
        return plain_name(name, suffix) == name if suffix else plain_name(name + ".x", ".x") == name + ".x"
    except UserError:
        return False


class LearnerFilesPanel:
    """Save the running learner under a name; load a run's or a saved learner (its scenario comes with it)."""

    def __init__(self, gui: Any, runtime: Any, send: Callable[[object, Any], Future | None], runs: Path):
        self.gui, self.runtime, self.send, self.runs = gui, runtime, send, runs
        self.saved = runs / SAVED
        gui.add_markdown(f"**Saved learners** · Save writes `{self.saved}/NAME.npz` (never over another file); "
                         f"Load opens a run folder of `{runs}/` or a saved learner, with its scenario.")
        self.name = gui.add_text("Save as", self._proposal(), hint="a plain file name ending in .npz (letters, "
                                 "digits, . _ -), saved in " + str(self.saved))
        entries = tuple(listing(runs)) or (NONE,)
        self.pick = gui.add_dropdown("Open", entries, initial_value=entries[0],
                                     hint=f"run folders of {runs}/ and learners saved here")
        self.pick.on_update(self._on_pick)
        self.info = gui.add_markdown("")
        self.buttons = gui.add_button_group("Learner file", ("Save", "Load", "Refresh"))
        self.buttons.on_click(self._on_button)
        self._describe(self.pick.value)

    # -- names ----------------------------------------------------------------------------------------------
    def _proposal(self) -> str:
        f = self.runtime.frame
        name = f"{f.scenario.name}-s{f.seed}-{time.strftime('%Y%m%d-%H%M%S')}.npz"
        return free_name(self.saved, name) if self.saved.is_dir() else name

    def refresh_list(self, select: str | None = None) -> None:
        entries = tuple(listing(self.runs)) or (NONE,)
        self.pick.options = entries
        if select in entries:
            self.pick.value = select
        elif self.pick.value not in entries:
            self.pick.value = entries[0]
        self._describe(self.pick.value)

    def _describe(self, label: str) -> None:
        path = listing(self.runs).get(label)
        if path is None:
            self.info.content = "" if label == NONE else f"`{label}`: no longer there"
            return
        try:
            self.info.content = f"`{label}`: {describe(read_manifest(path))}"
        except LearnerFileError as e:
            self.info.content = f"⚠️ {e}"

    # -- input ----------------------------------------------------------------------------------------------
    def _on_pick(self, event: Any) -> None:
        self._describe(str(self.pick.value))

    def _on_button(self, event: Any) -> None:
        v = self.buttons.value
        if v == "Save":
            self.save(self.name.value, event)
        elif v == "Load":
            self.load(self.pick.value, event)
        else:
            self.refresh_list()

    def save(self, text: object, event: Any = None) -> Future | None:
        """Save under ``text`` (a plain name checked here) in runs/learners; refused if the name exists."""
        try:
            name = plain_name(text, ".npz", "save as")
            path = inside(self.saved, name)
        except UserError as e:
            return self._refuse(e, event)
        fut = self.send(SaveLearner(str(path), replace=False), event)
        if fut is not None:  # the future completes on the loop thread: the page is updated off it
            fut.add_done_callback(lambda f: _off_loop(self._saved, f, path, event))
        return fut

    def _saved(self, fut: Future, path: Path, event: Any) -> None:
        if fut.exception() is None:
            self.refresh_list(select=f"saved: {path.name}")
            self.name.value = self._proposal()
            self._tell(event, "Saved", f"{path} ({path.stat().st_size / 1e6:.2f} MB)")
        else:
            self.name.value = free_name(self.saved, path.name)

    def load(self, label: object, event: Any = None) -> Future | None:
        """Open one of the listed entries (re-listed now: the browser's choice is only a key)."""
        path = listing(self.runs).get(label) if isinstance(label, str) else None
        if path is None:
            return self._refuse(UserError(f"open: {str(label)[:60]!r} is not a learner listed in {self.runs}/ "
                                          "(press Refresh)"), event)
        fut = self.send(LoadLearner(str(path)), event)
        if fut is not None:
            fut.add_done_callback(lambda f: f.exception() is None and _off_loop(self._tell, event, "Loaded",
                                                                                 str(path)))
        return fut

    def _refuse(self, e: UserError, event: Any) -> None:
        from lab.runtime import Notify

        self.send(Notify(str(e)), None)
        client = getattr(event, "client", None)
        if client is not None:
            client.add_notification("Refused", str(e), color="red", auto_close_seconds=8.0)
        return None

    @staticmethod
    def _tell(event: Any, title: str, text: str) -> bool:
        client = getattr(event, "client", None)
        if client is not None:
            try:
                client.add_notification(title, text, color="green", auto_close_seconds=5.0)
            except Exception:  # the page may have gone
                pass
        return True
