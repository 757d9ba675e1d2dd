"""Navigation-intent search (thesis §5.3, algs. 5–6), batched over aircraft.

A path n = (s_1, …, s_m) from the aircraft's pseudo-state s_0 has probability

    P(n) = p(s_1 | x̂, m̂) Π_{i<m} π_{s_i s_{i+1}}                                     (eq. 5.1)

and a lower-bound length D(n) = |x̂_pos − s_1| + Σ |s_i − s_{i+1}| (eq. 5.33, 3-D distance
between the state means).

* :func:`uninformed_search` (alg. 5) — breadth first from every single-state path with
  P ≥ p_min. A path stops growing when its last state is terminal (has a self-transition),
  when every one-step extension falls below p_min (extensions below p_min are discarded, so
  no returned path has P < p_min), or when D / V ≥ t_max (the path that crosses t_max is kept,
  so the trajectories cover the window, and not extended). By eqs. 5.29–5.32 the probabilities
  of all m-state paths sum to ≤ 1, so at most 1 / p_min paths of any length m are returned,
  whatever S is.
* :func:`informed_search` (alg. 6) — known goal g: grown backwards from g by dynamic
  programming (a suffix (s_i, …, g) is shared by every path that ends with it), so only paths
  reaching g are grown. A suffix with probability q = Π π is emitted as the path
  (s_0 →) s_i … g when p(s_i | x̂, m̂) q ≥ p_min, and extended backwards by a predecessor j of
  s_i (π_{j s_i} > 0, j ≠ s_i, j ≠ g) while ub_j · π_{j s_i} q ≥ p_min, ub_j = max_s p(s | x̂, m̂)
  M[s, j] with M the max-product closure of the chain (:func:`best_path_products`; no extension of
  a weaker suffix can reach p_min, so the paths are those of the looser bound max_s p(s)) and
  D(suffix) / V < t_max (prepending a state never shortens D, by the triangle inequality). States with self-transitions may be passed
  through (they are terminal only for alg. 5). A state without predecessors ends a branch.
* :func:`search_paths` — informed where a goal is given, with the fallback to the uninformed
  search for aircraft whose informed search finds no path (thesis §5.3.2).

Cost (thesis fig. 6-5, table 6.1): ``n_tested`` counts the navigation states whose path
probability was evaluated (the S first states of each search, then every successor — or
predecessor — with a non-zero transition of each partial path grown); ``n_added`` counts the
states appended to a partial path (P ≥ p_min, or above the bound in alg. 6).

Only Python loops over the path depth run (≤ ``max_depth``); each level is vectorised over the
partial paths of all aircraft.

Context (issue #16): every search takes ``log_w`` (N, S), the per-aircraft destination
log-weights w(x) of a context prior (:meth:`hier_intent.priors.ContextPrior.state_log_weights`).
Aircraft i then searches the tilted chain P_x[s, j] = π_sj e^{w_ij} / Σ_k π_sk e^{w_ik}
(:func:`hier_intent.priors.tilt_rows` on the rows a level needs, the matching columns for alg. 6's
predecessors, per-aircraft goal bounds and continuation successors), still one array operation
per level for all aircraft: the result of an aircraft is that of a model whose P is its P_x,
whichever aircraft share the batch. ``log_w=None`` is the context-free search, unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hier_intent.model import NavigationIntent
from hier_intent.priors import tilt_rows

from .kalman import contract_bl
from .matching import ModelArrays

__all__ = ["SearchParams", "PathSet", "StopReason", "uninformed_search", "informed_search", "search_paths",
           "concat_path_sets", "empty_path_set", "goal_reach_probability", "goal_best_probability",
           "best_path_products", "continue_paths", "continuation_successors", "continuation_costs",
           "ChainTilt", "select_path_sets"]


class StopReason:
    """Why a returned path stopped growing (:attr:`PathSet.stop`)."""

    TERMINAL = 0  #: its last state has a self-transition
    PROBABILITY = 1  #: every extension falls below p_min
    TIME = 2  #: D / V ≥ t_max
    DEPTH = 3  #: ``max_depth`` states (guard against zero-length cycles)
    GOAL = 4  #: informed search: the path ends at the goal
    NAMES = ("terminal", "probability", "time", "depth", "goal")


class ChainTilt:
    """The tilted chains P_x of N aircraft (module docstring, "Context"), evaluated on demand.

    Parameters
    ----------
    P : (S, S)
        Context-free transitions.
    log_w : (N, S)
        w(x) per aircraft (finite).

    Attributes
    ----------
    log_w : (N, S)
    log_Z : (N, S)
        Log row normalisers, log Σ_k π_sk e^{w_ik} (−inf for a row of P that is all zero): a
        product with the aircraft's e^{w − max w}, and a log-sum-exp shifted by the row's own
        successors where that underflows (as :func:`hier_intent.priors.tilt_rows`).
    """

    #: Entries of one chunk of dense per-aircraft (n, S, S) arrays (memory bound of :meth:`dense`).
    CHUNK = 1 << 22

    def __init__(self, P, log_w):
        self.P = np.asarray(P, float)
        S = self.P.shape[0]
        w = np.asarray(log_w, float)
        if w.ndim != 2 or w.shape[1] != S:
            raise ValueError(f"log_w must have shape (N, {S}); got {w.shape}")
        if not np.isfinite(w).all():
            raise ValueError("log_w must be finite")
        self.log_w = w
        with np.errstate(divide="ignore"):
            self.log_P = np.log(self.P)
        c = w.max(axis=1, keepdims=True)
        Z = np.exp(w - c) @ self.P.T
        with np.errstate(divide="ignore"):
            self.log_Z = np.log(Z) + c
        bad = (Z < np.finfo(float).tiny) & (self.P.sum(axis=1) > 0)[None, :]
        if bad.any():  # every successor underflowed: the row's own shift
            i, s = np.nonzero(bad)
            a = self.log_P[s] + w[i]
            m = a.max(axis=1, keepdims=True)
            self.log_Z[i, s] = m[:, 0] + np.log(np.exp(a - m).sum(axis=1))

    def _exp(self, log_num, log_Z) -> np.ndarray:
        """exp(log_num − log_Z), 0 where the row has no successor or the entry is a structural zero."""
        with np.errstate(invalid="ignore"):
            lp = log_num - log_Z
        return np.where(np.isfinite(log_Z) & np.isfinite(log_num), np.exp(lp), 0.0)

    def rows(self, states, air) -> np.ndarray:
        """(k, S) P_x[s, :] of aircraft ``air`` in state ``states`` (:func:`hier_intent.priors.tilt_rows`)."""
        return tilt_rows(self.P, states, self.log_w[air])

    def columns(self, states, air) -> np.ndarray:
        """(k, S) P_x[:, s] of aircraft ``air`` (row r: p_x(next = states[r] | now = j) over j)."""
        return self._exp(self.log_P[:, states].T + self.log_w[air, states][:, None], self.log_Z[air])

    def dense(self, air) -> np.ndarray:
        """(k, S, S) P_x of the aircraft ``air`` (for the goal bounds; callers chunk by :attr:`CHUNK`)."""
        return self._exp(self.log_P[None, :, :] + self.log_w[air][:, None, :], self.log_Z[air][:, :, None])

    def chunks(self, air):
        """``air`` split so that each chunk's (k, S, S) array holds at most :attr:`CHUNK` entries."""
        S = self.P.shape[0]
        step = max(1, self.CHUNK // max(S * S, 1))
        return [air[i:i + step] for i in range(0, len(air), step)]


def _chain_tilt(ma: ModelArrays, log_w):
    """:class:`ChainTilt` of ``log_w`` (None: None; a ChainTilt passes through)."""
    if log_w is None or isinstance(log_w, ChainTilt):
        return log_w
    return ChainTilt(ma.P, log_w)


@dataclass(frozen=True)
class SearchParams:
    """Parameters of algs. 5–6.

    Attributes
    ----------
    p_min : float
        Minimum path probability, in (0, 1] (0 allowed for tests of eq. 5.32 with a small
        ``max_depth``). Default 0.05 (thesis §6.1.3's chosen value).
    t_max : float, s
        Maximum path time (D / V). Default 300 s (the thesis's longest look-ahead).
    p_min_informed, t_max_informed : float or None
        Looser values for alg. 6 (thesis §5.3.2); default the same as ``p_min``, ``t_max``.
    max_depth : int
        Hard cap on the number of states of a path (a design choice): 64, far beyond any path that
        p_min and t_max allow unless the model has a zero-length cycle of probability 1.
    continue_chain : bool
        :func:`search_paths` continues every path whose D / V is below t_max along the
        navigation chain (:func:`continue_paths`), so that the trajectory covers the window
        [a design choice, default True; False: the bare algs. 5–6].
    continuation : {"expected", "most_likely"}
        The successor the continuation appends (:func:`continuation_successors`; default
        "expected", the Bayes choice under squared error) (a design choice).
    continuation_revisit : bool
        The continuation may append a state already on the path (True: the successor rule
        alone, as before; it can then cycle between two near states, e.g. a turn start and a
        descent start 300 m apart, for the rest of t_max). False (default): the rule's successor
        among the states not yet on the path; the continuation stops when none is left [a design choice;
        val400, learned model: RMS at 100/200/300 s see docs/intent.md].
    stop_at_goal : bool
        An informed path is not continued past its goal: the goal is the pilot's destination
        (thesis g(k)); a goal on the ground (a runway threshold) then ends in the roll-out of
        :func:`hier_intent.inference.trajectory.build_trajectories` [a design choice, default True].
    condition_on_goal : bool
        Alg. 6 compares p_min with the path probability *given that the goal is reached*,
        P(n | g) = P(n) / P(reach g) (:func:`goal_reach_probability`) [a design choice, default True;
        False: the unconditioned P(n) of eq. 5.1].
    informed_retry : tuple of float
        Alg. 6: an aircraft whose search returns no path is searched again with p_min
        multiplied by each factor in turn (default (0.5, 0.25, 0.1, 0.01): the first level that
        finds a path is kept, so the path set stays small) before the fallback to alg. 5
        [a design choice; on the medium test set no retry found a path in 55 % of the full-stop reports,
        this ladder in 86 %].
    """

    p_min: float = 0.05
    t_max: float = 300.0
    p_min_informed: float | None = None
    t_max_informed: float | None = None
    max_depth: int = 64
    continue_chain: bool = True
    continuation: str = "expected"
    continuation_revisit: bool = False
    stop_at_goal: bool = True
    condition_on_goal: bool = True
    informed_retry: tuple = (0.5, 0.25, 0.1, 0.01)

    def __post_init__(self):
        for name in ("p_min", "p_min_informed"):
            v = getattr(self, name)
            if v is not None and not (0.0 <= v <= 1.0):
                raise ValueError(f"{name} must lie in [0, 1], got {v}")
        for name in ("t_max", "t_max_informed"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")
        if int(self.max_depth) < 1:
            raise ValueError(f"max_depth must be ≥ 1, got {self.max_depth}")
        if self.continuation not in ("expected", "most_likely"):
            raise ValueError(f"continuation must be 'expected' or 'most_likely', got {self.continuation!r}")
        if any(not (0.0 < float(f) < 1.0) for f in self.informed_retry):
            raise ValueError(f"informed_retry factors must lie in (0, 1), got {self.informed_retry}")

    @property
    def informed_p_min(self) -> float:
        return self.p_min if self.p_min_informed is None else self.p_min_informed

    @property
    def informed_t_max(self) -> float:
        return self.t_max if self.t_max_informed is None else self.t_max_informed


@dataclass
class PathSet:
    """Paths of N aircraft, flat and sorted by aircraft, then by decreasing probability.

    Attributes
    ----------
    aircraft : (n,) int64
        Row of the aircraft (0..N−1) each path belongs to.
    states : (n, L) int64
        State indices s_1 … s_m, padded with −1.
    length : (n,) int64
        m.
    probability : (n,)
        P(n) (eq. 5.1).
    first_probability : (n,)
        p(s_1 | x̂, m̂), the probability of the first segment.
    distance_m : (n,) m
        D(n) (eq. 5.33).
    stop : (n,) int8
        :class:`StopReason`.
    offsets : (N + 1,) int64
        Paths of aircraft i are rows ``offsets[i]:offsets[i+1]``.
    n_tested, n_added : (N,) int64
        Search cost per aircraft (module docstring).
    informed : (N,) bool
        The paths of the aircraft come from the informed search.
    goal : (N,) int64
        Goal state given to the search (−1: none).
    n_searched : (n,) int64, optional
        States found by the search itself (algs. 5–6); the states beyond them up to ``length``
        are the chain continuation of :func:`continue_paths` (default: ``length``, none).
    """

    aircraft: np.ndarray
    states: np.ndarray
    length: np.ndarray
    probability: np.ndarray
    first_probability: np.ndarray
    distance_m: np.ndarray
    stop: np.ndarray
    offsets: np.ndarray
    n_tested: np.ndarray
    n_added: np.ndarray
    informed: np.ndarray
    goal: np.ndarray
    n_searched: np.ndarray | None = None

    def __post_init__(self):
        if self.n_searched is None:
            self.n_searched = np.asarray(self.length, np.int64).copy()

    def __len__(self) -> int:
        return int(self.aircraft.shape[0])

    @property
    def n_aircraft(self) -> int:
        return int(self.offsets.shape[0] - 1)

    @property
    def n_paths(self) -> np.ndarray:
        """(N,) number of paths per aircraft."""
        return np.diff(self.offsets)

    def last_state(self) -> np.ndarray:
        """(n,) last state of each path."""
        return self.states[np.arange(len(self)), self.length - 1]

    def intents(self, i: int) -> list[NavigationIntent]:
        """Paths of aircraft ``i`` as :class:`hier_intent.model.NavigationIntent` objects."""
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        return [NavigationIntent(tuple(int(s) for s in self.states[r, :self.length[r]]), float(self.probability[r]))
                for r in range(a, b)]


def empty_path_set(N: int) -> PathSet:
    """A path set of N aircraft without paths."""
    z = np.zeros(0, np.int64)
    return PathSet(z, np.zeros((0, 1), np.int64), z.copy(), np.zeros(0), np.zeros(0), np.zeros(0),
                   np.zeros(0, np.int8), np.zeros(N + 1, np.int64), np.zeros(N, np.int64), np.zeros(N, np.int64),
                   np.zeros(N, bool), np.full(N, -1, np.int64))


def _assemble(N, paths, n_tested, n_added, informed, goal) -> PathSet:
    """Sort (aircraft, −probability) and pad the state lists into a PathSet (each part: aircraft,
    states, length, probability, first probability, distance, stop[, n_searched])."""
    if not paths:
        ps = empty_path_set(N)
        ps.n_tested, ps.n_added, ps.informed, ps.goal = n_tested, n_added, informed, goal
        return ps
    air = np.concatenate([p[0] for p in paths])
    searched = np.concatenate([p[7] for p in paths]) if all(len(p) > 7 for p in paths) else None
    L = max(p[1].shape[1] for p in paths)
    states = np.concatenate([np.pad(p[1], ((0, 0), (0, L - p[1].shape[1])), constant_values=-1) for p in paths])
    length, prob, first, dist, stop = (np.concatenate([p[k] for p in paths]) for k in range(2, 7))
    order = np.lexsort((-prob, air))
    air = air[order]
    offsets = np.searchsorted(air, np.arange(N + 1)).astype(np.int64)
    return PathSet(air, states[order], length[order], prob[order], first[order], dist[order],
                   stop[order].astype(np.int8), offsets, n_tested, n_added, informed, goal,
                   None if searched is None else searched[order])


def _backtrack(levels_state, levels_parent, level, rows, reverse: bool):
    """State sequences of the partial paths ``rows`` of level ``level`` (all of one level)."""
    n = len(rows)
    out = np.empty((n, level + 1), np.int64)
    r = rows
    for lv in range(level, -1, -1):
        col = lv if not reverse else level - lv
        out[:, col] = levels_state[lv][r]
        if lv:
            r = levels_parent[lv][r]
    return out


def _extensions(ma: ModelArrays, s, prob, g, p_min: float, tilt: ChainTilt | None = None, a=None):
    """One-step extensions of the partial paths ``g`` (alg. 5, eq. 5.31): P(n) π_sj ≥ p_min.

    Returns
    -------
    has_child : (len(s),) bool
    cand : (len(g), S)
        The extended probabilities.
    r, j : (k,) int64
        Row in ``g`` and next state of each kept extension.
    """
    has_child = np.zeros(len(s), bool)
    if not len(g):
        e = np.zeros(0, np.int64)
        return has_child, np.zeros((0, ma.P.shape[0])), e, e
    Pg = ma.P[s[g]] if tilt is None else tilt.rows(s[g], a[g])
    cand = prob[g, None] * Pg
    keep = (Pg > 0) & (cand >= p_min)
    r, j = np.nonzero(keep)
    has_child[g] = keep.any(axis=1)
    return has_child, cand, r, j


def uninformed_search(ma: ModelArrays, p_next, position, speed, params: SearchParams,
                      active=None, log_w=None) -> PathSet:
    """Alg. 5 for N aircraft.

    Parameters
    ----------
    ma : ModelArrays
    p_next : (N, S)
        P(s(1)) (eq. 5.17, refined by eq. 5.27 where it applies).
    position : (N, 3) m
        Current estimated positions (the pseudo-state s_0).
    speed : (N,) m/s
        V, assumed constant (eq. 5.34); must be > 0 where active.
    params : SearchParams
    active : (N,) bool, optional
        Aircraft to search (default all).
    log_w : (N, S) or ChainTilt, optional
        Context tilt of each aircraft's chain (module docstring, "Context"; default none).

    Returns
    -------
    PathSet
    """
    p_next = np.asarray(p_next, float)
    N, S = p_next.shape
    tilt = _chain_tilt(ma, log_w)
    pos = np.asarray(position, float)
    V = np.asarray(speed, float)
    act = np.ones(N, bool) if active is None else np.asarray(active, bool)
    p_min, t_max, max_depth = float(params.p_min), float(params.t_max), int(params.max_depth)
    if np.any(act & ~(V > 0)):
        raise ValueError("the path search needs a positive speed for every searched aircraft")
    n_tested = np.where(act, S, 0).astype(np.int64)  # the S first states (alg. 5 line 2)
    keep0 = act[:, None] & (p_next >= p_min) & (p_next > 0)
    a, s = np.nonzero(keep0)
    n_added = np.bincount(a, minlength=N).astype(np.int64)
    prob = p_next[a, s]
    d0 = ma.means[s] - pos[a]
    dist = np.sqrt(np.einsum("ij,ij->i", d0, d0))
    levels_state, levels_parent = [s], [np.full(len(s), -1, np.int64)]
    paths = []
    level = 0
    while len(s):
        term = ma.terminal[s]
        late = dist >= t_max * V[a]  # D / V ≥ t_max
        deep = np.full(len(s), level + 1 >= max_depth)
        grow = ~(term | late | deep)
        g = np.flatnonzero(grow)
        has_child, cand, r, j = _extensions(ma, s, prob, g, p_min, tilt, a)
        parent = g[r]
        n_tested += np.bincount(a[g], weights=ma.reach[s[g]].sum(axis=1), minlength=N).astype(np.int64)
        if not has_child.all():
            rows = np.flatnonzero(~has_child)
            reason = np.where(term[rows], StopReason.TERMINAL,
                              np.where(late[rows], StopReason.TIME,
                                       np.where(deep[rows], StopReason.DEPTH, StopReason.PROBABILITY)))
            st = _backtrack(levels_state, levels_parent, level, rows, reverse=False)
            paths.append((a[rows], st, np.full(len(rows), level + 1, np.int64), prob[rows],
                          p_next[a[rows], st[:, 0]], dist[rows], reason))
        if not len(j):
            break
        a_new = a[parent]
        n_added += np.bincount(a_new, minlength=N).astype(np.int64)
        prob = cand[r, j]
        dist = dist[parent] + ma.step[s[parent], j]
        s, a = j.astype(np.int64), a_new
        levels_state.append(s)
        levels_parent.append(parent)
        level += 1
    return _assemble(N, paths, n_tested, n_added, np.zeros(N, bool), np.full(N, -1, np.int64))


def goal_reach_probability(ma: ModelArrays, goals, max_depth: int = 64, log_w=None) -> np.ndarray:
    """Probability of reaching each goal along the paths alg. 6 can return.

    h_g(s) = Σ over the paths n = (s, …, g) of at most ``max_depth`` states, no two consecutive
    states equal and g only at the end, of Π π (eq. 5.1 without the first segment):
    h⁽¹⁾ = e_g, h⁽ᵐ⁾(s) = e_g(s) + [s ≠ g] Σ_{j ≠ s} π_sj h⁽ᵐ⁻¹⁾(j).

    Parameters
    ----------
    ma : ModelArrays
    goals : (G,) int
        Goal state indices.
    max_depth : int
    log_w : (G, S) or ChainTilt, optional
        Row g of the result is then that of the chain tilted by ``log_w[g]`` (one row per
        (aircraft, goal) pair; module docstring, "Context").

    Returns
    -------
    (G, S)
        h; P(reach g | x̂, m̂) = Σ_s p(s(1) = s) h_g(s).
    """
    goals = np.atleast_1d(np.asarray(goals, np.int64))
    S = ma.P.shape[0]
    tilt = _chain_tilt(ma, log_w)
    if tilt is None:
        return _reach_goal(ma.P * ~np.eye(S, dtype=bool), goals, max_depth)  # π_sj, j ≠ s
    out = np.empty((goals.shape[0], S))
    for rows in tilt.chunks(np.arange(goals.shape[0])):
        out[rows] = _reach_goal(tilt.dense(rows) * ~np.eye(S, dtype=bool), goals[rows], max_depth)
    return out


def _reach_goal(Pn, goals, max_depth: int) -> np.ndarray:
    """Iteration of :func:`goal_reach_probability`: ``Pn`` (S, S) shared or (G, S, S) one per goal row."""
    S = Pn.shape[-1]
    e = np.zeros((goals.shape[0], S))
    e[np.arange(goals.shape[0]), goals] = 1.0
    h = e.copy()
    live = np.ones(goals.shape[0], bool)  # each row stops at its own convergence: batch-independent
    for _ in range(int(max_depth) - 1):
        r = np.flatnonzero(live)
        if Pn.ndim == 2:
            h_new = e[r] + contract_bl("gj,sj->gs", h[r], Pn) * (1.0 - e[r])  # h(s) = Σ_j π_sj h(j), s ≠ g
        else:
            h_new = e[r] + contract_bl("gsj,gj->gs", Pn[r], h[r]) * (1.0 - e[r])
        live[r] = ~np.all(np.isclose(h_new, h[r], rtol=1e-13, atol=0.0), axis=1)
        h[r] = h_new
        if not live.any():
            break
    return h


def goal_best_probability(ma: ModelArrays, goals, max_depth: int = 64, log_w=None) -> np.ndarray:
    """Largest Π π of a path to each goal (the max-product counterpart of :func:`goal_reach_probability`).

    b_g(s) = max over the paths n = (s, …, g) of at most ``max_depth`` states (no two consecutive
    states equal, g only at the end) of Π π; b_g(g) = 1. Max-product iteration
    b⁽ᵐ⁾(s) = max(e_g(s), [s ≠ g] max_{j ≠ s} π_sj b⁽ᵐ⁻¹⁾(j)).

    ``log_w`` (G, S): row g for the chain tilted by ``log_w[g]``, as in :func:`goal_reach_probability`.

    Returns
    -------
    (G, S)
        b; max_s p(s(1) = s) b_g(s) bounds the probability of every path alg. 6 can return.
    """
    goals = np.atleast_1d(np.asarray(goals, np.int64))
    S = ma.P.shape[0]
    tilt = _chain_tilt(ma, log_w)
    if tilt is None:
        return _best_to_goal(ma.P * ~np.eye(S, dtype=bool), goals, max_depth)
    out = np.empty((goals.shape[0], S))
    for rows in tilt.chunks(np.arange(goals.shape[0])):
        out[rows] = _best_to_goal(tilt.dense(rows) * ~np.eye(S, dtype=bool), goals[rows], max_depth)
    return out


def _best_to_goal(Pn, goals, max_depth: int) -> np.ndarray:
    """Max-product iteration of :func:`goal_best_probability`: ``Pn`` (S, S) shared or (G, S, S) per goal row."""
    S = Pn.shape[-1]
    e = np.zeros((goals.shape[0], S))
    e[np.arange(goals.shape[0]), goals] = 1.0
    b = e.copy()
    Pn3 = Pn[None, :, :] if Pn.ndim == 2 else Pn
    for _ in range(int(max_depth) - 1):
        b_new = np.maximum(e, (Pn3 * b[:, None, :]).max(axis=2) * (1.0 - e))
        if np.array_equal(b_new, b):
            break
        b = b_new
    return b


def best_path_products(ma: ModelArrays, log_w=None) -> np.ndarray:
    """M[s, j] = the largest Π π over the paths s → … → j (M[j, j] = 1; max-product closure,
    Floyd–Warshall; no length limit, so an upper bound for every length-limited path).

    ``log_w`` (N, S) or ChainTilt: one closure per aircraft, of its tilted chain (module
    docstring, "Context").

    Returns
    -------
    (S, S), or (N, S, S) with ``log_w``
    """
    S = ma.P.shape[0]
    tilt = _chain_tilt(ma, log_w)
    if tilt is None:
        return _max_product_closure(ma.P * ~np.eye(S, dtype=bool))
    out = np.empty((tilt.log_w.shape[0], S, S))
    for rows in tilt.chunks(np.arange(tilt.log_w.shape[0])):
        out[rows] = _max_product_closure(tilt.dense(rows) * ~np.eye(S, dtype=bool))
    return out


def _max_product_closure(M) -> np.ndarray:
    """Floyd–Warshall max-product closure of (S, S) or stacked (n, S, S) one-step products (diagonal set to 1)."""
    M = np.array(M, float)
    S = M.shape[-1]
    M[..., np.arange(S), np.arange(S)] = 1.0
    for k in range(S):
        M = np.maximum(M, M[..., :, k, None] * M[..., None, k, :])
    return M


def _informed_once(ma, p_eff, pos, V, goal, p_min, t_max, max_depth, act, ub=None, tilt=None):
    """One backward pass of alg. 6 (see :func:`informed_search`); returns (paths, n_tested, n_added).

    ``ub`` (N, S): ub[i, j] ≥ the largest p(s_1) Π π of a prefix s_1 … j (default max_s p(s)) — a
    predecessor j is kept while ub[j] · π q ≥ p_min. ``tilt`` (ChainTilt): each aircraft's tilted π."""
    N, S = p_eff.shape
    p1max = p_eff.max(axis=1) if S else np.zeros(N)
    if ub is None:
        ub = np.broadcast_to(p1max[:, None], (N, S))
    a = np.flatnonzero(act)
    s = goal[a]
    q = np.ones(len(a))
    dint = np.zeros(len(a))
    n_tested = act.astype(np.int64)  # the goal itself
    n_added = act.astype(np.int64)
    levels_state, levels_parent = [s], [np.full(len(s), -1, np.int64)]
    PT = ma.P.T
    not_self = ~np.eye(S, dtype=bool)
    paths = []
    level = 0
    while len(s):
        full = p_eff[a, s] * q
        d0 = ma.means[s] - pos[a]
        D = np.sqrt(np.einsum("ij,ij->i", d0, d0)) + dint
        emit = (full >= p_min) & (full > 0)
        if emit.any():
            rows = np.flatnonzero(emit)
            st = _backtrack(levels_state, levels_parent, level, rows, reverse=True)
            paths.append((a[rows], st, np.full(len(rows), level + 1, np.int64), full[rows], p_eff[a[rows], s[rows]],
                          D[rows], np.full(len(rows), StopReason.GOAL)))
        grow = (D < t_max * V[a]) & (level + 1 < max_depth)
        g = np.flatnonzero(grow)
        if not len(g):
            break
        col = PT[s[g]] if tilt is None else tilt.columns(s[g], a[g])
        pred = col * not_self[s[g]]  # π_{j s}, j ≠ s
        pred = pred * (np.arange(S)[None, :] != goal[a[g], None])  # the goal only at the end
        cand = q[g, None] * pred
        n_tested += np.bincount(a[g], weights=(pred > 0).sum(axis=1), minlength=N).astype(np.int64)
        keep = (pred > 0) & (ub[a[g]] * cand >= p_min)
        r, j = np.nonzero(keep)
        if not len(j):
            break
        parent = g[r]
        a_new = a[parent]
        n_added += np.bincount(a_new, minlength=N).astype(np.int64)
        q = cand[r, j]
        dint = dint[parent] + ma.step[j, s[parent]]
        s, a = j.astype(np.int64), a_new
        levels_state.append(s)
        levels_parent.append(parent)
        level += 1
    return paths, n_tested, n_added


def informed_search(ma: ModelArrays, p_next, position, speed, goal, params: SearchParams,
                    active=None, log_w=None) -> PathSet:
    """Alg. 6 (known goal) for N aircraft; aircraft without a goal (−1) get no paths.

    With ``params.condition_on_goal`` the probabilities are those given the goal,
    P(n | g) = p(s_1) Π π / Z, Z = Σ_s p(s(1) = s) h_g(s) (:func:`goal_reach_probability`): the
    goal is known, so only paths reaching it are candidates, and their probabilities sum to ≤ 1
    over every returned path (at most 1 / p_min paths in all, eq. 5.32's bound). An aircraft
    whose pass returns no path is searched again with p_min × ``params.informed_retry`` (costs
    add up); levels above the best path probability max_s p(s) b_g(s)
    (:func:`goal_best_probability`, the time limit ignored) are passed over, since they cannot
    return a path.

    Parameters
    ----------
    ma : ModelArrays
    p_next : (N, S)
        P(s(1)).
    position : (N, 3) m
    speed : (N,) m/s
    goal : (N,) int
        Goal state per aircraft (−1: none).
    params : SearchParams
        ``informed_p_min``, ``informed_t_max``, ``max_depth``, ``condition_on_goal`` and
        ``informed_retry`` are used.
    active : (N,) bool, optional
    log_w : (N, S) or ChainTilt, optional
        Context tilt of each aircraft's chain (module docstring, "Context"): the predecessors,
        the goal-reach normaliser Z and the bounds are those of the aircraft's P_x.

    Returns
    -------
    PathSet
        ``informed`` is True for aircraft with a goal; every path ends at the aircraft's goal
        (which appears only there); ``probability`` is P(n | g) with ``condition_on_goal``.
    """
    p_next = np.asarray(p_next, float)
    N, S = p_next.shape
    pos = np.asarray(position, float)
    V = np.asarray(speed, float)
    goal = np.asarray(goal, np.int64)
    act = (np.ones(N, bool) if active is None else np.asarray(active, bool)) & (goal >= 0)
    if np.any(goal >= S):
        raise ValueError(f"goal state index outside 0..{S - 1}")
    if np.any(act & ~(V > 0)):
        raise ValueError("the path search needs a positive speed for every searched aircraft")
    p_min, t_max, max_depth = float(params.informed_p_min), float(params.informed_t_max), int(params.max_depth)
    tilt = _chain_tilt(ma, log_w)
    p_eff, best, ub = _goal_bounds(ma, p_next, goal, act, params.condition_on_goal, max_depth, tilt)
    # p_min ladder; a level above the best path probability (time ignored) cannot return a path, so it
    # is not searched (the result is that of the plain ladder, only cheaper)
    levels = [p_min] + [p_min * float(f) for f in params.informed_retry]
    paths, n_tested, n_added = [], np.zeros(N, np.int64), np.zeros(N, np.int64)
    found = np.zeros(N, bool)
    for lv in levels:
        run = act & ~found & (best >= lv * (1.0 - 1e-12)) & (best > 0)
        if not run.any():
            continue
        more, t2, a2 = _informed_once(ma, p_eff, pos, V, goal, lv, t_max, max_depth, run, ub, tilt)
        paths += more
        n_tested += t2
        n_added += a2
        for pp in more:
            found[pp[0]] = True
    act_in = (np.ones(N, bool) if active is None else np.asarray(active, bool)) & (goal >= 0)
    n_tested += act_in & (n_tested == 0)  # no level searched (no path can reach p_min): the goal was tested
    ps = _assemble(N, paths, n_tested, n_added, act_in.copy(), np.where(act_in, goal, -1))
    if params.condition_on_goal and len(ps):
        ps.first_probability = p_next[ps.aircraft, ps.states[:, 0]]  # p(s_1 | x̂, m̂), unconditioned
    return ps


def _goal_bounds(ma: ModelArrays, p_next, goal, act, condition_on_goal: bool, max_depth: int, tilt=None):
    """The probabilities and bounds of :func:`informed_search`.

    Returns
    -------
    p_eff : (N, S)
        p(s(1)), divided by Z = Σ_s p(s(1) = s) h_g(s) with ``condition_on_goal``.
    best : (N,)
        The best path probability max_s p_eff(s) b_g(s) (:func:`goal_best_probability`; 0 inactive).
    ub : (N, S)
        Bound of the growth test, ub[i, j] = max_s p_eff(s) M[s, j] (:func:`best_path_products`).

    With ``tilt`` (ChainTilt) h, b and M are those of each active aircraft's tilted chain.
    """
    if tilt is not None:
        return _tilted_goal_bounds(ma, p_next, goal, act, condition_on_goal, max_depth, tilt)
    N = p_next.shape[0]
    p_eff = p_next
    best = np.zeros(N)
    if act.any():
        ug, inv = np.unique(goal[act], return_inverse=True)
        if condition_on_goal:
            h = goal_reach_probability(ma, ug, max_depth)
            Z = np.zeros(N)
            Z[act] = np.einsum("ij,ij->i", p_next[act], h[inv])
            p_eff = np.divide(p_next, Z[:, None], out=np.zeros_like(p_next), where=Z[:, None] > 0)
        best[act] = (p_eff[act] * goal_best_probability(ma, ug, max_depth)[inv]).max(axis=1)
    # bound of the growth test: ub[i, j] = max_s p(s) M[s, j] ≤ max_s p(s) (same paths, fewer states grown)
    M = best_path_products(ma)
    ub = np.zeros_like(p_eff)
    if act.any():
        ub[act] = (p_eff[act][:, :, None] * M[None, :, :]).max(axis=1)
    return p_eff, best, ub


def _tilted_goal_bounds(ma: ModelArrays, p_next, goal, act, condition_on_goal: bool, max_depth: int,
                        tilt: ChainTilt):
    """:func:`_goal_bounds` with one tilted chain per active aircraft (vectorised over them)."""
    N = p_next.shape[0]
    p_eff = p_next
    best = np.zeros(N)
    ub = np.zeros_like(p_next)
    a = np.flatnonzero(act)
    if not len(a):
        return p_eff, best, ub
    w = tilt.log_w[a]
    if condition_on_goal:
        h = goal_reach_probability(ma, goal[a], max_depth, w)
        Z = np.zeros(N)
        Z[a] = np.einsum("ij,ij->i", p_next[a], h)
        p_eff = np.divide(p_next, Z[:, None], out=np.zeros_like(p_next), where=Z[:, None] > 0)
    best[a] = (p_eff[a] * goal_best_probability(ma, goal[a], max_depth, w)).max(axis=1)
    M = best_path_products(ma, w)
    ub[a] = (p_eff[a][:, :, None] * M).max(axis=1)
    return p_eff, best, ub


def continuation_successors(ma: ModelArrays, rule: str = "expected") -> np.ndarray:
    """The successor :func:`continue_paths` appends after each state.

    ``"most_likely"``: j* = argmax_{j ≠ s} π_sj (the MAP next state). ``"expected"``: among the
    successors (π_sj > 0, j ≠ s), the one nearest to all of them in the π-weighted squared
    distance, j* = argmin_j Σ_{k ≠ s} π_sk |μ_k − μ_j|² — the Bayes choice of one next state under
    the squared position error the prediction is scored with (the MAP choice minimises the 0–1
    loss instead).

    Returns
    -------
    (S,) int64
        j* per state (a state without other successors gets its argmax, irrelevant: absorbing).
    """
    S = ma.P.shape[0]
    Pn = ma.P * ~np.eye(S, dtype=bool)
    cost = continuation_costs(ma, rule)
    return np.where(np.isfinite(cost).any(axis=1), np.argmin(cost, axis=1), np.argmax(Pn, axis=1))


def continuation_costs(ma: ModelArrays, rule: str = "expected") -> np.ndarray:
    """Cost of each successor for :func:`continuation_successors` (the successor is its argmin).

    Returns
    -------
    (S, S)
        cost[s, j], inf where j is no successor of s (π_sj = 0 or j = s): ``"expected"``
        Σ_{k ≠ s} π_sk |μ_k − μ_j|² (m²); ``"most_likely"`` −π_sj.
    """
    S = ma.P.shape[0]
    Pn = ma.P * ~np.eye(S, dtype=bool)
    if rule == "most_likely":
        return np.where(Pn > 0, -Pn, np.inf)
    if rule != "expected":
        raise ValueError(f"continuation rule must be 'expected' or 'most_likely', got {rule!r}")
    D2 = np.sum((ma.means[:, None, :] - ma.means[None, :, :]) ** 2, axis=-1)
    return np.where(Pn > 0, Pn @ D2, np.inf)  # cost[s, j] = Σ_k π_sk |μ_k − μ_j|²


def continue_paths(ma: ModelArrays, paths: PathSet, speed, t_max: float, max_depth: int = 64,
                   rule: str = "expected", stop_at_goal: bool = True, revisit: bool = True,
                   log_w=None) -> PathSet:
    """Continue each path along the navigation chain to t_max.

    From the last state s of a path, append j* (:func:`continuation_successors`, ``rule``) while
    D / V < t_max (eq. 5.33, the same rule that ends alg. 5), the path has fewer than
    ``max_depth`` states and s is not *absorbing*: π_ss ≥ max_{j ≠ s} π_sj (the chain most likely
    stays — a full stop, an exit — or s has no other successor). P(n), ``first_probability`` and
    ``stop`` stay those of the searched path (the continuation is a point estimate of its
    completion, not a new candidate); ``distance_m`` becomes D of the continued path;
    ``n_searched`` keeps the searched length. With ``revisit=False`` j* is the rule's best
    successor (:func:`continuation_costs`) among the states not yet on the path, and the
    continuation stops when every successor is on it.

    Parameters
    ----------
    ma : ModelArrays
    paths : PathSet
    speed : (N,) m/s
    t_max : float, s
    max_depth : int
    rule : {"expected", "most_likely"}
    stop_at_goal : bool
        :class:`SearchParams` ``stop_at_goal``.
    revisit : bool
        :class:`SearchParams` ``continuation_revisit``.
    log_w : (N, S) or ChainTilt, optional
        Context tilt (module docstring, "Context"): the successor rule and the absorbing test use
        the row of P_x of the path's aircraft.

    Returns
    -------
    PathSet
        A new path set (the input is not modified).
    """
    n = len(paths)
    if n == 0:
        return paths
    if log_w is not None:
        return _continue_tilted(ma, paths, speed, t_max, max_depth, rule, stop_at_goal, revisit,
                                _chain_tilt(ma, log_w))
    S = ma.P.shape[0]
    Pn = ma.P * ~np.eye(S, dtype=bool)
    succ = continuation_successors(ma, rule)
    p_succ = Pn.max(axis=1)
    absorbing = (np.diag(ma.P) >= p_succ) | (p_succ <= 0)
    V = np.asarray(speed, float)[paths.aircraft]
    length = paths.length.copy()
    last = paths.last_state()
    dist = paths.distance_m.copy()
    extra = []
    go = ~absorbing[last] & (dist < t_max * V) & (length < max_depth)
    if stop_at_goal:  # an informed path ends at its goal: the destination (thesis g(k)) is reached
        go &= ~(paths.informed[paths.aircraft] & (last == paths.goal[paths.aircraft]))
    live = np.flatnonzero(go)
    if revisit:
        cost = visited = None
    else:  # the rule's successor among the states not yet on the path
        cost = continuation_costs(ma, rule)
        visited = np.zeros((n, S), bool)
        for c in range(paths.states.shape[1]):
            ok = paths.states[:, c] >= 0
            visited[np.flatnonzero(ok), paths.states[ok, c]] = True
    while len(live):
        if cost is None:
            nxt = succ[last[live]]
        else:
            live, nxt = _unvisited_successor(cost, visited, last, live)
            if not len(live):
                break
        dist[live] += ma.step[last[live], nxt]
        extra.append((live, nxt))
        last[live] = nxt
        length[live] += 1
        live = live[~absorbing[nxt] & (dist[live] < t_max * V[live]) & (length[live] < max_depth)]
    states = _appended_states(paths, length, extra)
    return PathSet(paths.aircraft, states, length, paths.probability, paths.first_probability, dist, paths.stop,
                   paths.offsets, paths.n_tested, paths.n_added, paths.informed, paths.goal, paths.n_searched.copy())


def _successor_table(ma: ModelArrays, tilt: ChainTilt, air):
    """Absorbing flags and argmax successors (n_u, S) of the aircraft ``unique(air)`` under their
    tilted chains (element-wise on the dense P_x: no matrix product), with the row of each
    aircraft; None when the dense arrays would exceed :attr:`ChainTilt.CHUNK` entries."""
    ua = np.unique(air)
    S = ma.P.shape[0]
    if len(ua) * S * S > ChainTilt.CHUNK:
        return None
    Pn = tilt.dense(ua)
    stay = Pn[:, np.arange(S), np.arange(S)].copy()
    Pn[:, np.arange(S), np.arange(S)] = 0.0  # π_sj, j ≠ s
    p_succ = Pn.max(axis=2, initial=0.0)
    row = np.zeros(int(air.max(initial=0)) + 1, np.int64)
    row[ua] = np.arange(len(ua))
    return {"absorbing": (stay >= p_succ) | (p_succ <= 0), "argmax": np.argmax(Pn, axis=2), "row": row}


def _tilted_successor(ma: ModelArrays, D2, rule: str, tilt: ChainTilt, last, air, visited=None, table=None,
                      successor: bool = True):
    """Per path: is ``last`` absorbing under its aircraft's P_x, and (``successor``) the rule's
    successor (:func:`continuation_costs` on the tilted row; among the unvisited states when
    ``visited`` (k, S) is given, −1 where none is left). ``table``: :func:`_successor_table`."""
    k = len(last)
    if table is not None:
        r = table["row"][air]
        absorbing = table["absorbing"][r, last]
        if not successor:
            return absorbing, None
        amax = table["argmax"][r, last]
    Px = tilt.rows(last, air)
    stay = Px[np.arange(k), last]
    Px[np.arange(k), last] = 0.0  # π_sj, j ≠ s
    if table is None:
        p_succ = Px.max(axis=1, initial=0.0)
        absorbing = (stay >= p_succ) | (p_succ <= 0)
        amax = np.argmax(Px, axis=1)
    cost = np.where(Px > 0, -Px if rule == "most_likely" else Px @ D2, np.inf)
    if visited is not None:
        cost = np.where(visited, np.inf, cost)
    fin = np.isfinite(cost).any(axis=1)
    nxt = np.where(fin, np.argmin(cost, axis=1), amax if visited is None else -1)
    return absorbing, nxt


def _continue_tilted(ma: ModelArrays, paths: PathSet, speed, t_max, max_depth, rule, stop_at_goal, revisit,
                     tilt: ChainTilt) -> PathSet:
    """:func:`continue_paths` with each path's aircraft's tilted chain (the same steps, row by row)."""
    if rule not in ("expected", "most_likely"):
        raise ValueError(f"continuation rule must be 'expected' or 'most_likely', got {rule!r}")
    n, S = len(paths), ma.P.shape[0]
    D2 = np.sum((ma.means[:, None, :] - ma.means[None, :, :]) ** 2, axis=-1) if rule == "expected" else None
    air = paths.aircraft
    V = np.asarray(speed, float)[air]
    length = paths.length.copy()
    last = paths.last_state()
    dist = paths.distance_m.copy()
    visited = None
    if not revisit:
        visited = np.zeros((n, S), bool)
        for c in range(paths.states.shape[1]):
            ok = paths.states[:, c] >= 0
            visited[np.flatnonzero(ok), paths.states[ok, c]] = True
    table = _successor_table(ma, tilt, air)
    absorbing = _tilted_successor(ma, D2, rule, tilt, last, air, table=table, successor=False)[0]
    go = ~absorbing & (dist < t_max * V) & (length < max_depth)
    if stop_at_goal:
        go &= ~(paths.informed[air] & (last == paths.goal[air]))
    live = np.flatnonzero(go)
    extra = []
    while len(live):
        _, nxt = _tilted_successor(ma, D2, rule, tilt, last[live], air[live],
                                   None if visited is None else visited[live], table)
        live, nxt = live[nxt >= 0], nxt[nxt >= 0]
        if not len(live):
            break
        if visited is not None:
            visited[live, nxt] = True
        dist[live] += ma.step[last[live], nxt]
        extra.append((live, nxt))
        last[live] = nxt
        length[live] += 1
        ab_next = _tilted_successor(ma, D2, rule, tilt, nxt, air[live], table=table, successor=False)[0]
        live = live[~ab_next & (dist[live] < t_max * V[live]) & (length[live] < max_depth)]
    states = _appended_states(paths, length, extra)
    return PathSet(paths.aircraft, states, length, paths.probability, paths.first_probability, dist, paths.stop,
                   paths.offsets, paths.n_tested, paths.n_added, paths.informed, paths.goal, paths.n_searched.copy())


def _unvisited_successor(cost, visited, last, live):
    """:func:`continue_paths` without revisits: the rows of ``live`` with an unvisited successor
    left, and the cheapest such successor of each (marked visited)."""
    cl = np.where(visited[live], np.inf, cost[last[live]])
    fin = np.isfinite(cl).any(axis=1)  # some unvisited successor left
    live = live[fin]
    nxt = np.argmin(cl[fin], axis=1)
    visited[live, nxt] = True
    return live, nxt


def _appended_states(paths: PathSet, length, extra) -> np.ndarray:
    """(n, max length) state lists of the continued paths: the searched states, then the
    successors ``extra`` = [(rows, next state)] appended step by step (−1 padding)."""
    states = np.full((len(paths), int(length.max())), -1, np.int64)
    states[:, :paths.states.shape[1]] = paths.states
    pos = paths.length.copy()
    for rows, nxt in extra:
        states[rows, pos[rows]] = nxt
        pos[rows] += 1
    return states


def concat_path_sets(a: PathSet, b: PathSet) -> PathSet:
    """Merge two path sets of the same N aircraft (costs add; ``informed`` and ``goal`` from ``a``
    where ``a`` has paths for the aircraft, else from ``b``)."""
    N = a.n_aircraft
    parts = []
    for ps in (a, b):
        if len(ps):
            parts.append((ps.aircraft, ps.states, ps.length, ps.probability, ps.first_probability, ps.distance_m,
                          ps.stop))
    has_a = a.n_paths > 0
    return _assemble(N, parts, a.n_tested + b.n_tested, a.n_added + b.n_added,
                     np.where(has_a, a.informed, b.informed), np.where(a.goal >= 0, a.goal, b.goal))


def search_paths(ma: ModelArrays, p_next, position, speed, params: SearchParams, active=None,
                 goal=None, log_w=None) -> PathSet:
    """Informed search where a goal is known, uninformed elsewhere and as the fallback.

    Parameters
    ----------
    ma, p_next, position, speed, params, active
        As :func:`uninformed_search`.
    goal : (N,) int, optional
        Goal state per aircraft, −1 for none (default none).
    log_w : (N, S), optional
        Context tilt of each aircraft's chain (module docstring, "Context"), used by both
        searches and the continuation; default none (the context-free search).

    Returns
    -------
    PathSet
        ``informed[i]`` is True when aircraft i's paths come from alg. 6; an aircraft whose
        informed search found no path is searched by alg. 5 (its costs include both searches,
        ``goal`` keeps the requested goal). With ``params.continue_chain`` every path is then
        continued along the chain (:func:`continue_paths`) to t_max.
    """
    if log_w is not None and not isinstance(log_w, ChainTilt):
        w = np.asarray(log_w, float)
        tilted = np.any(w != 0, axis=1) if w.ndim == 2 else None
        if tilted is not None and not tilted.any():
            log_w = None  # every tilt is zero: the context-free search exactly
        elif tilted is not None and not tilted.all():
            return _search_split(ma, p_next, position, speed, params, active, goal, w, tilted)
    tilt = _chain_tilt(ma, log_w)
    out = _search(ma, p_next, position, speed, params, active, goal, tilt)
    if params.continue_chain:
        out = continue_paths(ma, out, speed, params.t_max, params.max_depth, params.continuation,
                             stop_at_goal=params.stop_at_goal, revisit=params.continuation_revisit, log_w=tilt)
    return out


def _search_split(ma, p_next, position, speed, params, active, goal, w, tilted) -> PathSet:
    """:func:`search_paths` with the aircraft of zero tilt searched on the context-free chain and
    the others on their tilted chains, so that an aircraft's paths never depend on whether
    aircraft with a context share its batch (a zero tilt is then bit-identical to no prior)."""
    N = np.shape(p_next)[0]
    act = np.ones(N, bool) if active is None else np.asarray(active, bool)
    plain = search_paths(ma, p_next, position, speed, params, act & ~tilted, goal, None)
    tilt = search_paths(ma, p_next, position, speed, params, act & tilted, goal, ChainTilt(ma.P, w))
    return select_path_sets(plain, tilt, tilted)


def select_path_sets(a: PathSet, b: PathSet, from_b) -> PathSet:
    """One path set of N aircraft from two: aircraft i's paths and costs from ``b`` where
    ``from_b[i]``, else from ``a`` (paths keep their order; ``n_searched`` is kept)."""
    from_b = np.asarray(from_b, bool)
    parts = []
    for ps, keep in ((a, ~from_b[a.aircraft]), (b, from_b[b.aircraft])):
        if keep.any():
            parts.append((ps.aircraft[keep], ps.states[keep], ps.length[keep], ps.probability[keep],
                          ps.first_probability[keep], ps.distance_m[keep], ps.stop[keep], ps.n_searched[keep]))
    n_tested, n_added, informed, goal = (np.where(from_b, getattr(b, k), getattr(a, k))
                                         for k in ("n_tested", "n_added", "informed", "goal"))
    return _assemble(a.n_aircraft, parts, n_tested, n_added, informed, goal)


def _search(ma, p_next, position, speed, params, active, goal, tilt=None):
    p_next = np.asarray(p_next, float)
    N = p_next.shape[0]
    act = np.ones(N, bool) if active is None else np.asarray(active, bool)
    if goal is None:
        return uninformed_search(ma, p_next, position, speed, params, act, tilt)
    goal = np.asarray(goal, np.int64)
    has_goal = act & (goal >= 0)
    if not has_goal.any():
        return uninformed_search(ma, p_next, position, speed, params, act, tilt)
    inf = informed_search(ma, p_next, position, speed, goal, params, has_goal, tilt)
    found = inf.n_paths > 0
    inf.informed = has_goal & found
    rest = act & ~(has_goal & found)
    if not rest.any():
        return inf
    uni = uninformed_search(ma, p_next, position, speed, params, rest, tilt)
    out = concat_path_sets(inf, uni)
    out.informed = has_goal & found
    out.goal = np.where(has_goal, goal, -1)
    return out
