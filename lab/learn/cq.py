"""Continuous-valued Q-learning (4.2.2, eqs. 4.1-4.4), vectorised over learning modules.

States and actions are quantised into representative states / actions; a situation (an executed action) is
a *contribution vector* over them: closeness weights that sum to one. Here a contribution vector is sparse,
a :class:`Contribution` (indices and weights): a situation inside a grid cell touches only the cell's
corners (multilinear interpolation), so one learning step reads and writes a few rows of the Q-tables.

Q-tables of all the modules of a layer are one array ``Q[modules, states, actions]``; every function below
takes that array and works on all modules at once (a single module is ``Q[None]``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Contribution:
    """A contribution vector (4.2.2) in sparse form: weights ``w`` (sum 1) of representative ``idx``.

    Indices are unique; entries with zero weight are left out.
    """

    idx: np.ndarray  # (k,) int
    w: np.ndarray  # (k,) float

    def dense(self, n: int) -> np.ndarray:
        out = np.zeros(n)
        out[self.idx] = self.w
        return out

    def at(self, i: int) -> float:
        """The contribution of representative i."""
        hit = self.idx == i
        return float(self.w[hit].sum())

    @staticmethod
    def one(i: int) -> Contribution:
        """e(i): the situation is exactly representative i."""
        return Contribution(np.array([i]), np.array([1.0]))

    @staticmethod
    def from_dense(v: np.ndarray, floor: float = 0.0) -> Contribution | None:
        """The nonzero (>= floor) entries of a nonnegative vector, normalised to sum one; None if none."""
        v = np.asarray(v, float)
        idx = np.flatnonzero(v > max(floor, 0.0)) if floor > 0 else np.flatnonzero(v > 0)
        if idx.size == 0:
            return None
        w = v[idx]
        return Contribution(idx, w / w.sum())


def linear_weights(x: float, n: int) -> tuple[int, int, float]:
    """1-D interpolation on n grid points over [0, 1]: (lower index, upper index, weight of the upper)."""
    pos = min(max(float(x), 0.0), 1.0) * (n - 1)
    i0 = min(int(pos), n - 2)
    return i0, i0 + 1, pos - i0


def multilinear(point: Sequence[float], shape: Sequence[int]) -> Contribution:
    """Contribution vector of a point of [0, 1]^d on a grid of ``shape`` points (row-major index, the last
    axis fastest): multilinear interpolation in the enclosing cell (2^d corners). A grid point gets weight 1.
    """
    if len(shape) == 2:  # the image grids: a fast path with the same result
        (ya, yb, ty), (xa, xb, tx) = linear_weights(point[0], shape[0]), linear_weights(point[1], shape[1])
        n = shape[1]
        idx = np.array([ya * n + xa, ya * n + xb, yb * n + xa, yb * n + xb], dtype=np.int64)
        w = np.array([(1 - ty) * (1 - tx), (1 - ty) * tx, ty * (1 - tx), ty * tx])
        keep = w > 1e-12
        if not keep.all():
            idx, w = idx[keep], w[keep]
        return Contribution(idx, w / w.sum())
    idx, w = [0], [1.0]
    for x, n in zip(point, shape, strict=True):
        i0, i1, t = linear_weights(x, n)
        idx = [i * n + i0 for i in idx] + [i * n + i1 for i in idx]
        w = [v * (1.0 - t) for v in w] + [v * t for v in w]
    keep = [k for k, v in enumerate(w) if v > 1e-12]
    wk = np.array([w[k] for k in keep])
    return Contribution(np.array([idx[k] for k in keep], dtype=np.int64), wk / wk.sum())


def q_value(Q: np.ndarray, s: Contribution, a: Contribution) -> np.ndarray:
    """Q at any state and action, eq. 4.1: sum_ij w_i^s w_j^a Q_ij, for every module -> (M,)."""
    M, S, A = Q.shape
    flat = (s.idx[:, None] * A + a.idx[None, :]).ravel()
    return Q.reshape(M, S * A)[:, flat] @ np.outer(s.w, a.w).ravel()


def greedy(Q: np.ndarray, s: Contribution) -> np.ndarray:
    """argmax_j Q_ij of every touched representative state, per module -> (M, k) action indices."""
    return Q[:, s.idx, :].argmax(axis=2)


def optimal_action(Q: np.ndarray, s: Contribution) -> np.ndarray:
    """Optimal action contribution vector, eq. 4.2: a* = sum_i w_i^s e(argmax_j Q_ij), per module -> (M, A)."""
    M, _, A = Q.shape
    best = greedy(Q, s)
    out = np.zeros((M, A))
    np.add.at(out, (np.arange(M)[:, None], best), s.w)
    return out


def max_q(Q: np.ndarray, s: Contribution) -> np.ndarray:
    """max Q, eq. 4.3: sum_ij w_i^s w_j^{a*} Q_ij with a* of eq. 4.2, per module -> (M,). This is V(s).

    With a* = sum_i' w_i' e(best_i'), max Q = sum_i sum_i' w_i w_i' Q_{i, best_i'}: the cross terms.
    """
    M = Q.shape[0]
    k = s.idx.size
    Qs = Q[:, s.idx, :]
    best = Qs.argmax(axis=2)
    cross = Qs[np.arange(M)[:, None, None], np.arange(k)[None, :, None], best[:, None, :]]  # (M, k, k)
    return cross.reshape(M, k * k) @ np.outer(s.w, s.w).ravel()


def update(Q: np.ndarray, s: Contribution, a: Contribution, r: np.ndarray | float, s_next: Contribution,
           alpha: float, gamma: float, terminal: np.ndarray | float = 0.0,
           bounds: tuple[float, float] | None = None) -> np.ndarray:
    """Continuous Q update, eq. 4.4, in place for every module (each with its own reward r_m):

    Q_ij <- Q_ij + alpha w_i^s w_j^a (r + gamma (1 - terminal) V(s') - Q(s, a)), V(s') = max Q of eq. 4.3.
    ``terminal`` (per module, in [0, 1]) is the part of s' where the module's task ends (0: eq. 4.4 as
    printed); ``bounds`` clip the target r + gamma V(s') to the range the true values lie in (None: eq. 4.4
    as printed). Returns the TD errors (M,).
    """
    M, S, A = Q.shape
    v_next = max_q(Q, s_next) * (1.0 - np.asarray(terminal, float))
    flat = (s.idx[:, None] * A + a.idx[None, :]).ravel()
    ww = np.outer(s.w, a.w).ravel()
    Q2 = Q.reshape(M, S * A)
    block = Q2[:, flat]
    target = np.asarray(r, float) + gamma * v_next
    if bounds is not None:
        target = np.clip(target, *bounds)
    delta = target - block @ ww
    Q2[:, flat] = block + (alpha * delta)[:, None] * ww
    return delta


def batch_update(Q: np.ndarray, batch: Batch, r: np.ndarray, alpha: float, gamma: float,
                 terminal: np.ndarray | float = 0.0, bounds: tuple[float, float] | None = None) -> float:
    """Eq. 4.4 applied to a batch of N transitions at once for one module, Q (S, A) in place.

    Each Q_ij moves by alpha times the contribution-weighted mean of the TD errors of the transitions that
    touch it (their sum where the total weight is below one, as N single updates of eq. 4.4 would).
    Returns the largest change.
    """
    S, A = Q.shape
    Qn = Q[batch.n_idx]  # (N, k, A)
    best = Qn.argmax(axis=2)
    N, k = best.shape
    cross = Qn[np.arange(N)[:, None, None], np.arange(k)[None, :, None], best[:, None, :]]  # (N, k, k)
    v_next = np.einsum("nij,ni,nj->n", cross, batch.n_w, batch.n_w) * (1.0 - np.asarray(terminal, float))
    flatQ = Q.reshape(S * A)
    target = r + gamma * v_next
    if bounds is not None:
        target = np.clip(target, *bounds)
    delta = target - (flatQ[batch.flat] * batch.ww).sum(axis=1)
    num = np.bincount(batch.flat.ravel(), (batch.ww * delta[:, None]).ravel(), S * A)
    step = alpha * num / np.maximum(batch.den, 1.0)
    flatQ += step
    return float(np.abs(step).max()) if step.size else 0.0


@dataclass(frozen=True)
class Batch:
    """N transitions as padded arrays (padding has weight 0) for :func:`batch_update`."""

    flat: np.ndarray  # (N, ks * ka) flat (state, action) indices of s and a
    ww: np.ndarray  # (N, ks * ka) their weights w_i^s w_j^a
    n_idx: np.ndarray  # (N, kn) state indices of s'
    n_w: np.ndarray  # (N, kn) their weights
    den: np.ndarray  # (S * A,) total weight of each (state, action) over the batch

    @staticmethod
    def make(s_idx: np.ndarray, s_w: np.ndarray, a_idx: np.ndarray, a_w: np.ndarray, n_idx: np.ndarray,
             n_w: np.ndarray, n_states: int, n_actions: int) -> Batch:
        N = s_idx.shape[0]
        flat = (s_idx[:, :, None] * n_actions + a_idx[:, None, :]).reshape(N, -1)
        ww = (s_w[:, :, None] * a_w[:, None, :]).reshape(N, -1)
        den = np.bincount(flat.ravel(), ww.ravel(), n_states * n_actions)
        return Batch(flat, ww, n_idx, n_w, den)


def state_values(Q: np.ndarray) -> np.ndarray:
    """V at every representative state, max_j Q_ij (eq. 4.3 with s = e(i)) -> (M, S)."""
    return Q.max(axis=2)
