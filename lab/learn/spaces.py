"""State spaces of the layers (4.2.3, 4.3.1; 5.3): how a situation becomes a contribution vector.

* :class:`ImageSpace` -- the bottom layer's space on one camera: an object's normalised image centroid on an
  nx x ny grid of representative states over [0, 1]^2 (4.3.1: 9 x 9), optionally with two extra states
  "lost into the left / right" (5.5.1: 9 x 9 + 2 = 83).
* :class:`CompositeSpace` -- several image spaces side by side (4.3.1: perspective + omni = 162
  representative states). A part without lost states is absent while its object is not seen. How the
  parts present share a situation's unit of contribution is the composite's ``mode``:

  - ``"first"`` (our choice for 4.3): the first part present in the given order takes it all -- the
    perspective camera's finer view of the goal, when it has one, else the omnidirectional view. Every
    representative state is then a whole situation, so a module's value at a representative state is the
    value of being in that situation, on the scale of the goal state activation g = clip(V, 0, 1)
    (:meth:`lab.learn.modules.Layer.activations`).
  - ``"share"``: every part present takes an equal share (an additive composite). With two cameras that
    both see the goal, a representative state is then half a situation; the values at single
    representative states are those of half situations and say little (scenarios/README.md, chapter 4),
    which is why 4.3 does not use it.
* :func:`activation_pattern` -- a higher layer's state (4.2.3): the normalised pattern of the goal state
  activations of the lower layer's modules.
* :func:`complementary` and :func:`multiplicative` -- a higher layer's state built on several lower layers
  (5.3.2: n + m representative states; 5.3.1: n x m), and :func:`compose` -- the same in sparse form, by
  *keys* (see :func:`state_keys`), as the layer graph uses it. Either way its representative actions are the
  behavior activations of every lower module (n + m).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from lab.learn.cq import Contribution, multilinear
from lab.sense.features import Centroid


@dataclass(frozen=True)
class ImageSpace:
    """One camera's image of one object as a grid of representative states (row-major, x fastest)."""

    camera: str
    obj: str
    nx: int = 9
    ny: int = 9
    lost_states: bool = False

    @property
    def key(self) -> str:
        return f"{self.camera}/{self.obj}"

    @property
    def n(self) -> int:
        return self.nx * self.ny + (2 if self.lost_states else 0)

    def contribution(self, c: Centroid | None) -> Contribution | None:
        """Multilinear weights of the centroid's cell; a lost object -> its lost state (None without them)."""
        if c is not None and c.seen:
            return multilinear((c.y, c.x), (self.ny, self.nx))
        if not self.lost_states:
            return None
        g = self.nx * self.ny
        if c is not None and c.lost:
            return Contribution.one(g if c.lost < 0 else g + 1)
        return Contribution(np.array([g, g + 1]), np.array([0.5, 0.5]))  # lost, side unknown

    def xy(self, i: np.ndarray | int) -> np.ndarray:
        """Image coordinates (x, y) in [0, 1]^2 of representative states (NaN for the lost states)."""
        i = np.asarray(i)
        grid = i < self.nx * self.ny
        x = np.where(grid, (i % self.nx) / (self.nx - 1), np.nan)
        y = np.where(grid, (i // self.nx) / (self.ny - 1), np.nan)
        return np.stack([x, y], axis=-1)

    def cell(self, c: Centroid) -> int:
        """The representative state nearest a seen centroid."""
        ix = int(np.rint(min(max(c.x, 0.0), 1.0) * (self.nx - 1)))
        iy = int(np.rint(min(max(c.y, 0.0), 1.0) * (self.ny - 1)))
        return iy * self.nx + ix


class CompositeSpace:
    """Image spaces side by side; representative state index = the part's offset + its own index."""

    def __init__(self, parts: Sequence[ImageSpace], mode: str = "first"):
        if mode not in ("first", "share"):
            raise ValueError(f"composite mode must be 'first' or 'share', got {mode!r}")
        self.mode = mode
        self.parts = tuple(parts)
        sizes = [p.n for p in self.parts]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        self.n = int(sum(sizes))
        self.keys = tuple(p.key for p in self.parts)

    def contribution(self, obs: Mapping[str, Centroid | None]) -> Contribution | None:
        """The situation's contribution vector (see ``mode``); None if no part is present."""
        got = []
        for part, off in zip(self.parts, self.offsets, strict=True):
            if part.key not in obs:
                continue
            c = part.contribution(obs[part.key])
            if c is not None:
                got.append((c, off))
                if self.mode == "first":
                    break
        if not got:
            return None
        if len(got) == 1:
            c, off = got[0]
            return Contribution(c.idx + off, c.w)
        share = 1.0 / len(got)
        return Contribution(np.concatenate([c.idx + off for c, off in got]),
                            np.concatenate([c.w * share for c, _ in got]))

    def locate(self, i: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """(part index, index within the part) of representative states."""
        i = np.asarray(i)
        part = np.searchsorted(self.offsets, i, side="right") - 1
        return part, i - self.offsets[part]

    def points(self) -> np.ndarray:
        """(n, 3): part index, x, y of every representative state (x, y NaN for lost states)."""
        out = np.empty((self.n, 3))
        for k, (p, off) in enumerate(zip(self.parts, self.offsets, strict=True)):
            out[off:off + p.n, 0] = k
            out[off:off + p.n, 1:] = p.xy(np.arange(p.n))
        return out

    def grid_distance(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Chebyshev distance in grid steps between representative states (inf across parts / lost states)."""
        pts = self.points()
        a, b = pts[np.asarray(i)], pts[np.asarray(j)]
        steps = np.array([[p.nx - 1, p.ny - 1] for p in self.parts], float)
        same = a[..., 0] == b[..., 0]
        sc = steps[a[..., 0].astype(int)]
        d = np.max(np.abs(a[..., 1:] - b[..., 1:]) * sc, axis=-1)
        return np.where(same & np.isfinite(d), d, np.inf)


def activation_pattern(g: np.ndarray, floor: float = 0.0) -> Contribution | None:
    """A higher layer's state (4.2.3): the lower modules' goal state activations g, normalised to sum one.

    Activations below ``floor`` times the strongest one are left out (our choice: the pattern is then the
    few lower modules the situation is close to, not a haze of small values). None when no lower module
    is active."""
    if g.size == 0:
        return None
    top = g.max()
    if top <= 1e-12:  # (a positive top below 1e-12 once left the pattern empty: seed 6 crashed)
        return None
    idx = np.flatnonzero(g >= max(floor * top, 1e-12))
    w = g[idx]
    return Contribution(idx, w / w.sum())


COMPOSITIONS = ("single", "multiplicative", "complementary")
STRIDE = 1 << 16  # key arithmetic: at most 65,536 module ids per lower layer


def _pattern(g: np.ndarray, floor: float) -> np.ndarray:
    """A lower layer's activations with those below ``floor`` times the strongest set to 0 (dense)."""
    g = np.asarray(g, float)
    top = g.max() if g.size else 0.0
    if top <= 1e-12:
        return np.zeros_like(g)
    return np.where(g >= max(floor * top, 1e-12), g, 0.0)


def complementary(patterns: Sequence[np.ndarray], floor: float = 0.0) -> np.ndarray | None:
    """5.3.2: the state vector on n + m representative states -- the lower layers' goal state activations
    side by side, normalised as *one* pattern (sum 1), so that a layer with no active module leaves the
    situation to the others ("extrapolate the information from the other lower layer"). ``floor`` as in
    :func:`activation_pattern`, relative to the strongest activation of all. None if no lower module is
    active."""
    g = _pattern(np.concatenate([np.asarray(p, float) for p in patterns]), floor)
    tot = g.sum()
    return None if tot <= 0 else g / tot


def multiplicative(patterns: Sequence[np.ndarray], floor: float = 0.0) -> np.ndarray | None:
    """5.3.1: the state vector on n x m representative states (row-major: the first layer's module slowest)
    -- the direct product of the lower layers' activation patterns, each normalised on its own, so the
    product sums to one. None if some lower layer has no active module (the product is then empty)."""
    out = np.ones(1)
    for p in patterns:
        q = _pattern(p, floor)
        tot = q.sum()
        if tot <= 0:
            return None
        out = np.multiply.outer(out, q / tot).ravel()
    return out


def state_keys(compose: str, ids: Sequence[np.ndarray]) -> np.ndarray:
    """The representative states of a higher layer as sorted int64 keys, from the lower layers' module ids:
    single -- the lower module's id (4.2.3); complementary -- ``input * STRIDE + id`` (n + m);
    multiplicative -- ``id_0 * STRIDE + id_1`` (mixed radix for more inputs; n x m, row-major)."""
    ids = [np.asarray(i, np.int64) for i in ids]
    if compose == "single":
        return ids[0].copy()
    if compose == "complementary":
        return action_keys(compose, ids)
    out = np.zeros(1, np.int64)
    for i in ids:
        out = (out[:, None] * STRIDE + i[None, :]).ravel()
    return out


def action_keys(compose: str, ids: Sequence[np.ndarray]) -> np.ndarray:
    """The representative actions of a higher layer: the behavior activation of each lower module (n + m),
    as sorted keys -- the id for a single input, else ``input * STRIDE + id``."""
    ids = [np.asarray(i, np.int64) for i in ids]
    if compose == "single":
        return ids[0].copy()
    return np.concatenate([k * STRIDE + i for k, i in enumerate(ids)]) if ids else np.zeros(0, np.int64)


def action_key(compose: str, part: int, module_id: int) -> int:
    """The key of lower module ``module_id`` of input ``part`` among a layer's actions."""
    return int(module_id) if compose == "single" else part * STRIDE + int(module_id)


def split_action(compose: str, key: int) -> tuple[int, int]:
    """(input, lower module id) of an action key."""
    return (0, int(key)) if compose == "single" else (int(key) // STRIDE, int(key) % STRIDE)


def component(keys: np.ndarray, part: int, n_parts: int) -> np.ndarray:
    """The lower module id of input ``part`` in multiplicative state keys of ``n_parts`` inputs."""
    return (np.asarray(keys, np.int64) // STRIDE ** (n_parts - 1 - part)) % STRIDE


def compose(kind: str, gs: Sequence[np.ndarray], ids: Sequence[np.ndarray],
            floor: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A higher layer's state in sparse form: (keys, weights) of its representative states, from the lower
    layers' goal state activations ``gs`` and module ids (see :func:`state_keys`); None if there is none.
    single: :func:`activation_pattern`; complementary / multiplicative: the nonzero entries of
    :func:`complementary` / :func:`multiplicative`, computed on the few active lower modules only."""
    if kind == "single":
        p = activation_pattern(np.asarray(gs[0], float), floor) if len(gs[0]) else None
        return None if p is None else (np.asarray(ids[0], np.int64)[p.idx], p.w)
    if kind == "complementary":
        g = _pattern(np.concatenate([np.asarray(x, float) for x in gs]), floor)
        keys = action_keys(kind, ids)
        nz = np.flatnonzero(g)
        if nz.size == 0:
            return None
        return keys[nz], g[nz] / g[nz].sum()
    keys, w = np.zeros(1, np.int64), np.ones(1)
    for g, i in zip(gs, ids, strict=True):
        q = _pattern(g, floor)
        nz = np.flatnonzero(q)
        if nz.size == 0:
            return None
        keys = (keys[:, None] * STRIDE + np.asarray(i, np.int64)[nz][None, :]).ravel()
        w = (w[:, None] * (q[nz] / q[nz].sum())[None, :]).ravel()
    return keys, w
