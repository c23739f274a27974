"""Feature vectors as the chapters use them, computed from a :class:`~lab.sense.senses.Percept`.

* ch. 3 (3.12.1): ball size, ball horizontal position, and the first three principal components of the six
  goal-region features (3.14); a lost object gets large constants by the side it was lost to.
* ch. 4 (4.3.1): the goal's centroid in each camera; ch. 5 (5.5.1): the ball's and the goal's centroids in
  each camera. Centroids are normalised to [0, 1] x [0, 1] (x right, y down); a lost object is reported
  as lost into the left or the right (two extra states for the learners).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.sense.senses import Percept
from lab.sense.vision import Blob

LOST = 3.0  # ch. 3: |constant| of a lost object's position features (visible ones lie in [-1, 1])
CH3_NAMES = ("ball size", "ball x", "goal PC1", "goal PC2", "goal PC3")
GOAL_FEATURES = ("area", "x", "y", "mu20", "mu02", "mu11")


@dataclass(frozen=True)
class GoalPCA:
    """Principal components of the six goal features (3.14, Table 3.1), on standardised features."""

    mean: np.ndarray  # (6,)
    scale: np.ndarray  # (6,) standard deviations
    components: np.ndarray  # (6, 6): row k is the weight vector of PC k+1
    ratios: np.ndarray  # (6,) contribution ratio of each component
    n_samples: int

    def project(self, goal6: np.ndarray, k: int = 3) -> np.ndarray:
        return ((np.asarray(goal6) - self.mean) / self.scale) @ self.components[:k].T

    def lost_vector(self, side: int) -> np.ndarray:
        """ch. 3 goal features of a goal lost to one side: small and far out to that side."""
        v = np.zeros(3)
        v[0] = -LOST
        # PC2 and PC3 carry the horizontal position; push them the way a goal far to that side would
        x_dir = self.components[1:3, 1] / self.scale[1]
        v[1:] = np.sign(x_dir) * LOST * (side if side else 1)
        return v


def fit_goal_pca(samples: np.ndarray) -> GoalPCA:
    """PCA of goal-feature samples (n, 6) on the correlation matrix; signs fixed so that weights of size
    (area) and position (x) are positive, as in Table 3.1's first two columns."""
    samples = np.asarray(samples, float)
    mean, scale = samples.mean(axis=0), samples.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    z = (samples - mean) / scale
    cov = np.cov(z, rowvar=False)
    vals, vecs = np.linalg.eigh(cov)
    order = np.argsort(vals)[::-1]
    vals, vecs = vals[order], vecs[:, order].T
    for k in range(len(vecs)):  # deterministic sign: the largest-magnitude weight is positive
        j = np.argmax(np.abs(vecs[k]))
        if vecs[k, j] < 0:
            vecs[k] = -vecs[k]
    return GoalPCA(mean, scale, vecs, vals / vals.sum(), len(samples))


def ball_size(blob: Blob, width: int) -> float:
    """Apparent ball diameter as a fraction of the image width: 2 sqrt(area / pi) / W."""
    return 2.0 * np.sqrt(blob.area / np.pi) / width


def ch3_vector(percept: Percept, pca: GoalPCA, camera: str = "perspective") -> np.ndarray:
    """The five ch. 3 features (CH3_NAMES); lost objects get +-LOST by the side they were lost to."""
    view = percept.views[camera]
    w = view.size[0]
    out = np.empty(5)
    ball, goal = view.blobs["ball"], view.blobs["goal"]
    if ball.seen:
        out[0] = ball_size(ball, w)
        out[1] = (ball.cx - (w - 1) / 2) / (w / 2)
    else:
        out[0] = 0.0
        out[1] = LOST * (ball.lost if ball.lost else 1)
    out[2:] = pca.project(goal.moments) if goal.seen else pca.lost_vector(goal.lost)
    return out


@dataclass(frozen=True)
class Centroid:
    """An object's normalised image centroid in one camera, or where it was lost to (ch. 4/5)."""

    seen: bool
    x: float  # [0, 1], left to right
    y: float  # [0, 1], top to bottom
    lost: int  # -1 lost into the left, +1 into the right, 0 seen or unknown


def centroid(percept: Percept, camera: str, obj: str) -> Centroid:
    view = percept.views[camera]
    b = view.blobs[obj]
    w, h = view.size
    if not b.seen:
        return Centroid(False, float("nan"), float("nan"), b.lost)
    return Centroid(True, (b.cx + 0.5) / w, (b.cy + 0.5) / h, 0)
