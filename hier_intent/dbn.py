"""The hierarchical intent DBN as one explicit Pyro generative model (THESIS.md §1, §2, §5, §6).

Discrete layers (advance once per mode-change-point (MCP) event t = 0 … T−1, not per report)::

    b_t ∈ {complying, non-complying}   sticky chain, β[i, j] = p(b_{t+1} = j | b_t = i)
    n_t ∈ {0 … S−1} ∪ {none}           navigation state (THESIS.md §5), "none" iff b_t = NC
    g_t ∈ {goal_0 … goal_{G−1}, none}  goal: the first goal state the nav chain reaches from n_t
    y_t = (kind_t, position_t)         the MCP (or goal event) of event t

Product state z = (b, n), flattened to K = S + 1 values: z = s < S is (complying, s),
z = S is non-complying. Transitions, ``A[i, j] = p(z_{t+1} = j | z_t = i)``:

* complying → complying: β_CC · Π[n, n'] (``nav_transition``, the learned HMM, THESIS.md §5);
* complying → non-complying: β_CN;
* non-complying → complying: β_NC · ``nav_reentry`` [choose]: a pilot who returns to the
  procedures re-enters the navigation model afresh (default uniform over the S states: mid-flight
  the pattern can be re-joined anywhere; the flight's first event uses ``nav_start`` = π0);
* non-complying → non-complying: β_NN.

Initial: p(z_0 = s) = p_C · nav_start[s], p(z_0 = NC) = p_N.

Emissions (the continuous layer enters through the estimator's MCP estimate ŷ_t with its
covariance P_t, THESIS.md §6 "navigation state matching" made probabilistic):

* complying, n = s: kind_t = kind(s) with probability 1 (an MCP of another kind is impossible
  from s), position ~ N(μ_s, Σ_s + P_t) (Σ_s = diag(σ_h², σ_h², σ_v²), the state's covariance);
* non-complying: kind_t ~ ``noncomplying_kind_prob`` [choose, uniform over the 4 kinds],
  position uniform over the airspace cylinder (radius R, ceiling H above the field):
  log p = −log(π R² H) (``noncomplying_log_density``, 1/m³), evaluated as that constant for any
  position (an MCP just outside the cylinder is not made impossible).

Goal: with the goal rows of Π made absorbing, h[s, g] = p(the chain started at s reaches goal g
before any other goal), solved from the absorbing-chain linear system (I − Q) h_T = R (never
simulated); h[g, g] = 1 for a goal state (the goal just reached). p(g_t | z_t) = h[n_t] for
complying; non-complying, and complying mass on states from which no goal is reachable, go to
"none". The learned Π is *not* absorbing at goals (touch-and-go: the flight continues after a
threshold), so the dynamics use Π itself; g_t is "the goal the current leg ends at".

The full model (``full=True`` / :func:`sample_flights`) adds, per flight (THESIS.md §1, §2):

* waypoints w_t ~ N(μ_{n_t}, Σ_{n_t}) (the realised TCPs; a complying leg ends at its first goal);
* maneuver modes m = (m_h, m_v) per report: the thesis's intent trajectory (thesis §5.4): from each
  waypoint turn at standard rate (3 °/s, CT) toward the next waypoint, then fly straight (CV);
  constant vertical speed from waypoint to waypoint (CD, CH when level). Non-complying segments
  draw the modes from :class:`ModeTransitionModel` per report, with a turn rate or vertical
  speed drawn at each mode entry;
* state x = (ξ, ξ̇, η, η̇, z, ż) with mode-dependent linear-Gaussian dynamics: CV constant
  velocity, CT rotation of the velocity at the commanded rate ω (linear given ω), vertical
  constant rate (ż set to the commanded rate at the mode entry), white acceleration noise;
* ADS-B observations y by the error model of :mod:`hier_intent.measurement` (Gauss–Markov
  position/velocity errors, Laplace altitude bias, 25 ft quantisation; THESIS.md §2, table 3.1).

Randomness: :func:`sample_flights` takes a ``numpy.random.Generator``; it draws one 63-bit seed
from it and runs the Pyro model inside ``torch.random.fork_rng`` seeded with it, so torch's
global generator is restored afterwards (no global side effect).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .model import ADSBErrorModel, Behavior, ModeTransitionModel, TCPKind, check_transition_matrix
from .units import DEG, FPM, KT

__all__ = [
    "BEHAVIORS",
    "KIND_CODES",
    "KIND_NAMES",
    "DBNParameters",
    "kind_codes",
    "absorption_probabilities",
    "mcp_log_likelihood",
    "product_log_likelihood",
    "dbn_model",
    "sample_events",
]

#: Behaviour values by index of the first axis of every behaviour array.
BEHAVIORS = (Behavior.COMPLYING.value, Behavior.NON_COMPLYING.value)
#: Integer codes of the MCP / navigation-state kinds (the same as ``inference.matching.KIND_CODES``).
KIND_CODES = {TCPKind.TURN_START: 0, TCPKind.CLIMB_DESCENT_START: 1, TCPKind.CLIMB_DESCENT_END: 2,
              TCPKind.GOAL: 3}
#: Kind by code.
KIND_NAMES = tuple(k for k, _ in sorted(KIND_CODES.items(), key=lambda kv: kv[1]))
_N_KINDS = len(KIND_CODES)


def kind_codes(kinds) -> np.ndarray:
    """Integer kind codes (:data:`KIND_CODES`) of TCPKind members, their string values or codes.

    Raises
    ------
    ValueError
        On an unknown kind (e.g. CT→CV, which is not a navigation state).
    """
    arr = np.asarray(kinds, dtype=object).ravel()
    out = np.empty(arr.size, dtype=np.int64)
    by_value = {k.value: c for k, c in KIND_CODES.items()}
    for i, k in enumerate(arr):
        if isinstance(k, TCPKind):
            out[i] = KIND_CODES[k]
        elif isinstance(k, str) and k in by_value:
            out[i] = by_value[k]
        elif isinstance(k, (int, np.integer)) and not isinstance(k, bool) and 0 <= int(k) < _N_KINDS:
            out[i] = int(k)
        else:
            raise ValueError(f"unknown MCP kind {k!r}; expected one of {list(by_value)} or codes 0..3")
    return out.reshape(np.shape(kinds))


def absorption_probabilities(P, goal_index) -> np.ndarray:
    """First-passage goal probabilities h[s, g] of a chain whose goal rows are made absorbing.

    h[s, g] = p(the chain started in s reaches goal g before any other goal). Goal rows:
    h[g, :] = e_g. For the transient states T that reach a goal, (I − Q) h_T = R with
    Q = P[T, T], R = P[T, goals] (the fundamental-matrix system of an absorbing chain); states
    from which no goal is reachable get h = 0 (their "none" mass is 1 − Σ_g h).

    Parameters
    ----------
    P : (S, S) array, P[i, j] = p(next = j | now = i)
    goal_index : (G,) int

    Returns
    -------
    ndarray, shape (S, G)
    """
    P = np.asarray(P, dtype=float)
    S = P.shape[0]
    goals = np.asarray(goal_index, dtype=np.int64)
    h = np.zeros((S, goals.size))
    h[goals, np.arange(goals.size)] = 1.0
    is_goal = np.zeros(S, bool)
    is_goal[goals] = True
    # states that reach a goal: backward reachability over P > 0, without passing through a goal
    reach = is_goal.copy()
    adj = (P > 0) & ~is_goal[:, None]  # a goal is absorbing: no edges out of it
    while True:
        new = reach | (adj & reach[None, :]).any(axis=1)
        if np.array_equal(new, reach):
            break
        reach = new
    tr = np.flatnonzero(reach & ~is_goal)
    if tr.size:
        Q = P[np.ix_(tr, tr)]
        R = P[np.ix_(tr, goals)]
        h[tr] = np.linalg.solve(np.eye(tr.size) - Q, R)  # I − Q is non-singular on these states
    return h


def _stochastic_vector(v, n, name) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v < 0) or not np.isclose(v.sum(), 1.0, atol=1e-8):
        raise ValueError(f"{name} must be a probability vector (non-negative, sums to 1)")
    return v


@dataclass(frozen=True, eq=False)
class DBNParameters:
    """Parameters of the discrete layers of the DBN (module docstring; THESIS.md §1, §5).

    Attributes
    ----------
    behavior_prior : (2,)
        p(b_0) over :data:`BEHAVIORS`.
    behavior_transition : (2, 2)
        β[i, j] = p(b_{t+1} = j | b_t = i) per MCP event (sticky).
    nav_start : (S,)
        π0, p(n_0 | complying) (the navigation model's ``initial``).
    nav_transition : (S, S)
        Π[i, j] = p(n_{t+1} = j | n_t = i), dense, rows sum to 1 (the learned transitions, goal
        rows included: the flight continues after a goal). Goal probabilities treat the goal rows as
        absorbing (:attr:`goal_absorption`).
    nav_mean : (S, 3) m
        ENU state means μ_s.
    nav_cov : (S, 3, 3) m²
        State covariances Σ_s (symmetric positive definite).
    nav_kind : (S,) int
        :data:`KIND_CODES` of each state.
    goal_index : (G,) int
        Indices of the goal states.
    noncomplying_log_density : float, log(1/m³)
        log p(MCP position | non-complying) = −log(π R² H).
    noncomplying_kind_prob : (4,)
        p(MCP kind | non-complying) over :data:`KIND_CODES` [choose: uniform].
    nav_reentry : (S,) or None
        p(n' | non-complying → complying); None → uniform over the S states.
    state_names : tuple of str
    airport : str
        Airport name ("" if unknown).
    airspace_radius_m, airspace_ceiling_m : float, m
        The cylinder behind ``noncomplying_log_density`` (NaN if given directly).

    Raises
    ------
    ValueError
        Inconsistent shapes, non-stochastic matrices, non-PD covariances, bad indices.
    """

    behavior_prior: np.ndarray
    behavior_transition: np.ndarray
    nav_start: np.ndarray
    nav_transition: np.ndarray
    nav_mean: np.ndarray
    nav_cov: np.ndarray
    nav_kind: np.ndarray
    goal_index: np.ndarray
    noncomplying_log_density: float
    noncomplying_kind_prob: np.ndarray = field(default_factory=lambda: np.full(_N_KINDS, 1.0 / _N_KINDS))
    nav_reentry: np.ndarray | None = None
    state_names: tuple = ()
    airport: str = ""
    airspace_radius_m: float = float("nan")
    airspace_ceiling_m: float = float("nan")

    def __post_init__(self):
        P = check_transition_matrix(self.nav_transition, "nav_transition")
        S = P.shape[0]
        if S == 0:
            raise ValueError("the DBN needs at least one navigation state")
        B = check_transition_matrix(self.behavior_transition, "behavior_transition")
        if B.shape != (2, 2):
            raise ValueError(f"behavior_transition must be (2, 2), got {B.shape}")
        bp = _stochastic_vector(self.behavior_prior, 2, "behavior_prior")
        start = _stochastic_vector(self.nav_start, S, "nav_start")
        re = np.full(S, 1.0 / S) if self.nav_reentry is None else _stochastic_vector(self.nav_reentry, S, "nav_reentry")
        kp = _stochastic_vector(self.noncomplying_kind_prob, _N_KINDS, "noncomplying_kind_prob")
        mean = np.asarray(self.nav_mean, dtype=float)
        if mean.shape != (S, 3) or not np.all(np.isfinite(mean)):
            raise ValueError(f"nav_mean must be a finite ({S}, 3) array, got shape {mean.shape}")
        cov = np.asarray(self.nav_cov, dtype=float)
        if cov.shape != (S, 3, 3) or not np.all(np.isfinite(cov)):
            raise ValueError(f"nav_cov must be a finite ({S}, 3, 3) array, got shape {cov.shape}")
        if not np.allclose(cov, np.swapaxes(cov, 1, 2)):
            raise ValueError("nav_cov must be symmetric")
        if np.any(np.linalg.eigvalsh(cov)[:, 0] <= 0):
            raise ValueError("nav_cov must be positive definite")
        kind = np.asarray(self.nav_kind)
        if kind.shape != (S,) or not np.issubdtype(kind.dtype, np.integer) or kind.min() < 0 or kind.max() >= _N_KINDS:
            raise ValueError(f"nav_kind must be ({S},) integer codes in 0..{_N_KINDS - 1}")
        goals = np.asarray(self.goal_index)
        if goals.ndim != 1 or (goals.size and (not np.issubdtype(goals.dtype, np.integer) or goals.min() < 0
                                               or goals.max() >= S)) or np.unique(goals).size != goals.size:
            raise ValueError(f"goal_index must be distinct state indices in 0..{S - 1}")
        if goals.size and np.any(kind[goals] != KIND_CODES[TCPKind.GOAL]):
            raise ValueError("goal_index must point at states of kind goal")
        ld = float(self.noncomplying_log_density)
        if not np.isfinite(ld):
            raise ValueError("noncomplying_log_density must be finite")
        names = tuple(self.state_names) if self.state_names else tuple(f"s{i}" for i in range(S))
        if len(names) != S:
            raise ValueError(f"state_names must have {S} entries")
        for k, v in (("behavior_prior", bp), ("behavior_transition", B), ("nav_start", start),
                     ("nav_transition", P), ("nav_mean", mean), ("nav_cov", cov),
                     ("nav_kind", kind.astype(np.int64)), ("goal_index", goals.astype(np.int64)),
                     ("noncomplying_kind_prob", kp), ("nav_reentry", re), ("state_names", names),
                     ("noncomplying_log_density", ld)):
            if isinstance(v, np.ndarray):
                v = v.copy()
                v.setflags(write=False)
            object.__setattr__(self, k, v)
        h = absorption_probabilities(P, self.goal_index)
        h.setflags(write=False)
        object.__setattr__(self, "_goal_absorption", h)

    # -- derived -----------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        """S."""
        return int(self.nav_transition.shape[0])

    @property
    def n_goals(self) -> int:
        """G."""
        return int(self.goal_index.size)

    @property
    def n_product(self) -> int:
        """K = S + 1 values of z = (b, n)."""
        return self.n_states + 1

    @property
    def goal_absorption(self) -> np.ndarray:
        """h, (S, G): first-passage goal probabilities (:func:`absorption_probabilities`)."""
        return self._goal_absorption

    @property
    def goal_names(self) -> tuple:
        """Names of the goals (order of ``goal_index``) and "none"."""
        return tuple(self.state_names[g] for g in self.goal_index) + ("none",)

    def product_initial(self) -> np.ndarray:
        """p(z_0), (K,): [p_C π0, p_N]."""
        return np.concatenate([self.behavior_prior[0] * self.nav_start, [self.behavior_prior[1]]])

    def product_transition(self) -> np.ndarray:
        """A, (K, K), ``A[i, j] = p(z_{t+1} = j | z_t = i)`` (module docstring)."""
        S, B = self.n_states, self.behavior_transition
        A = np.empty((S + 1, S + 1))
        A[:S, :S] = B[0, 0] * self.nav_transition
        A[:S, S] = B[0, 1]
        A[S, :S] = B[1, 0] * self.nav_reentry
        A[S, S] = B[1, 1]
        return A

    def goal_table(self) -> np.ndarray:
        """p(g_t | z_t), (K, G + 1): h with "none" = 1 − Σ_g h for complying; e_none for NC."""
        S, G = self.n_states, self.n_goals
        T = np.zeros((S + 1, G + 1))
        T[:S, :G] = self.goal_absorption
        T[:S, G] = np.clip(1.0 - self.goal_absorption.sum(axis=1), 0.0, None)  # rounding of 1 − 1
        T[S, G] = 1.0
        return T

    def kind_table(self) -> np.ndarray:
        """p(kind_t | z_t), (K, 4): one-hot kind(s) for complying, ``noncomplying_kind_prob`` for NC."""
        S = self.n_states
        T = np.zeros((S + 1, _N_KINDS))
        T[np.arange(S), self.nav_kind] = 1.0
        T[S] = self.noncomplying_kind_prob
        return T

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_navigation_model(cls, model, *, stickiness: float = 0.99, p_complying: float = 0.5,
                              airport=None, nav_reentry=None,
                              noncomplying_kind_prob=None) -> "DBNParameters":
        """DBN parameters from a learned :class:`hier_intent.navigation.NavigationModel`.

        Parameters
        ----------
        model : NavigationModel
        stickiness : float in (0, 1]
            β_CC = β_NN (probability that the behaviour stays the same from one MCP event to the next).
        p_complying : float in [0, 1]
            p(b_0 = complying).
        airport : Airport or str, optional
            Default ``load_airport(model.airport)``; its cylinder sets ``noncomplying_log_density``.
        nav_reentry : (S,) optional
            Default uniform.
        noncomplying_kind_prob : (4,) optional
            Default uniform.

        Returns
        -------
        DBNParameters
        """
        from .airports import load_airport

        if not (0.0 < stickiness <= 1.0):
            raise ValueError(f"stickiness must be in (0, 1], got {stickiness}")
        if not (0.0 <= p_complying <= 1.0):
            raise ValueError(f"p_complying must be in [0, 1], got {p_complying}")
        ap = load_airport(model.airport if airport is None else airport) if not hasattr(airport, "airspace_radius_m") \
            else airport
        R, H = float(ap.airspace_radius_m), float(ap.airspace_ceiling_m)
        S = model.n_states
        cov = np.zeros((S, 3, 3))
        cov[:, 0, 0] = cov[:, 1, 1] = model.var_h
        cov[:, 2, 2] = model.var_v
        return cls(behavior_prior=np.array([p_complying, 1.0 - p_complying]),
                   behavior_transition=np.array([[stickiness, 1.0 - stickiness], [1.0 - stickiness, stickiness]]),
                   nav_start=model.initial, nav_transition=model.transitions.toarray(), nav_mean=model.means,
                   nav_cov=cov, nav_kind=kind_codes(list(model.kinds)),
                   goal_index=np.asarray(model.goal_states, np.int64),
                   noncomplying_log_density=-float(np.log(np.pi * R * R * H)),
                   noncomplying_kind_prob=(np.full(_N_KINDS, 1.0 / _N_KINDS) if noncomplying_kind_prob is None
                                           else noncomplying_kind_prob),
                   nav_reentry=nav_reentry,
                   state_names=tuple(s.name or f"s{s.index}" for s in model.states), airport=ap.name,
                   airspace_radius_m=R, airspace_ceiling_m=H)

    def with_behavior(self, *, stickiness: float | None = None, p_complying: float | None = None) -> "DBNParameters":
        """A copy with another behaviour chain (symmetric stickiness) and/or prior."""
        import dataclasses

        kw = {}
        if stickiness is not None:
            if not (0.0 < stickiness <= 1.0):
                raise ValueError(f"stickiness must be in (0, 1], got {stickiness}")
            kw["behavior_transition"] = np.array([[stickiness, 1 - stickiness], [1 - stickiness, stickiness]])
        if p_complying is not None:
            kw["behavior_prior"] = np.array([p_complying, 1.0 - p_complying])
        return dataclasses.replace(self, **kw)


# ============================================================================ emissions
def _check_mcps(params: DBNParameters, mcp_pos, mcp_cov, mcp_kind):
    pos = np.asarray(mcp_pos, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"mcp_pos must have shape (T, 3), got {pos.shape}")
    T = pos.shape[0]
    cov = np.asarray(mcp_cov, dtype=float)
    if cov.shape != (T, 3, 3):
        raise ValueError(f"mcp_cov must have shape ({T}, 3, 3), got {cov.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(cov))):
        raise ValueError("MCP positions and covariances must be finite (NaN / inf given)")
    if not np.allclose(cov, np.swapaxes(cov, 1, 2)):
        raise ValueError("mcp_cov must be symmetric")
    if T and np.any(np.linalg.eigvalsh(cov)[:, 0] < 0):
        raise ValueError("mcp_cov must be positive semi-definite")
    kind = kind_codes(mcp_kind)
    if kind.shape != (T,):
        raise ValueError(f"mcp_kind must have shape ({T},), got {kind.shape}")
    return pos, cov, kind


def mcp_log_likelihood(params: DBNParameters, mcp_pos, mcp_cov, mcp_kind) -> tuple[np.ndarray, np.ndarray]:
    """Emission log-likelihoods of T MCP events (module docstring), vectorised over T × S.

    Parameters
    ----------
    params : DBNParameters
    mcp_pos : (T, 3) m
        Estimated ENU position ŷ_t of each MCP (at its change time k_c) or goal event.
    mcp_cov : (T, 3, 3) m²
        Its estimation covariance P_t.
    mcp_kind : (T,)
        Kinds (TCPKind, their values, or :data:`KIND_CODES`).

    Returns
    -------
    log_complying : (T, S)
        log p(y_t | b = C, n_t = s) = log N(ŷ_t; μ_s, Σ_s + P_t) where kind(s) = kind_t, −inf elsewhere.
    log_noncomplying : (T,)
        log p(y_t | b = NC) = ``noncomplying_log_density`` + log ``noncomplying_kind_prob[kind_t]``.

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values, unknown kinds.
    """
    pos, cov, kind = _check_mcps(params, mcp_pos, mcp_cov, mcp_kind)
    T, S = pos.shape[0], params.n_states
    C = params.nav_cov[None, :, :, :] + cov[:, None, :, :]            # Σ_s + P_t, (T, S, 3, 3)
    L = np.linalg.cholesky(C)
    d = pos[:, None, :] - params.nav_mean[None, :, :]                  # ŷ_t − μ_s, (T, S, 3)
    u = np.linalg.solve(L, d[..., None])[..., 0]                       # L⁻¹ d
    logdet = 2.0 * np.log(np.diagonal(L, axis1=2, axis2=3)).sum(axis=-1)
    ll = -0.5 * (np.einsum("tsk,tsk->ts", u, u) + logdet + 3.0 * np.log(2.0 * np.pi))
    ll = np.where(kind[:, None] == params.nav_kind[None, :], ll, -np.inf)  # p(kind | s) ∈ {0, 1}
    with np.errstate(divide="ignore"):
        lnc = params.noncomplying_log_density + np.log(params.noncomplying_kind_prob)[kind]
    return ll.reshape(T, S), lnc


def product_log_likelihood(params: DBNParameters, mcp_pos, mcp_cov, mcp_kind) -> np.ndarray:
    """log p(y_t | z_t), (T, K): :func:`mcp_log_likelihood` with the NC column appended."""
    lc, lnc = mcp_log_likelihood(params, mcp_pos, mcp_cov, mcp_kind)
    return np.concatenate([lc, lnc[:, None]], axis=1)


# ============================================================================ Pyro model
_TORCH_CACHE: dict = {}


def _torch_tables(params: DBNParameters):
    import torch

    key = id(params)
    hit = _TORCH_CACHE.get(key)
    if hit is not None and hit[0] is params:
        return hit[1]
    tab = {name: torch.tensor(np.array(a, dtype=float), dtype=torch.float64)
           for name, a in (("init", params.product_initial()), ("A", params.product_transition()),
                           ("goal", params.goal_table()), ("kind", params.kind_table()),
                           ("mean", params.nav_mean), ("cov", params.nav_cov))}
    if len(_TORCH_CACHE) > 16:
        _TORCH_CACHE.clear()
    _TORCH_CACHE[key] = (params, tab)
    return tab


def dbn_model(params: DBNParameters, mcp_pos=None, mcp_cov=None, mcp_kind=None, T=None, *,
              n_observed: int | None = None, default_mcp_cov=None, full: bool = False, full_options=None):
    """The DBN as a Pyro model, enumerable over the discrete layers (module docstring).

    Sites, per MCP event t (inside ``pyro.markov``):

    * ``z_t`` — product state (b, n), ``Categorical(A[z_{t−1}])`` (``init`` at t = 0), marked
      ``enumerate="parallel"``; behaviour b_t = [z_t = S], nav state n_t = z_t if z_t < S;
    * ``g_t`` — goal, ``Categorical(goal_table[z_t])`` (enumerated, unobserved leaf);
    * ``kind_t`` — MCP kind, ``Categorical(kind_table[z_t])``;
    * ``y_t`` — MCP position: complying ``MultivariateNormal(μ_n, Σ_n + P_t)``, non-complying the
      airspace-uniform density (a constant log-density; sampled uniformly in the cylinder).

    With data (``mcp_pos``, ``mcp_cov``, ``mcp_kind``) the first ``n_observed`` (default T) events
    are observed; events after them are latent (their ``kind_t`` / ``y_t`` sites are omitted), which
    gives predictive marginals of z. Without data the model samples T events (``default_mcp_cov``
    is then P_t, default 0).

    Parameters
    ----------
    params : DBNParameters
    mcp_pos : (T, 3) m, optional
    mcp_cov : (T, 3, 3) m², optional
    mcp_kind : (T,), optional
    T : int, optional
        Number of events (default: the number of MCPs given; may exceed it for prediction).
    n_observed : int, optional
    default_mcp_cov : (3, 3) m², optional
    full : bool
        Also generate the continuous layers (modes, state, ADS-B reports) of one flight; see
        :func:`sample_flights` (only without data). Returns the flight's arrays then.
    full_options : dict, optional
        Options of the continuous layers (:func:`sample_flights`).

    Returns
    -------
    list of torch tensors
        z_t per event (``full=False``); a dict of the flight (``full=True``).
    """
    import pyro
    import pyro.distributions as dist
    import torch
    from pyro.ops.indexing import Vindex

    tab = _torch_tables(params)
    S = params.n_states
    observed = mcp_pos is not None
    if observed:
        pos, cov, kind = _check_mcps(params, mcp_pos, mcp_cov, mcp_kind)
        n_obs_max = pos.shape[0]
        T = n_obs_max if T is None else int(T)
        n_obs = n_obs_max if n_observed is None else int(n_observed)
        if not (0 <= n_obs <= n_obs_max) or T < n_obs:
            raise ValueError(f"n_observed={n_obs} must be ≤ the {n_obs_max} MCPs given and ≤ T={T}")
        pos_t = torch.as_tensor(pos, dtype=torch.float64)
        cov_t = torch.as_tensor(cov, dtype=torch.float64)
        kind_t = torch.as_tensor(kind, dtype=torch.long)
        if full:
            raise ValueError("full=True generates a flight; it takes no MCP data")
    else:
        if T is None:
            raise ValueError("give MCP data or the number of events T")
        T = int(T)
        n_obs = T
        c0 = np.zeros((3, 3)) if default_mcp_cov is None else np.asarray(default_mcp_cov, float)
        if c0.shape != (3, 3):
            raise ValueError(f"default_mcp_cov must be (3, 3), got {c0.shape}")
        cov0 = torch.as_tensor(c0, dtype=torch.float64)
    log_nc = float(params.noncomplying_log_density)
    zs = []
    z = None
    ys = []
    for t in pyro.markov(range(T)):
        probs = tab["init"] if t == 0 else Vindex(tab["A"])[z]
        z = pyro.sample(f"z_{t}", dist.Categorical(probs), infer={"enumerate": "parallel"})
        zs.append(z)
        pyro.sample(f"g_{t}", dist.Categorical(Vindex(tab["goal"])[z]), infer={"enumerate": "parallel"})
        if t >= n_obs:
            continue
        nc = z == S
        zc = torch.where(nc, torch.zeros_like(z), z)  # any valid index where NC (masked below)
        if observed:
            pyro.sample(f"kind_{t}", dist.Categorical(Vindex(tab["kind"])[z]), obs=kind_t[t])
            mvn = dist.MultivariateNormal(Vindex(tab["mean"])[zc, :], Vindex(tab["cov"])[zc, :, :] + cov_t[t])
            lp = torch.where(nc, torch.full(z.shape, log_nc, dtype=torch.float64), mvn.log_prob(pos_t[t]))
            pyro.factor(f"y_{t}", lp)  # log p(ŷ_t | z_t): Gaussian (complying) or the uniform density
        else:
            k = pyro.sample(f"kind_{t}", dist.Categorical(Vindex(tab["kind"])[z]))
            y_c = pyro.sample(f"yc_{t}", dist.MultivariateNormal(Vindex(tab["mean"])[zc, :],
                                                                 Vindex(tab["cov"])[zc, :, :] + cov0))
            u = pyro.sample(f"yu_{t}", dist.Uniform(torch.zeros(3, dtype=torch.float64),
                                                    torch.ones(3, dtype=torch.float64)).to_event(1))
            R, H = params.airspace_radius_m, params.airspace_ceiling_m
            r, th = R * torch.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
            y_nc = torch.stack([r * torch.sin(th), r * torch.cos(th), H * u[..., 2]], dim=-1)
            y = pyro.deterministic(f"y_{t}", torch.where(nc[..., None], y_nc, y_c))
            ys.append((k, y))
    if full:
        return _full_flight(params, zs, full_options or {})
    return zs


def sample_events(params: DBNParameters, n_flights: int, T: int, rng: np.random.Generator, *, mcp_sd_m=(10.0, 10.0, 5.0)):
    """Sample the discrete layers and MCPs of N flights × T events from :func:`dbn_model`.

    Parameters
    ----------
    params : DBNParameters
    n_flights, T : int
    rng : numpy.random.Generator
        One seed is drawn from it for torch (``fork_rng``: torch's global state is restored).
    mcp_sd_m : (3,) m
        Diagonal s.d. of the MCP estimation error P_t (added to the state covariance, and
        returned as ``cov``).

    Returns
    -------
    dict
        ``z`` (N, T) int (S = non-complying), ``behavior`` (N, T) int (index into :data:`BEHAVIORS`),
        ``goal`` (N, T) int (index into ``params.goal_names``), ``pos`` (N, T, 3), ``cov`` (N, T, 3, 3),
        ``kind`` (N, T) int codes.
    """
    import pyro
    import torch
    from pyro import poutine

    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    if n_flights < 1 or T < 1:
        raise ValueError("n_flights and T must be ≥ 1")
    c0 = np.diag(np.asarray(mcp_sd_m, float) ** 2)
    seed = int(rng.integers(2**63 - 1))
    out = {k: np.empty((n_flights, T), np.int64) for k in ("z", "goal", "kind")}
    out["pos"] = np.empty((n_flights, T, 3))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        with pyro.plate("flights", n_flights, dim=-1):
            tr = poutine.trace(dbn_model).get_trace(params, T=T, default_mcp_cov=c0)
    for t in range(T):
        out["z"][:, t] = tr.nodes[f"z_{t}"]["value"].numpy()
        out["goal"][:, t] = tr.nodes[f"g_{t}"]["value"].numpy()
        out["kind"][:, t] = tr.nodes[f"kind_{t}"]["value"].numpy()
        out["pos"][:, t] = tr.nodes[f"y_{t}"]["value"].numpy()
    out["behavior"] = (out["z"] == params.n_states).astype(np.int64)
    out["cov"] = np.broadcast_to(c0, (n_flights, T, 3, 3)).copy()
    return out
