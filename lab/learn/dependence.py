"""Choosing the approach from experience (chapter 6, "Advanced mechanism for self-organization of hierarchy").

The thesis leaves it as future work: "One of the traditional stochastic methods identifies whether the layers are
independent from each other or not. If the layers are independent from each other, the system apply
'multiplicative approach'. Else, it applies 'complementary approach'." 5.3.2 says what dependent means here: "if
the system acquires the output of one layer, it can predict the output of other one to some extent".

Our test (:func:`choose`): the two lower layers' outputs are their *dominant* modules, sampled over the
experience (the active module with the highest goal state activation, or "none" when no module is active).
The statistic is the mutual information I(A; B) of the two, less its mean under time-shifted surrogates (the
bias of a finite sample), as a share of the smaller entropy -- how much of one layer's output the other
predicts, 0 for independent layers, 1 when one determines the other. Dependent (complementary) when this share
reaches ``threshold`` *and* I exceeds every surrogate's value but a fraction ``alpha``. The significance test
alone would not do: on a real robot nothing is exactly independent, and with thousands of samples the faintest
dependence (the ball and the goal both tend to be out of view when the robot faces a wall) is significant; the
threshold asks for a dependence large enough to be of use.

*Surrogates* (issue 17): the samples are a time series -- the robot stays in a region for many steps, so a few
hundred visits make thousands of samples. A surrogate pairs A with B shifted in time (circularly, by at least a
tenth of the record), which keeps each layer's own time structure and breaks only their link. Shuffling B, the
first choice, destroys that structure too: its mean I is the bias of independent samples, far below that of
so few visits, and two independent layers that dwell came out dependent (measured on ``ch5-robot-auto``, seeds
0-9: ball pers. x goal pers. above 0.1 on three seeds with shuffles -- 0.12, 0.13, 0.18 --, on one with shifts,
0.15; the same-object pairs 0.28-0.44 with shifts).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Choice:
    """The outcome of the test of dependence, with what it was decided on."""

    compose: str  # "complementary" (dependent) or "multiplicative" (independent)
    statistic: float  # (I - mean surrogate I) / min(H_A, H_B)
    threshold: float
    mi_bits: float
    mi_shuffled_bits: float  # mean over the surrogates (B shifted in time)
    p_value: float  # share of surrogates (with the data itself) whose I reaches the data's
    alpha: float
    samples: int
    h_a_bits: float
    h_b_bits: float

    def reason(self) -> str:
        rel = ">=" if self.statistic >= self.threshold else "<"
        sig = "significant" if self.p_value < self.alpha else "not significant"
        dep = "dependent" if self.compose == "complementary" else "independent"
        return (f"{dep}: normalised mutual information {self.statistic:.3f} {rel} threshold {self.threshold:g} "
                f"(I = {self.mi_bits:.3f} bits, {self.mi_shuffled_bits:.3f} with B shifted in time, "
                f"p = {self.p_value:.3g}, "
                f"{sig} at {self.alpha:g}; {self.samples} samples) -> {self.compose}")

    def as_dict(self) -> dict:
        return {**asdict(self), "reason": self.reason()}


def _codes(x: np.ndarray) -> tuple[np.ndarray, int]:
    _, inv = np.unique(np.asarray(x), return_inverse=True)
    return inv.ravel(), int(inv.max()) + 1 if inv.size else 0


def entropy(x: np.ndarray) -> float:
    """H(X) in bits of a sample of categories."""
    c, n = _codes(x)
    if n == 0:
        return 0.0
    p = np.bincount(c, minlength=n) / c.size
    p = p[p > 0]
    return float(-(p * np.log2(p)).sum())


def _mi(ca: np.ndarray, na: int, cb: np.ndarray, nb: int) -> float:
    joint = np.bincount(ca * nb + cb, minlength=na * nb).reshape(na, nb) / ca.size
    pa, pb = joint.sum(axis=1), joint.sum(axis=0)
    nz = joint > 0
    return float((joint[nz] * np.log2(joint[nz] / np.outer(pa, pb)[nz])).sum())


def mutual_information(a: np.ndarray, b: np.ndarray) -> float:
    """I(A; B) in bits of paired samples of categories (the plug-in estimate)."""
    ca, na = _codes(a)
    cb, nb = _codes(b)
    if ca.size == 0:
        return 0.0
    return _mi(ca, na, cb, nb)


def choose(a: np.ndarray, b: np.ndarray, threshold: float = 0.1, alpha: float = 0.01, surrogates: int = 200,
           seed: int = 0) -> Choice:
    """The test of dependence of two lower layers' dominant modules (paired samples in time order, any integer
    labels; -1 may stand for "no active module"): complementary if dependent, multiplicative if independent
    (see the module docstring); ``surrogates`` is how many time-shifted copies of B the data is compared with."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired samples of equal length needed, got shapes {a.shape} and {b.shape}")
    ca, na = _codes(a)
    cb, nb = _codes(b)
    n = int(ca.size)
    ha, hb = entropy(a), entropy(b)
    if n == 0:
        return Choice("multiplicative", 0.0, threshold, 0.0, 0.0, 1.0, alpha, 0, 0.0, 0.0)
    mi = _mi(ca, na, cb, nb)
    rng = np.random.default_rng(seed)
    lo = max(n // 10, 1)  # surrogates: B shifted circularly by lo .. n - lo samples (see the module docstring)
    shifts = rng.integers(lo, max(n - lo, lo + 1), surrogates)
    sh = np.array([_mi(ca, na, np.roll(cb, int(k)), nb) for k in shifts])
    p = float((1 + np.sum(sh >= mi - 1e-12)) / (1 + surrogates))
    low = min(ha, hb)
    stat = 0.0 if low <= 0 else max(mi - float(sh.mean()), 0.0) / low
    dependent = stat >= threshold and p < alpha
    return Choice("complementary" if dependent else "multiplicative", round(stat, 6), threshold, round(mi, 6),
                  round(float(sh.mean()), 6), round(p, 6), alpha, n, round(ha, 6), round(hb, 6))
