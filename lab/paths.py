"""File names from untrusted input (a browser page): plain names inside the lab's own folders, never paths.

A name is checked, never repaired: no separators, no ``..``, no ``~``, no leading dot, a bounded length and
one allowed suffix. Files are created exclusively and without following a symlink, so an existing file (or a
link planted where the new one goes) is never overwritten.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from lab.errors import UserError

MAX_NAME = 100
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def plain_name(text: object, suffix: str, what: str = "file name") -> str:
    """``text`` as a plain file name ending in ``suffix`` (added when it has none); a UserError otherwise."""
    if not isinstance(text, str):
        raise UserError(f"{what}: {type(text).__name__} is not a name; type a file name like session{suffix}")
    name = text.strip()
    if name and not name.endswith(suffix) and "." not in name:
        name += suffix
    shown = name if len(name) <= 40 else name[:37] + "..."
    if (len(name) > MAX_NAME or not _NAME.fullmatch(name) or ".." in name or not name.endswith(suffix)
            or len(name) == len(suffix)):
        raise UserError(f"{what} {shown!r}: must be a plain file name (letters, digits, '.', '_', '-'; no folders, "
                        f"at most {MAX_NAME} characters) ending in {suffix}")
    return name


def inside(folder: Path, name: str) -> Path:
    """``folder / name`` for a checked plain name (the folder is created)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    if path.parent.resolve() != folder.resolve():  # a checked name cannot do this; a second line of defence
        raise UserError(f"file name {name!r}: not inside {folder}")
    return path


def create_new(path: Path) -> Path:
    """Create ``path`` as a new empty file: refuses an existing file or symlink (O_EXCL | O_NOFOLLOW)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags, 0o644)
    except FileExistsError:
        raise UserError(f"{path.name}: a file of that name already exists in {path.parent}; pick another name") \
            from None
    os.close(fd)
    return path


def free_name(folder: Path, name: str) -> str:
    """``name``, or ``stem-2.suffix``, ``stem-3.suffix``, ... : the first that does not exist in ``folder``."""
    p = Path(name)
    candidate, k = name, 1
    while os.path.lexists(folder / candidate):
        k += 1
        candidate = f"{p.stem}-{k}{p.suffix}"
    return candidate


def recording_target(path: Path, flag: str = "--record") -> Path:
    """A recording path the user typed on the command line: ``.rrd``, in an existing folder, not a folder,
    not an existing file or link (a recording is never overwritten); a UserError naming the flag otherwise."""
    path = Path(path).expanduser()
    if path.suffix != ".rrd":
        raise UserError(f"{flag} {path}: must end in .rrd")
    if path.is_dir():
        raise UserError(f"{flag} {path}: is a folder; give a file name ending in .rrd")
    if not path.parent.is_dir():
        raise UserError(f"{flag} {path}: folder {str(path.parent)!r} does not exist")
    if os.path.lexists(path):
        raise UserError(f"{flag} {path}: a file of that name already exists; recordings are never overwritten "
                        f"(e.g. use {path.parent / free_name(path.parent, path.name)})")
    return path


def output_folder(path: Path, flag: str = "--out") -> Path:
    """An output folder the user typed: an existing folder or a new one, never an existing file."""
    path = Path(path).expanduser()
    if os.path.lexists(path) and not path.is_dir():
        raise UserError(f"{flag} {path}: is a file, not a folder")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise UserError(f"{flag} {path}: {parent} is a file, not a folder")
    return path
