"""A layer of learning modules (4.2.1) with self-distributed goal states (4.2.4).

All modules of a layer share the layer's representative states and actions; their Q-tables are one array
``Q[modules, states, actions]``. Each module has its own goal state (a representative state) and gets
reward 1 at its goal, 0 elsewhere, so its state value says how close the situation is to its goal
(Fig. 4.2). Every module learns from every transition of the shared stream of experience, off-policy, in
one vectorised step (eq. 4.4). The target of eq. 4.4 is clipped to [0, 1], the range of the true values:
interpolated states (and the dense activation patterns of higher layers) otherwise let the max of eq. 4.3
feed on its own overestimates -- we measured values of 1.8 at a higher layer.

Our reading where the thesis is silent: a situation is *at* a module's goal when the goal is its nearest
representative state (the largest contribution), and reaching its goal ends the module's task (the
transition is terminal for it), so values lie in about [0, 1]. (A reward equal to the goal's contribution,
paid every step, makes the states *around* a rarely visited goal collect partial rewards while the robot
hovers there: their values approach r / (1 - gamma (1 - r)), far above the value at the goal itself.)
The goal state activation is the state value normalised so that g = 1 at the goal (4.2.1): with the
reward of arriving at the goal (1) as the only reward, V(s) is already on that scale, so g(s) = V(s)
clipped to [0, 1], and g = 1 when the situation is at the goal. (Dividing by the value *at* the goal state
does not work here: the goal is where a module's task ends, and the value there is the value of whatever
follows -- small for a goal the robot only passes through -- so g saturates at 1 almost everywhere.)

Representative states and actions are named by *keys*: at the bottom the key is the state index; at a
higher layer the keys are the ids of the lower layer's modules (its representative states and actions,
4.2.3), which come and go while the lower layer distributes itself; a layer on several lower layers (5.3)
encodes (input, id) pairs in its keys (:func:`~lab.learn.spaces.state_keys`). Keys are kept in increasing
order; a new lower module inserts states and actions where its keys sort, a deleted one removes them.

*Goals.* A module's goal is one representative state, or -- for a task module of a multiplicative layer
(5.5.1: "reach the ball" on ball x goal) -- a *marginal*: every state whose component of one input is a
given lower module, whatever the others are (``goal_part`` is that input; -1 for one state).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.learn import cq
from lab.learn.cq import Batch, Contribution
from lab.learn.spaces import component

EPS = 1e-9


class Replay:
    """A ring of the most recent transitions of a layer, in keys, as padded arrays (padding weight 0)."""

    def __init__(self, capacity: int, width: int, action_width: int):
        self.capacity, self.width, self.action_width = capacity, width, action_width
        z = np.zeros
        self.s_k, self.s_w = z((capacity, width), np.int64), z((capacity, width))
        self.a_k, self.a_w = z((capacity, action_width), np.int64), z((capacity, action_width))
        self.n_k, self.n_w = z((capacity, width), np.int64), z((capacity, width))
        self.size = 0
        self.pos = 0

    def __len__(self) -> int:
        return self.size

    @staticmethod
    def _put(keys: np.ndarray, w: np.ndarray, k_out: np.ndarray, w_out: np.ndarray) -> None:
        width = k_out.shape[0]
        if keys.size > width:  # keep the largest contributions
            top = np.argsort(-w, kind="stable")[:width]
            keys, w = keys[top], w[top] / w[top].sum()
        k_out[:] = 0
        w_out[:] = 0.0
        k_out[:keys.size] = keys
        w_out[:keys.size] = w

    def add(self, sk: np.ndarray, sw: np.ndarray, ak: np.ndarray, aw: np.ndarray, nk: np.ndarray,
            nw: np.ndarray) -> None:
        if self.capacity == 0:
            return
        i = self.pos
        self._put(sk, sw, self.s_k[i], self.s_w[i])
        self._put(ak, aw, self.a_k[i], self.a_w[i])
        self._put(nk, nw, self.n_k[i], self.n_w[i])
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def rows(self) -> np.ndarray:
        """Row numbers, oldest first."""
        if self.size < self.capacity:
            return np.arange(self.size)
        return (np.arange(self.capacity) + self.pos) % self.capacity

    def state(self) -> dict[str, Any]:
        r = self.rows()
        return {"s_k": self.s_k[r], "s_w": self.s_w[r], "a_k": self.a_k[r], "a_w": self.a_w[r],
                "n_k": self.n_k[r], "n_w": self.n_w[r]}

    def restore(self, st: dict[str, Any]) -> None:
        n = min(len(st["s_k"]), self.capacity)
        for name in ("s_k", "s_w", "a_k", "a_w", "n_k", "n_w"):
            getattr(self, name)[:n] = np.asarray(st[name])[len(st[name]) - n:]
        self.size, self.pos = n, n % self.capacity if self.capacity else 0


@dataclass(frozen=True)
class LayerParams:
    """Learning and self-distribution parameters of one layer (4.2.2, 4.2.4)."""

    alpha: float = 0.25  # learning rate of eq. 4.4
    gamma: float = 0.99  # discount per transition of this layer
    neighbor: float = 0.2  # T of step 1: representative states with a larger contribution are neighbours
    add_below: float = 0.3  # step 5: "low" maximum of the others' goal state activations -> add a module
    delete_above: float = 0.8  # step 6: "high" minimum of the others' activations -> delete the module
    move_margin: float = 0.05  # step 7: move only if the others' activation there is this much lower
    min_visits: int = 20  # a moved goal state must have been the nearest state of this many situations
    add_min_visits: int | None = None  # the same for a new module's goal state (None: min_visits)
    replay: int = 2000  # recent transitions a module just added (or moved) is trained on (0: none)
    replay_sweeps: int = 30  # most batch sweeps over them (value travels one transition per sweep)
    replay_alpha: float = 0.5  # step of a batch sweep
    replay_on_move: bool = False  # a moved module forgets and is retrained on the replay too
    replay_width: int = 8  # representative states kept per remembered situation (largest contributions)
    max_modules: int = 200  # never more modules than this
    activation_gamma: float = 0.0  # g read as this discount per transition (0: g is the normalised Q itself)


@dataclass(frozen=True)
class ModuleEvent:
    """A change of a layer's modules (4.2.4)."""

    kind: str  # "added", "moved" or "deleted"
    layer: int
    module: int  # module id
    goal: int  # goal state key (after the change; the old goal for "deleted")
    old_goal: int | None = None  # for "moved"


class Layer:
    """The learning modules of one layer and their goal states."""

    def __init__(self, index: int, state_keys: np.ndarray, action_keys: np.ndarray, params: LayerParams,
                 n_parts: int = 1, bottom: bool | None = None):
        self.index = index
        self.p = params
        self.n_parts = n_parts  # inputs whose module ids make up a state key (multiplicative: > 1)
        self.state_keys = np.asarray(state_keys, dtype=np.int64).copy()
        self.action_keys = np.asarray(action_keys, dtype=np.int64).copy()
        S, A = len(self.state_keys), len(self.action_keys)
        self.Q = np.zeros((0, S, A))
        self.V = np.zeros((0, S))  # cache of max_j Q_ij (eq. 4.3 at the representative states)
        self.goal_keys = np.zeros(0, dtype=np.int64)
        self.goals = np.zeros(0, dtype=np.int64)  # goal state indices (derived from goal_keys)
        self.goal_part = np.zeros(0, dtype=np.int64)  # -1: the goal is one state; c: a marginal on input c
        self.ids = np.zeros(0, dtype=np.int64)
        self.fixed = np.zeros(0, dtype=bool)  # task modules (5.5.1): never moved or deleted by 4.2.4
        self.keep_goals = False  # no 4.2.4 on this layer: a reused layer's learned structure stays (5.6.3 (1))
        self.next_id = 0
        self.bottom = index == 0 if bottom is None else bottom  # actions are wheel torques (else lower modules)
        self.buffer = Replay(params.replay, params.replay_width, 4 if self.bottom else 1)
        self.visits = np.zeros(S, dtype=np.int64)  # how often each state was the nearest one of a situation
        self.n_updates = 0

    # -- sizes and keys ---------------------------------------------------------------------------------
    @property
    def n_modules(self) -> int:
        return len(self.ids)

    @property
    def n_states(self) -> int:
        return len(self.state_keys)

    @property
    def n_actions(self) -> int:
        return len(self.action_keys)

    def _index(self, keys: np.ndarray, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = np.searchsorted(table, keys)
        pos = np.minimum(pos, max(len(table) - 1, 0))
        ok = (table[pos] == keys) if len(table) else np.zeros(len(keys), bool)
        return pos, ok

    def to_index(self, keys: np.ndarray, w: np.ndarray, actions: bool = False) -> Contribution | None:
        """A contribution given by keys -> by current indices (missing keys dropped, renormalised)."""
        pos, ok = self._index(np.asarray(keys), self.action_keys if actions else self.state_keys)
        if not ok.any():
            return None
        w = np.asarray(w)[ok]
        if w.sum() <= 0:
            return None
        return Contribution(pos[ok], w / w.sum())

    def module_index(self, module_id: int) -> int | None:
        hit = np.flatnonzero(self.ids == module_id)
        return int(hit[0]) if hit.size else None

    # -- learning ---------------------------------------------------------------------------------------
    def at_goal(self, idx: np.ndarray) -> np.ndarray:
        """(M, k): whether representative state idx[j] is (in) module m's goal."""
        idx = np.asarray(idx)
        hit = self.goals[:, None] == idx[None, :]
        if not self.n_marginal:
            return hit
        marginal = self.goal_part >= 0
        if marginal.any():
            comps = self._components()
            hit[marginal] = comps[self.goal_part[marginal]][:, idx] == self.goal_keys[marginal][:, None]
        return hit

    @property
    def n_marginal(self) -> int:
        """How many modules have a marginal goal (cached on the goal_part array)."""
        cache = getattr(self, "_marg_cache", None)
        if cache is None or cache[0] is not self.goal_part:
            cache = self._marg_cache = (self.goal_part, int((self.goal_part >= 0).sum()))
        return cache[1]

    def _components(self) -> np.ndarray:
        """(n_parts, S): the lower module id of each input in each state key (cached per key array)."""
        cache = getattr(self, "_comp_cache", None)
        if cache is None or cache[0] is not self.state_keys:
            comps = np.stack([component(self.state_keys, c, self.n_parts) for c in range(self.n_parts)]) \
                if self.n_states else np.zeros((self.n_parts, 0), np.int64)
            self._comp_cache = cache = (self.state_keys, comps)
        return cache[1]

    def rewards(self, s_next: Contribution) -> np.ndarray:
        """Each module's reward: 1 if its goal is the next situation's nearest representative state -> (M,)."""
        return self.at_goal(s_next.idx[np.argmax(s_next.w)][None])[:, 0].astype(float)

    def learn(self, s: Contribution, a: Contribution, s_next: Contribution, remember: bool = True) -> None:
        """Every module learns from one transition (eq. 4.4), vectorised over modules."""
        if remember and self.p.replay > 0:
            self.buffer.add(self.state_keys[s.idx], s.w, self.action_keys[a.idx], a.w,
                            self.state_keys[s_next.idx], s_next.w)
        self.visits[s_next.idx[np.argmax(s_next.w)]] += 1
        if self.n_modules == 0:
            return
        r = self.rewards(s_next)
        cq.update(self.Q, s, a, r, s_next, self.p.alpha, self.p.gamma, terminal=r, bounds=(0.0, 1.0))
        self.V[:, s.idx] = self.Q[:, s.idx, :].max(axis=2)
        self.n_updates += 1

    def refresh(self) -> None:
        """Recompute the cached state values from Q (after Q was changed from outside)."""
        self.V = self.Q.max(axis=2) if self.n_actions else np.zeros(self.Q.shape[:2])

    def goal_values(self) -> np.ndarray:
        """V at each module's own goal state -> (M,)."""
        return self.V[np.arange(self.n_modules), self.goals]

    def activations(self, s: Contribution | None) -> np.ndarray:
        """Goal state activation g of every module at a situation (4.2.1) -> (M,), g = 1 at the goal."""
        if s is None or self.n_modules == 0:
            return np.zeros(self.n_modules)
        g = self._read(np.clip(cq.max_q(self.Q, s), 0.0, 1.0))
        g[self.at_goal(s.idx[np.argmax(s.w)][None])[:, 0]] = 1.0
        return g

    def state_activations(self, idx: np.ndarray) -> np.ndarray:
        """Goal state activations at representative states -> (M, len(idx))."""
        g = self._read(np.clip(self.V[:, idx], 0.0, 1.0))
        g[self.at_goal(idx)] = 1.0
        return g

    def _read(self, v: np.ndarray) -> np.ndarray:
        """The goal state activation from the normalised value (4.2.1). With ``activation_gamma`` c (issue 22):
        a value gamma^k, k transitions from the goal, is read as c^k, i.e. v^(ln c / ln gamma) -- the
        activations, and so every threshold on them (4.2.4, 4.2.6) and the higher layers' states, stay those
        of a discount c, while the Q tables learn with gamma."""
        c, gamma = self.p.activation_gamma, self.p.gamma
        if c <= 0.0 or not 0.0 < gamma < 1.0 or c == gamma:
            return v
        return v ** (np.log(c) / np.log(gamma))

    def policy(self, m: int, s: Contribution, allowed: np.ndarray | None = None) -> np.ndarray:
        """Module m's optimal action contribution at s (eq. 4.2) -> (A,), with its own goal state left out
        of the sum over representative states (renormalised) unless s is all at the goal. ``allowed`` (a
        boolean mask over the actions, at least one true) restricts the argmax of eq. 4.2 to those actions.

        Our choice: the task of a module ends at its goal (the transition there is terminal), so the greedy
        action *at* the goal state says how to come back after leaving it, not how to arrive. Mixed in while
        approaching, it stalls the robot where the goal's weight balances the others' (we measured robots
        parked on the boundary of the target's cell, a forward and a reverse action cancelling)."""
        keep = ~self.at_goal(s.idx)[m]
        if keep.any() and not keep.all():
            s = Contribution(s.idx[keep], s.w[keep] / s.w[keep].sum())
        if allowed is None:
            return cq.optimal_action(self.Q[m:m + 1], s)[0]
        q = np.where(allowed[None, :], self.Q[m, s.idx], -np.inf)
        out = np.zeros(self.n_actions)
        np.add.at(out, q.argmax(axis=1), s.w)
        return out

    def q_at(self, m: int, s: Contribution) -> float:
        """Module m's max Q at s (eq. 4.3)."""
        return float(cq.max_q(self.Q[m:m + 1], s)[0])

    # -- self-distribution of goal states (4.2.4) -----------------------------------------------------------
    def distribute(self, s: Contribution) -> ModuleEvent | None:
        """Steps 1-7 of 4.2.4 at the current situation s; at most one change per call.

        1 neighbours: representative states whose contribution exceeds T; 2 none -> exit; 3 the query module:
        one whose goal is a neighbour (the nearest, if several); 4 V_max^noquery: the highest goal state
        activation of the other modules at each neighbour; 5 no query and max V^noquery low -> add a module;
        6 a query and min V^noquery high -> delete it; 7 otherwise move the query's goal to the neighbour
        where V^noquery is lowest.

        Our choices where the thesis is silent: a new module's goal is the nearest neighbour (the situation
        the robot is in); a goal (new or moved) must be a state that has been the nearest state of at least
        min_visits situations -- the others' activation is low at a state nobody has experienced, which says
        nothing about the distance to their goals, and goals drifted there would never be reached; a move
        needs the others' activation to be lower by move_margin, so goals do not jitter; a layer keeps fewer
        modules than representative states (4.2.5: "it assigns fewer learning modules than the number of
        states, fewer number of states is assigned at higher layer"), so step 5 adds none once a layer has
        n_states - 1 -- a layer on two lower modules has one, and the layering of 4.2.5 stops there -- and
        step 6 deletes the query module of a layer that has as many modules as states (its density can be no
        higher; it happens when the lower layer deletes a module).

        Why the cap: on two lower modules step 6 seldom reduces a layer to one module. Its situations are
        patterns over the same two states; the task module (5.5.1) has its goal at one of them, and its value
        at the other stays low (seed 2, layer 3, its last 14,500 steps: 72 transitions, 43 ended by the hold
        cap, 18 into the task module's goal; its V there 0.55, at its own goal drifted to 1.63, since the
        0.4 / 0.6 mixtures fit only weighted sums). So step 5 adds a module at the other state, and step 6
        deletes it only if the task module's activation there is high (0.55: not above 0.9, nor 0.65; 6 of
        921 decisions did); the module step 6 would delete -- the task module, the other's activation about
        0.98 at both states -- is never deleted. Layers of two modules on two states were stacked up to
        ``max_layers``.
        """
        p = self.p
        big = s.w > p.neighbor
        nb = s.idx[big]
        if nb.size == 0:
            return None
        w_nb = s.w[big]
        M = self.n_modules
        if M:
            hit = self.at_goal(nb)  # (M, k): module m's goal is neighbour k
            query = None
            if hit.any():
                score = (hit * w_nb).max(axis=1)  # the contribution at each module's goal
                query = int(np.argmax(score))
            G = self.state_activations(nb)
            if query is not None:
                G[query] = -1.0
            vno = np.maximum(G.max(axis=0), 0.0) if M > (query is not None) else np.zeros(nb.size)
        else:
            query, vno = None, np.zeros(nb.size)
        known = self.visits[nb] >= p.min_visits
        if query is None:
            nearest = int(np.argmax(w_nb))
            room = M < min(p.max_modules, self.n_states - 1)  # fewer modules than states (4.2.5)
            if vno.max() < p.add_below and room and self.visits[nb[nearest]] >= (
                    p.min_visits if p.add_min_visits is None else p.add_min_visits):
                return self.add(int(nb[nearest]))
            return None
        if self.fixed[query]:
            return None  # a task module stays where its task is (5.5.1)
        if vno.min() > p.delete_above or M >= self.n_states:  # 6; or every state is a goal (4.2.5)
            return self.delete(query)
        here = int(np.flatnonzero(nb == self.goals[query])[0])
        cand = np.where(known, vno, np.inf)
        lowest = int(np.argmin(cand))
        if lowest != here and np.isfinite(cand[lowest]) and vno[here] - vno[lowest] > p.move_margin:
            return self.move(query, int(nb[lowest]))
        return None

    def add(self, goal: int, fixed: bool = False, part: int = -1, lower: int | None = None) -> ModuleEvent:
        """A new module with its goal at representative state index `goal` (trained on the replay); a
        ``fixed`` one is a task module (see :meth:`assign`). With ``part`` >= 0 the goal is the marginal of
        lower module ``lower`` of input ``part`` (``goal`` is then ignored; see :meth:`assign_marginal`)."""
        S, A = self.n_states, self.n_actions
        self.Q = np.concatenate([self.Q, np.zeros((1, S, A))])
        self.V = np.concatenate([self.V, np.zeros((1, S))])
        key = int(self.state_keys[goal]) if part < 0 else int(lower)
        self.goal_keys = np.append(self.goal_keys, key)
        self.goal_part = np.append(self.goal_part, part)
        self.goals = np.append(self.goals, goal if part < 0 else 0)
        mid = self.next_id
        self.ids = np.append(self.ids, mid)
        self.fixed = np.append(self.fixed, fixed)
        self.next_id += 1
        if part >= 0:
            self._reindex_goals()
        self.replay_module(self.n_modules - 1)
        return ModuleEvent("added", self.index, mid, key)

    def move(self, m: int, goal: int) -> ModuleEvent:
        """Move module m's goal to representative state index `goal` (retrained on the replay if
        replay_on_move, else it keeps what it learned for its old goal)."""
        old = int(self.goal_keys[m])
        self.goal_keys[m] = self.state_keys[goal]
        self.goals[m] = goal
        if self.p.replay_on_move:
            self.replay_module(m)
        return ModuleEvent("moved", self.index, int(self.ids[m]), int(self.state_keys[goal]), old)

    def delete(self, m: int) -> ModuleEvent:
        """Remove module m (a row operation)."""
        ev = ModuleEvent("deleted", self.index, int(self.ids[m]), int(self.goal_keys[m]))
        self.Q = np.delete(self.Q, m, axis=0)
        self.V = np.delete(self.V, m, axis=0)
        self.goal_keys = np.delete(self.goal_keys, m)
        self.goal_part = np.delete(self.goal_part, m)
        self.goals = np.delete(self.goals, m)
        self.ids = np.delete(self.ids, m)
        self.fixed = np.delete(self.fixed, m)
        return ev

    def assign(self, goal: int) -> tuple[int, ModuleEvent | None]:
        """Make a task module with its goal at representative state index `goal` (5.5.1: "We assign tasks
        ... to several modules for stability of assignment system of other modules"): an existing module
        with that goal becomes the task module, else one is added (trained on the replay). A task module
        learns like every other module, but the self-distribution (4.2.4) never moves or deletes it.
        Returns its id and the event of adding it (None if it existed)."""
        hit = np.flatnonzero((self.goals == goal) & (self.goal_part < 0))
        if hit.size:
            self.fixed[hit[0]] = True
            return int(self.ids[hit[0]]), None
        ev = self.add(goal, fixed=True)
        return ev.module, ev

    def assign_marginal(self, part: int, lower: int) -> tuple[int, ModuleEvent | None]:
        """A task module whose goal is every state of a multiplicative layer in which input ``part`` is at
        lower module ``lower`` (5.5.1: "reach the ball" above the ball and the goal layers, whatever the goal
        situation is). Returns its id and the event of adding it (None if it existed)."""
        hit = np.flatnonzero((self.goal_part == part) & (self.goal_keys == lower))
        if hit.size:
            self.fixed[hit[0]] = True
            return int(self.ids[hit[0]]), None
        ev = self.add(0, fixed=True, part=part, lower=lower)
        return ev.module, ev

    def release(self) -> None:
        """The task is over: task modules become ordinary modules again."""
        self.fixed[:] = False

    def replay_module(self, m: int) -> None:
        """Train module m alone, from scratch, on the remembered recent transitions.

        The thesis does not say how a new (or moved) module gets its values; this is our choice, so that its
        goal state activation means something at the next self-distribution decision. The replay is a few
        batch sweeps of eq. 4.4 over the whole record (:func:`~lab.learn.cq.batch_update`); each sweep
        carries the reward at the goal one transition further back.
        """
        self.Q[m] = 0.0
        if self.p.replay_sweeps > 0:
            got = self._replay_batch()
            if got is not None:
                batch, nearest = got
                reward = self.at_goal(nearest)[m].astype(float)
                Qm = self.Q[m]
                for _ in range(self.p.replay_sweeps):
                    if cq.batch_update(Qm, batch, reward, self.p.replay_alpha, self.p.gamma, reward,
                                       (0.0, 1.0)) < 1e-3:
                        break
        self.V[m] = self.Q[m].max(axis=1)

    def _replay_batch(self) -> tuple[Batch, np.ndarray] | None:
        """The remembered transitions as a :class:`~lab.learn.cq.Batch` by current indices, and the nearest
        state of each one's next situation; None if none is usable."""
        if not len(self.buffer):
            return None
        b = self.buffer
        r = b.rows()
        s_i, s_w = self._pad_index(b.s_k[r], b.s_w[r], self.state_keys)
        a_i, a_w = self._pad_index(b.a_k[r], b.a_w[r], self.action_keys)
        n_i, n_w = self._pad_index(b.n_k[r], b.n_w[r], self.state_keys)
        ok = (s_w.sum(1) > 0) & (a_w.sum(1) > 0) & (n_w.sum(1) > 0)
        if not ok.any():
            return None
        batch = Batch.make(s_i[ok], s_w[ok], a_i[ok], a_w[ok], n_i[ok], n_w[ok], self.n_states, self.n_actions)
        return batch, n_i[ok][np.arange(int(ok.sum())), np.argmax(n_w[ok], axis=1)]

    def sweep(self, sweeps: int) -> None:
        """Every module learns again from the remembered recent transitions: ``sweeps`` batch sweeps of eq. 4.4
        (:func:`~lab.learn.cq.batch_update`, step ``replay_alpha``), continuing from its values. Our choice (the
        thesis says nothing about how often a transition is learned from): one pass of eq. 4.4 per transition
        carries a reward one transition back per visit, and values far from a goal converge slowly."""
        if self.n_modules == 0 or sweeps <= 0:
            return
        got = self._replay_batch()
        if got is None:
            return
        batch, nearest = got
        rewards = self.at_goal(nearest).astype(float)
        for m in range(self.n_modules):
            for _ in range(sweeps):
                if cq.batch_update(self.Q[m], batch, rewards[m], self.p.replay_alpha, self.p.gamma, rewards[m],
                                   (0.0, 1.0)) < 1e-3:
                    break
        self.refresh()

    @staticmethod
    def _pad_index(keys: np.ndarray, w: np.ndarray, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Padded key arrays -> current indices; missing keys get weight 0; rows renormalised."""
        pos = np.minimum(np.searchsorted(table, keys), max(len(table) - 1, 0))
        ok = (table[pos] == keys) & (w > 0) if len(table) else np.zeros(keys.shape, bool)
        w = np.where(ok, w, 0.0)
        tot = w.sum(axis=1, keepdims=True)
        return np.where(ok, pos, 0), np.divide(w, tot, out=np.zeros_like(w), where=tot > 0)

    # -- the lower layer changed (higher layers only, 4.2.3, 5.3) ---------------------------------------------
    def _reindex_goals(self) -> None:
        """Goal state indices from the goal keys (a marginal goal: its first state, 0 if it has none)."""
        exact = self.goal_part < 0
        self.goals = np.searchsorted(self.state_keys, self.goal_keys).astype(np.int64)
        for m in np.flatnonzero(~exact):
            hit = np.flatnonzero(component(self.state_keys, int(self.goal_part[m]), self.n_parts)
                                 == self.goal_keys[m])
            self.goals[m] = hit[0] if hit.size else 0

    def insert_keys(self, states: np.ndarray, actions: np.ndarray) -> None:
        """New lower modules: new representative states and actions, each where its key sorts."""
        states = np.setdiff1d(np.asarray(states, np.int64), self.state_keys)
        actions = np.setdiff1d(np.asarray(actions, np.int64), self.action_keys)
        if states.size:
            pos = np.searchsorted(self.state_keys, states)
            self.Q = np.insert(self.Q, pos, 0.0, axis=1)
            self.state_keys = np.insert(self.state_keys, pos, states)
            self.visits = np.insert(self.visits, pos, 0)
        if actions.size:
            pos = np.searchsorted(self.action_keys, actions)
            self.Q = np.insert(self.Q, pos, 0.0, axis=2)
            self.action_keys = np.insert(self.action_keys, pos, actions)
        self._reindex_goals()
        self.refresh()

    def insert_key(self, key: int) -> None:
        """A new lower module under a single-input layer: a new representative state and action."""
        self.insert_keys(np.array([key]), np.array([key]))

    def forget_keys(self, states: np.ndarray, actions: np.ndarray) -> None:
        """A lower module moved its goal: what this layer knew about it (as states, as an action) is void."""
        si = np.flatnonzero(np.isin(self.state_keys, states))
        ai = np.flatnonzero(np.isin(self.action_keys, actions))
        self.Q[:, si, :] = 0.0
        self.Q[:, :, ai] = 0.0
        self.refresh()

    def forget_key(self, key: int) -> None:
        self.forget_keys(np.array([key]), np.array([key]))

    def remove_keys(self, states: np.ndarray, actions: np.ndarray,
                    lower: tuple[int, int] | None = None) -> list[ModuleEvent]:
        """A lower module was deleted: drop its states and action; modules whose goal was one of those states
        (or the marginal of that lower module, ``lower`` = (input, id)) are deleted."""
        gone = (self.goal_part < 0) & np.isin(self.goal_keys, states)
        if lower is not None:
            gone |= (self.goal_part == lower[0]) & (self.goal_keys == lower[1])
        events = [self.delete(m) for m in np.flatnonzero(gone)[::-1]]
        si = np.flatnonzero(np.isin(self.state_keys, states))
        ai = np.flatnonzero(np.isin(self.action_keys, actions))
        self.Q = np.delete(np.delete(self.Q, si, axis=1), ai, axis=2)
        self.state_keys = np.delete(self.state_keys, si)
        self.action_keys = np.delete(self.action_keys, ai)
        self.visits = np.delete(self.visits, si)
        self._reindex_goals()
        self.refresh()
        return events

    def remove_key(self, key: int) -> list[ModuleEvent]:
        """A lower module under a single-input layer was deleted (see :meth:`remove_keys`)."""
        return self.remove_keys(np.array([key]), np.array([key]))

    # -- save / restore -----------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {"index": self.index, "state_keys": self.state_keys.copy(), "action_keys": self.action_keys.copy(),
                "Q": self.Q.copy(), "goal_keys": self.goal_keys.copy(), "ids": self.ids.copy(),
                "goal_part": self.goal_part.copy(), "n_parts": self.n_parts, "bottom": self.bottom,
                "fixed": self.fixed.copy(),
                "next_id": self.next_id, "n_updates": self.n_updates, "buffer": self.buffer.state(),
                "visits": self.visits.copy(), "keep_goals": self.keep_goals}

    @classmethod
    def from_state(cls, st: dict[str, Any], params: LayerParams) -> Layer:
        layer = cls(st["index"], st["state_keys"], st["action_keys"], params, int(st.get("n_parts", 1)),
                    st.get("bottom"))
        layer.Q = np.array(st["Q"], dtype=float).reshape(len(st["ids"]), len(st["state_keys"]),
                                                          len(st["action_keys"]))
        layer.goal_keys = np.array(st["goal_keys"], dtype=np.int64)
        layer.goal_part = np.array(st.get("goal_part", -np.ones(len(layer.goal_keys))), dtype=np.int64)
        layer._reindex_goals()
        layer.ids = np.array(st["ids"], dtype=np.int64)
        layer.fixed = np.array(st.get("fixed", np.zeros(len(layer.ids))), dtype=bool)
        layer.refresh()
        layer.next_id = int(st["next_id"])
        layer.n_updates = int(st["n_updates"])
        layer.visits = np.array(st["visits"], dtype=np.int64)
        layer.keep_goals = bool(st.get("keep_goals", False))
        layer.buffer.restore(st["buffer"])
        return layer
