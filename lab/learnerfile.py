"""Saved learners: one file for a learner's whole state, written atomically, read back without pickle.

A learner file (``learner.npz``) is a zip archive that ``numpy.load(path, allow_pickle=False)`` opens:

* ``manifest.json`` -- what the file is: ``format`` ("lab-learner"), ``format_version``, ``lab_version``,
  ``commit``, the ``scenario`` (name, kind and its resolved configuration, every section), ``seed``,
  ``steps`` and ``trials`` so far, the ``agent`` kind (``Agent.name``), the ``phase`` of the run and the
  ``provenance`` (:func:`lab.provenance.environment`: versions, commit, libraries, machine);
* ``state.json`` -- the structure of the saved state: nested dicts, lists, tuples, numbers and strings,
  with every numpy array replaced by a reference into a packed buffer;
* ``pack/DTYPE.npy`` -- one flat array per dtype holding every array of the state (so thousands of small
  arrays, e.g. a hierarchy's transition record, cost one zip member, not thousands).

The state has up to three parts: ``agent`` (what ``agent.save()`` returns; ``agent.restore`` takes it back),
``world`` (the simulation: see :mod:`lab.simstate`) and ``run`` (an experiment's own progress, e.g. its
metrics rows, for ``lab run --resume``). Dataclass values (a split event, a world snapshot) are written by
name and rebuilt only from the classes registered here (:func:`register`); nothing in a file can name code
to run.

The public API (used by ``lab run``, ``lab serve --load`` and the chapter-5 scenario that reuses the
chapter-4 navigation modules)::

    save_learner(path, agent, scenario, seed, {"steps": n, "trials": k})      # -> the manifest
    state, manifest = load_learner(path, expect_kind="ch4", expect_scenario="ch4-navigate")
    agent.restore(state)
    scenario = scenario_of(manifest)                  # the file's own configuration, not today's .toml

Every problem with a file (missing, truncated, corrupt, another format version, another scenario or agent
kind) raises :class:`LearnerFileError`, a :class:`~lab.errors.UserError` whose one-line message names the
file and what is wrong.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import struct
import sys
import time
import zipfile
import zlib
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lab.errors import UserError

FORMAT = "lab-learner"
FORMAT_VERSION = 1
FILE_NAME = "learner.npz"
_TAGS = ("$a", "$s", "$t", "$q", "$set", "$map", "$dc", "$f", "$cols")
_COLUMNS_FROM = 16  # a list of at least this many equal-length tuples is stored column by column


class LearnerFileError(UserError):
    """A learner file that cannot be used; the message names the file and what is wrong."""


# -- dataclasses a file may hold ----------------------------------------------------------------------------

_REGISTRY: dict[str, type] = {}


def register(*classes: type) -> None:
    """Allow instances of these dataclasses in learner files (they are rebuilt by name, fields by keyword)."""
    for cls in classes:
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{cls!r} is not a dataclass")
        _REGISTRY[f"{cls.__module__}.{cls.__qualname__}"] = cls


def _register_defaults() -> None:
    from lab.learn.snapshots import Projection, SplitEvent
    from lab.sense.features import Blob
    from lab.sense.senses import CameraView, Percept, SetCameraNoise
    from lab.sim import Step
    from lab.world import commands as wc
    from lab.world.physics import Pose, WorldSnapshot
    from lab.world.tasks import Outcome

    register(SplitEvent, Projection, Blob, CameraView, Percept, SetCameraNoise, Step, Pose, WorldSnapshot,
             Outcome, wc.MoveBall, wc.MoveRobot, wc.SetBallDiameter, wc.SetFriction, wc.SetMotorNoise)


# -- encoding: nested values <-> JSON structure + packed arrays ------------------------------------------


class _Packer:
    """Collects arrays by dtype into flat buffers; a reference is [dtype, offset, shape]."""

    def __init__(self) -> None:
        self.parts: dict[str, list[np.ndarray]] = {}
        self.sizes: dict[str, int] = {}

    def add(self, a: np.ndarray, where: str) -> list:
        if a.dtype.hasobject or a.dtype.names is not None or a.dtype.kind not in "biufcUS":
            raise TypeError(f"{where}: arrays of dtype {a.dtype} cannot be saved")
        dt = a.dtype.newbyteorder("=") if a.dtype.byteorder not in "=|" else a.dtype
        name = dt.str.lstrip("<>=|")
        flat = np.ascontiguousarray(a, dtype=dt).reshape(-1)
        off = self.sizes.get(name, 0)
        self.parts.setdefault(name, []).append(flat)
        self.sizes[name] = off + flat.size
        return [name, off, list(a.shape)]

    def buffers(self) -> dict[str, np.ndarray]:
        return {k: (np.concatenate(v) if len(v) > 1 else v[0]) for k, v in self.parts.items()}


def _encode(obj: Any, pk: _Packer, where: str) -> Any:
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int) and not isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float) and not isinstance(obj, np.floating):
        return obj if math.isfinite(obj) else {"$f": repr(obj)}
    if isinstance(obj, np.ndarray):
        return {"$a": pk.add(obj, where)}
    if isinstance(obj, np.generic):
        return {"$s": pk.add(np.asarray(obj), where)}
    if isinstance(obj, tuple):
        return {"$t": [_encode(v, pk, f"{where}[{i}]") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return _columns(obj, pk, where) or [_encode(v, pk, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, deque):
        items = _columns(list(obj), pk, where) or [_encode(v, pk, f"{where}[{i}]") for i, v in enumerate(obj)]
        return {"$q": items, "maxlen": obj.maxlen}
    if isinstance(obj, (set, frozenset)):
        return {"$set": [_encode(v, pk, f"{where}{{}}") for v in obj]}
    if isinstance(obj, Mapping):
        if all(isinstance(k, str) and not k.startswith("$") for k in obj):
            return {k: _encode(v, pk, f"{where}.{k}") for k, v in obj.items()}
        return {"$map": [[_encode(k, pk, f"{where}<key>"), _encode(v, pk, f"{where}[{k!r}]")]
                         for k, v in obj.items()]}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if not _REGISTRY:
            _register_defaults()
        name = f"{type(obj).__module__}.{type(obj).__qualname__}"
        if _REGISTRY.get(name) is not type(obj):
            raise TypeError(f"{where}: {name} is not registered for learner files (lab.learnerfile.register)")
        return {"$dc": name, "f": {f.name: _encode(getattr(obj, f.name), pk, f"{where}.{f.name}")
                                   for f in dataclasses.fields(obj)}}
    raise TypeError(f"{where}: a {type(obj).__name__} cannot be saved in a learner file")


def _columns(items: list, pk: _Packer, where: str) -> dict | None:
    """A long list of equal-length tuples (e.g. a transition record) as columns: one flat array per column of
    arrays (plus their shapes), of ints or of floats; None if the list is not like that."""
    if len(items) < _COLUMNS_FROM or not isinstance(items[0], tuple):
        return None
    width = len(items[0])
    if not all(type(t) is tuple and len(t) == width for t in items):
        return None
    cols = []
    for j in range(width):
        col = [t[j] for t in items]
        first = col[0]
        if isinstance(first, np.ndarray) and all(isinstance(v, np.ndarray) and v.dtype == first.dtype
                                                 and v.ndim == first.ndim for v in col):
            shapes = np.array([v.shape for v in col], np.int64).reshape(len(col), first.ndim)
            flat = np.concatenate([v.reshape(-1) for v in col]) if col else np.zeros(0, first.dtype)
            cols.append({"a": [pk.add(flat, where), pk.add(shapes, where)]})
        elif all(type(v) is int for v in col):
            cols.append({"i": pk.add(np.array(col, np.int64), where)})
        elif all(type(v) is float for v in col):
            cols.append({"f": pk.add(np.array(col, np.float64), where)})
        else:
            return None
    return {"$cols": cols, "n": len(items)}


def _uncolumns(obj: dict, packs: Mapping[str, np.ndarray]) -> list:
    n = int(obj["n"])
    cols: list[list] = []
    for c in obj["$cols"]:
        if "a" in c:
            flat = _decode({"$a": c["a"][0]}, packs)
            shapes = _decode({"$a": c["a"][1]}, packs)  # (n, ndim)
            ends = np.cumsum(np.prod(shapes, axis=1))
            if n and ends[-1] != flat.size:
                raise ValueError("column sizes do not match their data")
            starts = ends - np.prod(shapes, axis=1)
            cols.append([flat[a:b].reshape(sh).copy() for a, b, sh in zip(starts.tolist(), ends.tolist(),
                                                                          map(tuple, shapes.tolist()), strict=True)])
        elif "i" in c:
            cols.append(_decode({"$a": c["i"]}, packs).tolist())
        else:
            cols.append(_decode({"$a": c["f"]}, packs).tolist())
        if len(cols[-1]) != n:
            raise ValueError("a column of the wrong length")
    return [tuple(row) for row in zip(*cols, strict=True)] if cols else [() for _ in range(n)]


def _decode(obj: Any, packs: Mapping[str, np.ndarray]) -> Any:
    if isinstance(obj, list):
        return [_decode(v, packs) for v in obj]
    if not isinstance(obj, dict):
        return obj
    tag = next((k for k in obj if k in _TAGS), None)
    if tag is None:
        return {k: _decode(v, packs) for k, v in obj.items()}
    v = obj[tag]
    if tag in ("$a", "$s"):
        name, off, shape = v
        n = math.prod(shape)
        buf = packs[name]
        if not (isinstance(off, int) and 0 <= off and off + n <= buf.size):
            raise ValueError(f"array reference {v!r} outside its buffer")
        a = buf[off:off + n].reshape(shape).copy()
        return a[()] if tag == "$s" else a
    if tag == "$t":
        return tuple(_decode(x, packs) for x in v)
    if tag == "$cols":
        return _uncolumns(obj, packs)
    if tag == "$q":
        items = _uncolumns(v, packs) if isinstance(v, dict) else [_decode(x, packs) for x in v]
        return deque(items, maxlen=obj.get("maxlen"))
    if tag == "$set":
        return {_decode(x, packs) for x in v}
    if tag == "$map":
        return {_decode(k, packs): _decode(x, packs) for k, x in v}
    if tag == "$f":
        if v not in ("nan", "inf", "-inf"):
            raise ValueError(f"bad float {v!r}")
        return float(v)
    if not _REGISTRY:
        _register_defaults()
    cls = _REGISTRY.get(v)
    if cls is None:
        raise ValueError(f"unknown class {v!r}")
    return cls(**{k: _decode(x, packs) for k, x in obj["f"].items()})


# -- provenance -------------------------------------------------------------------------------------------


def _provenance() -> dict[str, Any]:
    from lab.provenance import environment

    return environment()


def agent_kind(agent: Any) -> str:
    """The agent kind written in (and checked against) a file: the agent's ``name``."""
    return str(getattr(agent, "name", type(agent).__name__))


# -- writing ----------------------------------------------------------------------------------------------


def save_learner(path: str | Path, agent: Any, scenario: Any, seed: int, counters: Mapping[str, int], *,
                 sim: Any = None, run: Any = None, phase: str = "", state: Mapping[str, Any] | None = None,
                 replace: bool = True) -> dict[str, Any]:
    """Write ``agent.save()`` (and the simulation ``sim``, and an experiment's ``run`` progress) to ``path``.

    ``counters``: ``{"steps": ..., "trials": ...}`` so far. ``state``: an already taken ``{"agent": ...,
    "world": ...}`` (instead of reading agent and sim now). The file is written to a temporary file in the
    same folder and renamed over ``path`` (atomic: a crash leaves the old file or the new one, never half a
    file). With ``replace=False`` an existing ``path`` is refused. Returns the manifest."""
    path = Path(path)
    if state is None:
        state = {"agent": agent.save()}
        if sim is not None:
            from lab.simstate import save_simulation

            state["world"] = save_simulation(sim)
    state = dict(state)
    if run is not None:
        state["run"] = run
    env = _provenance()
    manifest = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "lab_version": _lab_version(),
        "commit": (env.get("git") or {}).get("commit"),
        "scenario": {"name": scenario.name, "kind": scenario.scenario.kind, "path": str(scenario.path),
                     "config": _jsonable(scenario.to_dict())},
        "seed": int(seed), "steps": int(counters.get("steps", 0)), "trials": int(counters.get("trials", 0)),
        "agent": {"kind": agent_kind(agent)}, "phase": phase, "parts": sorted(state),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "provenance": env,
    }
    pk = _Packer()
    structure = _encode(state, pk, "state")
    write_file(path, manifest, structure, pk.buffers(), replace=replace)
    return manifest


def write_file(path: Path, manifest: Mapping[str, Any], structure: Any, buffers: Mapping[str, np.ndarray], *,
               replace: bool = True) -> None:
    """The zip archive itself, atomically (temporary file + fsync + rename)."""
    folder = path.parent
    folder.mkdir(parents=True, exist_ok=True)
    if not replace and os.path.lexists(path):
        raise UserError(f"{path.name}: a file of that name already exists in {folder}; pick another name")
    tmp = folder / f".{path.name}.{os.getpid()}.{time.monotonic_ns()}.tmp"
    try:
        with open(tmp, "xb") as f:
            with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
                zf.writestr("manifest.json", json.dumps(manifest, indent=1))
                zf.writestr("state.json", json.dumps(structure, separators=(",", ":")))
                for name, buf in buffers.items():
                    bio = io.BytesIO()
                    np.lib.format.write_array(bio, buf, allow_pickle=False)
                    zf.writestr(f"pack/{name}.npy", bio.getvalue())
            f.flush()
            os.fsync(f.fileno())
        if not replace:
            try:  # an exclusive claim: never replace a file that appeared meanwhile
                os.link(tmp, path)
            except FileExistsError:
                raise UserError(f"{path.name}: a file of that name already exists in {folder}; pick another "
                                "name") from None
            os.unlink(tmp)
        else:
            os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


def _lab_version() -> str:
    import lab

    return lab.__version__


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


# -- reading ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LearnerFile:
    """A learner file read and checked: its manifest and its state parts (agent, world, run)."""

    path: Path
    manifest: dict[str, Any]
    state: dict[str, Any]

    @property
    def agent(self) -> dict[str, Any]:
        return self.state["agent"]

    @property
    def world(self) -> dict[str, Any] | None:
        return self.state.get("world")

    @property
    def run(self) -> Any:
        return self.state.get("run")

    @property
    def steps(self) -> int:
        return int(self.manifest["steps"])

    @property
    def trials(self) -> int:
        return int(self.manifest["trials"])


def learner_path(path: str | Path) -> Path:
    """A file, or a run folder (its ``learner.npz``)."""
    p = Path(path).expanduser()
    return p / FILE_NAME if p.is_dir() else p


def read_manifest(path: str | Path) -> dict[str, Any]:
    """Only the manifest (quick: for listing files); LearnerFileError if it is not a learner file."""
    p = learner_path(path)
    return _open(p, full=False)[0]


def read_learner(path: str | Path, *, expect_kind: str | None = None,
                 expect_scenario: str | None = None) -> LearnerFile:
    """Read and check a learner file (a file or a run folder): every member's checksum, the format and its
    version, and optionally the agent kind and the scenario name. LearnerFileError (one line) otherwise."""
    p = learner_path(path)
    manifest, state = _open(p, full=True)
    _expect(p, manifest, expect_kind, expect_scenario)
    return LearnerFile(p, manifest, state)


def load_learner(path: str | Path, expect_kind: str | None = None,
                 expect_scenario: str | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(agent state, manifest)`` of a learner file: ``agent.restore(state)`` continues the saved learner."""
    f = read_learner(path, expect_kind=expect_kind, expect_scenario=expect_scenario)
    return f.agent, f.manifest


def _expect(p: Path, manifest: dict, expect_kind: str | None, expect_scenario: str | None) -> None:
    sc = manifest["scenario"]["name"]
    kind = manifest["agent"]["kind"]
    if expect_scenario is not None and sc != expect_scenario:
        raise LearnerFileError(f"learner file {p}: a learner of scenario {sc!r}, not {expect_scenario!r}")
    if expect_kind is not None and kind != expect_kind:
        raise LearnerFileError(f"learner file {p}: holds a {kind!r} agent, not a {expect_kind!r} one")


def _open(p: Path, full: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    def bad(what: str) -> LearnerFileError:
        return LearnerFileError(f"learner file {p}: {what}")

    if not p.exists():
        raise bad("no such file" if p.suffix else "no such file or run folder")
    if not p.is_file():
        raise bad("not a file")
    try:
        with open(p, "rb") as fh:
            magic = fh.read(6)
        if magic.startswith(b"\x93NUMPY"):
            raise bad("not a learner file (a plain .npy array, not an archive)")
        if not magic.startswith(b"PK\x03\x04"):
            raise bad("not a learner file (not a zip archive)" if magic else "empty (0 bytes)")
        with np.load(p, allow_pickle=False) as npz:
            if not isinstance(npz, np.lib.npyio.NpzFile):
                raise bad("not a learner file (not an archive)")
            if "manifest.json" not in npz.files:
                raise bad("not a learner file (no manifest.json inside)")
            manifest = json.loads(npz["manifest.json"])
            _check_manifest(manifest, bad)
            if not full:
                return manifest, {}
            broken = npz.zip.testzip()
            if broken is not None:
                raise bad(f"corrupt (member {broken} fails its checksum)")
            structure = json.loads(npz["state.json"])
            packs = {name[len("pack/"):].removesuffix(".npy"): npz[name] for name in npz.files
                     if name.startswith("pack/")}
            state = _decode(structure, packs)
    except LearnerFileError:
        raise
    except (zipfile.BadZipFile, EOFError, zlib.error, struct.error, NotImplementedError) as e:
        raise bad(f"truncated or corrupt ({e})") from None
    except OSError as e:
        raise bad(f"cannot read ({e.strerror or e})") from None
    except (ValueError, KeyError, TypeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise bad(f"corrupt ({type(e).__name__}: {str(e)[:80]})") from None
    if not isinstance(state, dict) or "agent" not in state:
        raise bad("corrupt (no agent state inside)")
    return manifest, state


def _check_manifest(m: Any, bad) -> None:
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise bad(f"not a learner file (format {m.get('format') if isinstance(m, dict) else None!r}, "
                  f"expected {FORMAT!r})")
    v = m.get("format_version")
    if v != FORMAT_VERSION:
        raise bad(f"format version {v!r}; this lab (version {_lab_version()}) reads version {FORMAT_VERSION}")
    try:
        str(m["scenario"]["name"]), str(m["scenario"]["kind"]), dict(m["scenario"]["config"])
        str(m["agent"]["kind"]), int(m["seed"]), int(m["steps"]), int(m["trials"])
    except (KeyError, TypeError, ValueError):
        raise bad("corrupt manifest (a required entry is missing)") from None


# -- the file's scenario ----------------------------------------------------------------------------------


def scenario_of(manifest: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> Any:
    """The Scenario the file was made with, rebuilt from its resolved configuration (validated as a scenario
    file is; ``overrides`` {"run.steps": 5000} change single keys)."""
    from lab.config import Scenario, build_section, common_sections
    from lab.experiments import experiment_sections

    sc = manifest["scenario"]
    src = f"learner file scenario {sc['name']!r}"
    config = {k: dict(v) for k, v in sc["config"].items()}
    for key, value in (overrides or {}).items():
        section, name = key.split(".", 1)
        config.setdefault(section, {})[name] = value
    sections = {**common_sections(), **experiment_sections(sc["kind"], src)}
    built = {}
    for name, cls in sections.items():
        built[name] = build_section(cls, config.get(name, {}), src, name)
    unknown = sorted(set(config) - set(sections))
    if unknown:
        raise UserError(f"{src}: unknown section [{unknown[0]}] (made by another version of the lab?)")
    return Scenario(sc["name"], Path(sc.get("path") or sc["name"]), built)


def describe(manifest: Mapping[str, Any]) -> str:
    """One line: scenario, seed, agent, steps and trials."""
    m = manifest
    return (f"{m['scenario']['name']} seed {m['seed']}, {m['agent']['kind']} agent, {m['steps']} steps, "
            f"{m['trials']} trials")


if __name__ == "__main__":  # python -m lab.learnerfile FILE: print the manifest
    try:
        print(json.dumps(read_manifest(sys.argv[1] if len(sys.argv) > 1 else FILE_NAME), indent=1))
    except UserError as e:
        sys.stderr.write(f"lab: error: {e}\n")
        sys.exit(2)
