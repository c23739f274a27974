"""Incremental segmentation of a sensor space (3.5, 3.6, 3.8, 3.9): stored data, local models, splits, NN.

A datum is an action primitive m, a sensor vector s, the gradient s_dot of s while m was executed, and the
reward r that followed it (3.5, 3.8; we keep the gradient and the reward of one execution in one record, so
that both criteria partition the same representatives). Per primitive, the data are divided into regions
(segments); each region carries a local model s_dot = A s + b fitted by weighted linear regression (3.6).
A region whose data disagree is split in two: first by the reward distribution (3.8), and only if it was
not itself made by a reward split, by the local model's residual (3.9). A new sensor vector belongs to the
region of its nearest representative under the weighted Euclidean norm (NN, 3.6).

Where the two halves go (3.6 step 3) is ``SegmentationParams.split``: ``"cluster"`` is the thesis's rule, two
clusters of the region's sensor values under the weighted Euclidean norm (:func:`cluster_split`);
``"residual"`` is ours, the cut whose two local fits leave the smallest residual (:func:`best_split`). The
composite states (3.7) are :class:`Classifier`'s ``product``: the thesis's direct product, or ours, only the
combinations stored data occupy. scenarios/README.md (chapter 3) has both measured.

The pure functions (registration rule, fit, split, nearest neighbour) are tested on hand-computed cases;
:class:`SensorSpace` holds the arrays and applies them incrementally.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# -- the weighted Euclidean norm ----------------------------------------------------------------------------


def weighted_sq_dist(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Squared weighted Euclidean distances |a_i - b_j|^2 = sum_k (w_k (a_ik - b_jk))^2, shape (..., n, m)."""
    d = (np.asarray(a, float)[..., :, None, :] - np.asarray(b, float)[..., None, :, :]) * w
    return np.einsum("...k,...k->...", d, d)


def nearest(points: np.ndarray, queries: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NN classification (3.6): index of each query's nearest point and the (unsquared) weighted distance."""
    d2 = weighted_sq_dist(queries, points, w)
    idx = np.argmin(d2, axis=-1)
    return idx, np.sqrt(np.take_along_axis(d2, idx[..., None], axis=-1)[..., 0])


# -- registration of data (3.5) -----------------------------------------------------------------------------


def blend(old: np.ndarray | float, new: np.ndarray | float, beta: float) -> np.ndarray | float:
    """The update of a stored datum by a similar new one (3.5): s_dot_i = (1 - beta) s_dot_j + beta s_dot_i."""
    return (1.0 - beta) * new + beta * old


def registration_target(stored_s: np.ndarray, stored_m: np.ndarray, s: np.ndarray, m: int, eps: float,
                        w: np.ndarray) -> int:
    """Which stored datum a new datum (m, s) updates (3.5): the nearest one with the same primitive if it is
    closer than eps, else -1 (register it as a new datum)."""
    same = np.flatnonzero(stored_m == m)
    if len(same) == 0:
        return -1
    d = (stored_s[same] - s) * w
    d2 = np.einsum("nk,nk->n", d, d)
    j = int(np.argmin(d2))
    return int(same[j]) if d2[j] < eps * eps else -1


# -- local models (3.6) -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocalModel:
    """A linear model y = A s + b fitted on one region, and the unbiased variance of its residual."""

    A: np.ndarray  # (d_out, d_in)
    b: np.ndarray  # (d_out,)
    residual_variance: float  # nan when the region has no more data than parameters
    n: int
    dof: int  # n - number of parameters

    def predict(self, s: np.ndarray) -> np.ndarray:
        return np.asarray(s) @ self.A.T + self.b


def _standardise(S: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mu = (c[:, None] * S).sum(0) / c.sum()
    sd = np.sqrt((c[:, None] * (S - mu) ** 2).sum(0) / c.sum())
    sd = np.where(sd > 1e-9, sd, 1.0)
    return (S - mu) / sd, mu, sd


def _solve_batched(X: np.ndarray, Y: np.ndarray, W: np.ndarray, ridge: float) -> np.ndarray:
    """Weighted least squares for k weightings at once: X (n, p), Y (n, d), W (k, n) -> B (k, p, d)."""
    G = np.einsum("kn,ni,nj->kij", W, X, X)
    H = np.einsum("kn,ni,nd->kid", W, X, Y)
    reg = np.full(X.shape[1], ridge)
    reg[-1] = 0.0  # no ridge on the bias
    G = G + np.diag(reg)
    # an empty or single-point side: keep the system solvable (its residual is zero anyway)
    G[:, -1, -1] += 1e-12
    return np.linalg.solve(G, H)


def fit_local_model(S: np.ndarray, Y: np.ndarray, c: np.ndarray | None = None, w_out: np.ndarray | None = None,
                    ridge: float = 0.0) -> LocalModel:
    """Weighted linear regression y = A s + b (3.6, step 2) with the unbiased variance of the residual.

    c are the data's weights (normalised to mean 1), w_out the weights of the norm the residual is measured
    in. The variance is sum_i c_i |y_i - A s_i - b|^2 / (n - p), p = 1 + rank of the centred inputs.
    ``ridge`` shrinks the slopes (on standardised inputs, lambda = ridge * n) so that a region with few data
    does not get wild coefficients; 0 is the plain least-squares fit.
    """
    S, Y = np.asarray(S, float), np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    n, d_in = S.shape
    c = np.ones(n) if c is None else np.asarray(c, float) * n / np.sum(c)
    w_out = np.ones(Y.shape[1]) if w_out is None else np.asarray(w_out, float)
    Z, mu, sd = _standardise(S, c)
    X = np.hstack([Z, np.ones((n, 1))])
    B = _solve_batched(X, Y, c[None], max(ridge * n, 1e-9))[0]
    res = (Y - X @ B) * w_out
    rss = float(np.sum(c * np.einsum("nd,nd->n", res, res)))
    p = 1 + (int(np.linalg.matrix_rank(Z * np.sqrt(c)[:, None], tol=1e-6)) if n > 1 else 0)
    dof = n - p
    A = (B[:-1] / sd[:, None]).T
    b = B[-1] - A @ mu
    return LocalModel(A, b, rss / dof if dof > 0 else float("nan"), n, dof)


# -- splitting a region in two (3.6 step 3, 3.8) -----------------------------------------------------------


def two_means(S: np.ndarray, c: np.ndarray, w: np.ndarray, iters: int = 20) -> np.ndarray:
    """2-means cluster analysis under the weighted norm, started from the two farthest data (deterministic);
    returns the membership mask of the first cluster."""
    d2 = weighted_sq_dist(S, S, w)
    i, j = np.unravel_index(np.argmax(d2), d2.shape)
    centres = S[[i, j]].astype(float)
    mask = np.zeros(len(S), bool)
    for _ in range(iters):
        new = weighted_sq_dist(S, centres, w)
        new_mask = new[:, 0] <= new[:, 1]
        if np.array_equal(new_mask, mask) or new_mask.all() or not new_mask.any():
            mask = new_mask
            break
        mask = new_mask
        for k, m in enumerate((mask, ~mask)):
            centres[k] = (c[m, None] * S[m]).sum(0) / c[m].sum()
    return mask


def split_candidates(S: np.ndarray, c: np.ndarray, w: np.ndarray, min_size: int) -> np.ndarray:
    """The two-cluster partitions of a region that are tried (k, n): the 2-means partition under the weighted
    norm, and every cut along one sensor feature between two consecutive distinct values; each side keeps at
    least min_size data."""
    n, d = S.shape
    out = []
    m = two_means(S, c, w)
    if min_size <= m.sum() <= n - min_size:
        out.append(m)
    if n >= 2 * min_size:
        order = np.argsort(S, axis=0, kind="stable")  # (n, d)
        ranks = np.empty_like(order)
        np.put_along_axis(ranks, order, np.arange(n)[:, None], axis=0)
        sorted_vals = np.take_along_axis(S, order, axis=0)
        cuts = np.arange(min_size, n - min_size + 1)  # the first `cut` in sorted order form side one
        distinct = sorted_vals[cuts - 1] < sorted_vals[cuts]  # (len(cuts), d)
        kk, ff = np.nonzero(distinct)
        if len(kk):
            out.extend(ranks[:, ff].T < cuts[kk][:, None])
    return np.array(out, bool).reshape(-1, n)


def cluster_split(S: np.ndarray, c: np.ndarray, w: np.ndarray, min_size: int) -> np.ndarray | None:
    """Divide a region's data in two as 3.6 step 3 says (``split = "cluster"``, the thesis's rule): "with a
    method of cluster analysis using weighted Euclidean norm as similarity" -- the 2-means partition of the
    sensor values under the weighted norm (:func:`two_means`). Where it cuts does not depend on the
    gradients or rewards; they only decide whether the region is split. Returns the mask of one side, or
    None when a side would hold fewer than min_size data."""
    S = np.asarray(S, float)
    if len(S) < 2 * min_size:
        return None
    mask = two_means(S, np.asarray(c, float), w)
    return mask if min_size <= mask.sum() <= len(S) - min_size else None


def best_split(S: np.ndarray, Y: np.ndarray, c: np.ndarray, w: np.ndarray, w_out: np.ndarray, min_size: int,
               ridge: float = 0.0) -> np.ndarray | None:
    """Divide a region's data in two by our rule (``split = "residual"``, not the thesis's, which is
    :func:`cluster_split`): among :func:`split_candidates` -- the 2-means partition and every cut along one
    feature -- the partition whose two weighted linear fits leave the smallest total residual. Returns the
    mask of one side, or None."""
    S, Y = np.asarray(S, float), np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    c = np.asarray(c, float) * len(S) / np.sum(c)
    masks = split_candidates(S, c, w, min_size)
    if len(masks) == 0:
        return None
    Z, _, _ = _standardise(S, c)
    X = np.hstack([Z, np.ones((len(S), 1))])
    W = np.concatenate([masks * c, ~masks * c])  # (2k, n): both sides of every candidate
    B = _solve_batched(X, Y, W, max(ridge * len(S) / 2, 1e-9))
    res = (Y[None] - np.einsum("ni,kid->knd", X, B)) * w_out
    rss = np.einsum("kn,knd,knd->k", W, res, res)
    k = len(masks)
    total = rss[:k] + rss[k:]
    return masks[int(np.argmin(total))]


# -- the segmented sensor spaces of all primitives ---------------------------------------------------------


@dataclass(frozen=True)
class SegmentationParams:
    """The constants of 3.5, 3.6 and 3.8 (see lab.learn.ch3.LearnerConfig for their meaning)."""

    weights: np.ndarray  # (d,) of the weighted Euclidean norm
    eps: float  # similarity threshold of the registration rule
    beta: float  # weight of the stored value in the update
    fit_threshold: float  # residual variance of s_dot above which a region is split by its model
    reward_threshold: float  # residual variance of r above which a region is split by reward
    min_data: int  # fewest data on each side of a split
    max_segments: int  # most segments per primitive
    count_power: float = 0.5  # a datum's regression weight is count ** count_power
    reward_split: bool = True
    ridge: float = 0.0  # shrinkage of the local models' slopes (see fit_local_model)
    split: str = "cluster"  # where a region is cut: "cluster" (3.6 step 3, cluster_split) or "residual" (ours)


SPLIT_RULES = ("cluster", "residual")


@dataclass(frozen=True)
class Split:
    """One region split: which primitive and segment, by which criterion, at what residual variance."""

    primitive: int
    segment: int  # the local index of the split region (it keeps this index; the other half is new_segment)
    new_segment: int
    criterion: str  # "model" or "reward"
    residual_variance: float


class SensorSpace:
    """Data, segments and local models of every action primitive's sensor space (3.5-3.9)."""

    def __init__(self, n_primitives: int, n_features: int, params: SegmentationParams):
        self.n_primitives, self.d, self.p = n_primitives, n_features, params
        self.m = np.zeros(0, int)  # primitive of each datum
        self.s = np.zeros((0, n_features))  # sensor value (the representative)
        self.sdot = np.zeros((0, n_features))  # gradient
        self.r = np.zeros(0)  # reward that followed
        self.count = np.zeros(0, int)  # how many observations the datum merges
        self.label = np.zeros(0, int)  # local segment index within its primitive
        # per primitive, per segment: local model, residual variances, made by a reward split?
        self.segments: list[list[dict]] = [[] for _ in range(n_primitives)]
        self._dirty: set[tuple[int, int]] = set()

    # -- data (3.5) -------------------------------------------------------------------------------------
    @property
    def n_data(self) -> np.ndarray:
        return np.bincount(self.m, minlength=self.n_primitives)

    def register(self, m: int, s: np.ndarray, sdot: np.ndarray, r: float) -> tuple[int, bool]:
        """Register a datum by the rule of 3.5: update the nearest similar one or store it as new.
        Returns (index, stored as new)."""
        p = self.p
        j = registration_target(self.s, self.m, s, m, p.eps, p.weights)
        if j >= 0:
            self.sdot[j] = blend(self.sdot[j], np.asarray(sdot, float), p.beta)
            self.r[j] = blend(self.r[j], float(r), p.beta)
            self.count[j] += 1
            self._dirty.add((m, int(self.label[j])))
            return j, False
        same = np.flatnonzero(self.m == m)
        if len(same):  # a new representative belongs to the region of its nearest neighbour (NN)
            idx, _ = nearest(self.s[same], np.asarray(s, float)[None], p.weights)
            label = int(self.label[same[idx[0]]])
        else:
            label = 0
            self.segments[m].append(self._empty_segment(by_reward=False))
        self.m = np.append(self.m, m)
        self.s = np.vstack([self.s, np.asarray(s, float)[None]])
        self.sdot = np.vstack([self.sdot, np.asarray(sdot, float)[None]])
        self.r = np.append(self.r, float(r))
        self.count = np.append(self.count, 1)
        self.label = np.append(self.label, label)
        self._dirty.add((m, label))
        return len(self.m) - 1, True

    def _empty_segment(self, by_reward: bool) -> dict:
        d = self.d
        return {"A": np.zeros((d, d)), "b": np.zeros(d), "variance": float("nan"),
                "reward_variance": float("nan"), "by_reward": by_reward}

    # -- local models and splits (3.6, 3.8, 3.9) -------------------------------------------------------
    def members(self, m: int, segment: int) -> np.ndarray:
        return np.flatnonzero((self.m == m) & (self.label == segment))

    def resegment(self) -> list[Split]:
        """Refit the local models of the regions whose data changed and split those that became
        inconsistent, reward criterion first (3.9); repeat on the halves. Returns the splits made."""
        p = self.p
        splits: list[Split] = []
        queue = sorted(self._dirty)
        self._dirty.clear()
        while queue:
            m, g = queue.pop(0)
            idx = self.members(m, g)
            seg = self.segments[m][g]
            if len(idx) == 0:
                continue
            S, Y, R = self.s[idx], self.sdot[idx], self.r[idx]
            c = self.count[idx].astype(float) ** p.count_power
            model = fit_local_model(S, Y, c, p.weights, p.ridge)
            seg.update(A=model.A, b=model.b, variance=model.residual_variance)
            rmodel = fit_local_model(S, R, c)
            seg["reward_variance"] = rmodel.residual_variance
            if len(idx) < 2 * p.min_data or len(self.segments[m]) >= p.max_segments:
                continue
            mask, criterion, var = None, "", float("nan")
            if p.reward_split and rmodel.residual_variance > p.reward_threshold:
                mask = self._divide(S, R, c, np.ones(1), 0.0)
                criterion, var = "reward", rmodel.residual_variance
            elif not seg["by_reward"] and model.residual_variance > p.fit_threshold:
                mask = self._divide(S, Y, c, p.weights, p.ridge)
                criterion, var = "model", model.residual_variance
            if mask is None:
                continue
            new = len(self.segments[m])
            by_reward = seg["by_reward"] or criterion == "reward"
            seg["by_reward"] = by_reward
            self.segments[m].append(self._empty_segment(by_reward))
            self.label[idx[~mask]] = new
            splits.append(Split(m, g, new, criterion, var))
            queue += [(m, g), (m, new)]
        return splits

    def _divide(self, S: np.ndarray, Y: np.ndarray, c: np.ndarray, w_out: np.ndarray, ridge: float
                ) -> np.ndarray | None:
        """The two halves of an inconsistent region (3.6 step 3) by the configured rule."""
        p = self.p
        if p.split == "cluster":
            return cluster_split(S, c, p.weights, p.min_data)
        if p.split == "residual":
            return best_split(S, Y, c, p.weights, w_out, p.min_data, ridge)
        raise ValueError(f"split must be one of {SPLIT_RULES}, got {p.split!r}")

    def model_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local models stacked over all segments: A (G, d, d), b (G, d) and each primitive's first row
        (n_primitives + 1,), so that segment g of primitive m is row offset[m] + g."""
        counts = [len(s) for s in self.segments]
        offset = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        d = self.d
        A = np.array([seg["A"] for segs in self.segments for seg in segs]).reshape(-1, d, d)
        b = np.array([seg["b"] for segs in self.segments for seg in segs]).reshape(-1, d)
        return A, b, offset

    # -- persistence -----------------------------------------------------------------------------------
    def state(self) -> dict:
        return {"m": self.m.copy(), "s": self.s.copy(), "sdot": self.sdot.copy(), "r": self.r.copy(),
                "count": self.count.copy(), "label": self.label.copy(),
                "segments": [[{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in seg.items()}
                              for seg in segs] for segs in self.segments],
                "dirty": sorted(self._dirty)}

    def load(self, st: dict) -> None:
        self.m, self.s, self.sdot = st["m"].copy(), st["s"].copy(), st["sdot"].copy()
        self.r, self.count, self.label = st["r"].copy(), st["count"].copy(), st["label"].copy()
        self.segments = [[{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in seg.items()}
                          for seg in segs] for segs in st["segments"]]
        self._dirty = {tuple(x) for x in st["dirty"]}


# -- composite states (3.7) ---------------------------------------------------------------------------------


class Classifier:
    """The composite state space (3.7) of one segmentation: a state is a combination of one segment per
    primitive, and a sensor vector takes, for each primitive, the segment of its nearest representative (NN).

    ``product = True`` is the thesis's reading (``[learner] composite = "product"``): the state space is the
    direct product of all primitives' segmentations, every combination a state whether or not any datum
    lies in it (a primitive without data counts as one segment), states numbered in mixed radix. ``product =
    False`` is ours (``composite = "occupied"``): only the combinations that stored data occupy exist (the
    product is never enumerated), and a sensor vector whose combination is not occupied takes the state of
    its nearest representative of any primitive -- even where that contradicts a primitive's own segments.
    Immutable: a re-segmentation builds a new one (the old one classifies for the transfer of 3.11).
    """

    def __init__(self, s: np.ndarray, m: np.ndarray, label: np.ndarray, n_primitives: int, w: np.ndarray,
                 product: bool = False):
        self.w = np.asarray(w, float)
        self.n_primitives = n_primitives
        self.product = bool(product)
        self.reps = np.asarray(s, float).copy()
        m, label = np.asarray(m, int), np.asarray(label, int)
        n, d = self.reps.shape
        counts = np.bincount(m, minlength=n_primitives)
        k = max(int(counts.max()) if n else 1, 1)
        # representatives padded per primitive (a primitive without data has one far-away dummy)
        self.padded = np.full((n_primitives, k, d), 1e9)
        self.padded_label = np.full((n_primitives, k), -1)
        slot = np.zeros(n, int)
        order = np.argsort(m, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)])[:-1]
        slot[order] = np.arange(n) - np.repeat(starts, counts)
        self.padded[m, slot] = self.reps
        self.padded_label[m, slot] = label
        self.padded_w = self.padded * self.w
        combos = self.combos(self.reps) if n else np.zeros((0, n_primitives), int)
        if self.product:
            # segments of each primitive (labels 0..k-1; none: the dummy -1, one "segment")
            self.n_segments = np.maximum(self.padded_label.max(axis=1) + 1, 1)
            self.radix = np.concatenate([np.cumprod(self.n_segments[::-1])[::-1][1:], [1]]).astype(int)
            levels = np.indices(tuple(self.n_segments.tolist())).reshape(n_primitives, -1).T
            has = counts > 0
            self.states = np.where(has, levels, -1)
            self.state_of_rep = self._product_index(combos)
        else:
            self.states, self.state_of_rep = np.unique(combos, axis=0, return_inverse=True)
            self.state_of_rep = self.state_of_rep.reshape(-1)
            self.index = {tuple(row): i for i, row in enumerate(self.states.tolist())}

    def _product_index(self, combos: np.ndarray) -> np.ndarray:
        """State numbers of combinations in the direct product (mixed radix; -1, no data, counts as 0)."""
        return np.maximum(np.asarray(combos, int), 0) @ self.radix

    @property
    def n_occupied(self) -> int:
        """States that hold stored data (all of them unless ``product``)."""
        return int(len(np.unique(self.state_of_rep))) if len(self.reps) else 0

    @property
    def n_states(self) -> int:
        return max(len(self.states), 1)

    def combos(self, S: np.ndarray) -> np.ndarray:
        """Segment of each primitive for each sensor vector (n, d) -> (n, n_primitives), by NN."""
        Sw = np.asarray(S, float) * self.w
        d = self.padded_w[None] - Sw[:, None, None, :]  # (n, P, k, d)
        d2 = np.einsum("npkd,npkd->npk", d, d)
        return np.take_along_axis(self.padded_label[None], np.argmin(d2, axis=2)[..., None], axis=2)[..., 0]

    def classify(self, s: np.ndarray) -> int:
        """The composite state of one sensor vector (the per-step path: one vectorised NN per primitive)."""
        if len(self.reps) == 0:
            return 0
        d = self.padded_w - np.asarray(s, float) * self.w
        d2 = np.einsum("pkd,pkd->pk", d, d)
        combo = self.padded_label[np.arange(self.n_primitives), np.argmin(d2, axis=1)]
        if self.product:
            return int(self._product_index(combo))
        i = self.index.get(tuple(combo.tolist()))
        if i is not None:
            return i
        dr = (self.reps - s) * self.w
        return int(self.state_of_rep[int(np.argmin(np.einsum("nd,nd->n", dr, dr)))])

    def classify_many(self, S: np.ndarray) -> np.ndarray:
        """Composite states of many sensor vectors at once (n, d) -> (n,)."""
        S = np.asarray(S, float)
        if len(self.reps) == 0:
            return np.zeros(len(S), int)
        combos = self.combos(S)
        if self.product:
            return self._product_index(combos)
        out = np.array([self.index.get(tuple(c), -1) for c in combos.tolist()], int)
        miss = out < 0
        if miss.any():
            idx, _ = nearest(self.reps, S[miss], self.w)
            out[miss] = self.state_of_rep[idx]
        return out
