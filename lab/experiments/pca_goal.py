"""pca-goal: the goal PCA of 3.14 (Table 3.1, Fig. 3.20) on our field and camera.

Samples random robot poses where the perspective camera sees at least part of the goal, computes the six
goal-region features, does the PCA on standardised features, and writes the contribution ratios and the
weight table beside the thesis's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lab.config import Scenario, param
from lab.experiments.base import RunContext, pyplot, save_figure, write_csv
from lab.sense.features import GOAL_FEATURES, fit_goal_pca
from lab.sense.goal_pca import THESIS_RATIOS, THESIS_WEIGHTS, sample_goal_moments
from lab.sim import seeded

BUDGET = "steps"


@dataclass(frozen=True)
class PCAConfig:
    """[pca]: the sampling of 3.14."""

    samples: int = param(4350, "Random poses with the goal in view (the thesis used 4,350).", lo=10,
                         hi=1_000_000)


SECTIONS = {"pca": PCAConfig}


def run(scenario: Scenario, ctx: RunContext) -> dict:
    n = scenario.pca.samples
    (rng,) = seeded(scenario.run.seed, 1)
    with ctx.bar(1, f"{scenario.name}: sampling {n} poses", unit="fit") as bar:
        feats, poses = sample_goal_moments(scenario.field, scenario.robot, scenario.perspective,
                                           scenario.vision, n, rng)
        pca = fit_goal_pca(feats)
        bar.update()
    rows = [dict(zip(("robot_x", "robot_y", "heading"), p, strict=True))
            | dict(zip(GOAL_FEATURES, f, strict=True)) for p, f in zip(poses, feats, strict=True)]
    write_csv(ctx.out / "metrics.csv", rows)
    weights = pca.components.T  # rows = variables, columns = components, as Table 3.1
    # agreement with the thesis per component: |cosine| between weight vectors (signs are arbitrary)
    cos = np.abs(np.sum(weights * THESIS_WEIGHTS, axis=0))
    _figures(pca.ratios, weights, ctx)
    return {
        "samples": n,
        "contribution_ratio_pct": (pca.ratios * 100).round(2).tolist(),
        "thesis_contribution_ratio_pct": list(THESIS_RATIOS),
        "weights": {v: weights[i].round(4).tolist() for i, v in enumerate(GOAL_FEATURES)},
        "thesis_weights": {v: THESIS_WEIGHTS[i].tolist() for i, v in enumerate(GOAL_FEATURES)},
        "abs_cosine_with_thesis": cos.round(3).tolist(),
        "pc1_largest_weights": [GOAL_FEATURES[j] for j in np.argsort(-np.abs(weights[:, 0]))[:4]],
        "pc2_largest_weights": [GOAL_FEATURES[j] for j in np.argsort(-np.abs(weights[:, 1]))[:2]],
        "pc3_largest_weights": [GOAL_FEATURES[j] for j in np.argsort(-np.abs(weights[:, 2]))[:2]],
    }


def _figures(ratios: np.ndarray, weights: np.ndarray, ctx: RunContext) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    k = np.arange(1, 7)
    ax.bar(k - 0.2, ratios * 100, 0.4, label="lab")
    ax.bar(k + 0.2, THESIS_RATIOS, 0.4, label="thesis (Fig. 3.20)")
    ax.set_xlabel("principal component")
    ax.set_ylabel("contribution ratio (%)")
    ax.legend()
    save_figure(fig, ctx.out / "contribution_ratio.png")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, w, title in ((axes[0], weights, "lab"), (axes[1], THESIS_WEIGHTS, "thesis (Table 3.1)")):
        im = ax.imshow(w, cmap="coolwarm", vmin=-1, vmax=1)
        ax.set_xticks(range(6), [f"PC{i}" for i in range(1, 7)])
        ax.set_yticks(range(6), GOAL_FEATURES)
        for i in range(6):
            for j in range(6):
                ax.text(j, i, f"{w[i, j]:.2f}", ha="center", va="center", fontsize=7)
        ax.set_title(title)
    fig.colorbar(im, ax=axes, shrink=0.8)
    save_figure(fig, ctx.out / "weights.png")
