"""Frozen pictures of the learners' state: the contract between learners and readers (dashboard, recorder).

A learner's ``Agent.snapshot()`` returns one of these; the dashboard's views and the rerun recorder only
read them. Learners may add fields; readers must tolerate fields they don't know. Arrays are copies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# -- chapter 3: incremental sensor-space segmentation -------------------------------------------------------


@dataclass(frozen=True)
class Segment:
    """One region of one action primitive's segmented sensor space (3.6) with its local model."""

    primitive: int  # index into PRIMITIVE_NAMES
    index: int  # region number within the primitive
    representatives: np.ndarray  # (k, n_features) sensor values of the data in the region
    A: np.ndarray  # (n_features, n_features) local model s_dot = A s + b
    b: np.ndarray  # (n_features,)
    residual_variance: float  # unbiased variance of the fit's residual
    by_reward: bool  # split by the reward distribution (3.8) rather than by the model (3.6)


@dataclass(frozen=True)
class SplitEvent:
    """A re-segmentation (3.6 / 3.8) and the knowledge transfer it caused (3.11)."""

    step: int
    trial: int
    primitive: int
    region: int  # the region that was split
    criterion: str  # "model" or "reward"
    residual_variance: float | None
    n_states_before: int
    n_states_after: int
    transfer: np.ndarray | None = None  # T(old, new), eq. 3.3-3.4 (may be omitted when large)


@dataclass(frozen=True)
class Projection:
    """The state space on two features with the others fixed (Fig. 3.7): greedy action per grid cell."""

    x_feature: str
    y_feature: str
    x_values: np.ndarray  # (nx,)
    y_values: np.ndarray  # (ny,)
    state: np.ndarray  # (ny, nx) composite state index of each cell
    action: np.ndarray  # (ny, nx) greedy action index of each cell
    fixed: dict[str, float] = field(default_factory=dict)  # values of the other features


@dataclass(frozen=True)
class Ch3Snapshot:
    """The chapter-3 learner (3.5-3.11) at one moment."""

    step: int
    trial: int
    feature_names: tuple[str, ...]
    action_names: tuple[str, ...]  # primitives, then the goal-directed action "G" (3.10)
    segments: tuple[Segment, ...]
    n_data: tuple[int, ...]  # stored data per primitive
    states: np.ndarray  # (n_states, n_primitives): segment index per primitive of each composite state (3.7)
    q: np.ndarray  # (n_states, n_actions)
    current_state: int | None
    current_action: int | None
    epsilon: float  # probability of a random action (1 - the rate of optimal action, 3.12.2)
    splits: tuple[SplitEvent, ...]  # the most recent re-segmentations, oldest first
    projection: Projection | None  # Fig. 3.7, recomputed when the state space changes


# -- chapters 4 and 5: layers of learning modules -----------------------------------------------------------


@dataclass(frozen=True)
class LayerSnapshot:
    """One layer of learning modules (4.2.1): goal states, goal state activations, behavior activations."""

    index: int  # 0 = bottom
    name: str  # e.g. "bottom", "layer 1", or a ch. 5 name such as "ball pers. x goal pers."
    n_states: int  # representative states
    n_actions: int  # representative actions
    module_ids: np.ndarray  # (m,) stable ids (a module keeps its id when moved)
    goal_states: np.ndarray  # (m,) representative state index of each module's goal
    goal_activation: np.ndarray  # (m,) g of each module at the current situation (1 at its goal)
    behavior_activation: np.ndarray  # (m,) behavior activation each module receives now
    active: int | None  # id of the module with the behavior activation, if any
    inputs: tuple[int, ...] = ()  # indices of the lower layers it is built on (ch. 5)


@dataclass(frozen=True)
class ImageSpace:
    """A bottom-layer state space that is an image (4.3.1): where the bottom modules' goals lie in it."""

    camera: str  # "perspective" or "omni"
    obj: str  # "goal" or "ball"
    grid: tuple[int, int]  # (nx, ny) representative states on [0, 1]^2
    module_ids: np.ndarray  # (k,) bottom modules whose goal is in this space
    goal_xy: np.ndarray  # (k, 2) their goals as normalised image coordinates (x right, y down)
    current_xy: tuple[float, float] | None  # the current situation in this space (None: lost)


@dataclass(frozen=True)
class Escalation:
    """One decision of the task strategy (4.2.6): can this layer's module nearest the target handle it?"""

    layer: int
    module: int  # module id
    q: float  # its Q (state value) at the current situation
    threshold: float
    activated: bool
    held: bool = False  # decided by the commitment (a higher module keeps control), not by q vs threshold


@dataclass(frozen=True)
class HierarchySnapshot:
    """The multi-layered learning system (4.2, 5.3) at one moment."""

    step: int
    layers: tuple[LayerSnapshot, ...]
    spaces: tuple[ImageSpace, ...]
    q_table_sizes: tuple[int, ...]  # modules x states x actions per layer
    target: dict[str, tuple[float, float]] | None  # target situation per "camera/obj", None if none
    strategy: tuple[Escalation, ...]  # the current decision chain, bottom first
    events: tuple[str, ...]  # recent: module added / moved / deleted, layer added, escalation


@dataclass(frozen=True)
class Ch5Snapshot(HierarchySnapshot):
    """The layer graph of chapter 5 (5.2-5.5) at one moment: the hierarchy's layers (``layers``, with their
    ``inputs``), how each composes its inputs, the chain of command, and the policy-following rates."""

    compose: tuple[str, ...]  # per layer: "bottom", "single", "multiplicative" or "complementary"
    chain: tuple[int, ...]  # the chain of command: layer indices from the one in control down to a bottom
    task: str | None  # the task pursued now ("ball", "goal", "shoot", "target")
    driver: str  # the learner whose policy drives the robot ("hierarchy" or "monolithic")
    following: dict[str, float]  # learner -> share of the last window's steps that followed its policy
    learned_now: dict[str, bool]  # learner -> its policy chose this step's action (else the initial controller)
    trips: int  # targets reached so far (navigation: half round trips; shooting: goals)
    monolithic: dict[str, float]  # the monolithic learner: goal state activation of each task's module now
    structure: tuple[str, ...] = ()  # the graph's own changes: layers added (5.6.3 (1)), auto's choices (ch. 6)
