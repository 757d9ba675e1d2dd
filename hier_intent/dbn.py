"""The hierarchical intent DBN as one explicit Pyro generative model (docs/thesis.md §1, §2, §5, §6).

Discrete layers (advance once per mode-change-point (MCP) event t = 0 … T−1, not per report)::

    b_t ∈ {complying, non-complying}   sticky chain, β[i, j] = p(b_{t+1} = j | b_t = i)
    n_t ∈ {0 … S−1} ∪ {none}           navigation state (docs/thesis.md §5), "none" iff b_t = NC
    g_t ∈ {goal_0 … goal_{G−1}, none}  goal: the first goal state the nav chain reaches from n_t
    y_t = (kind_t, position_t)         the MCP (or goal event) of event t

Product state z = (b, n), flattened to K = S + 1 values: z = s < S is (complying, s),
z = S is non-complying. Transitions, ``A[i, j] = p(z_{t+1} = j | z_t = i)``:

* complying → complying: β_CC · Π[n, n'] (``nav_transition``, the learned HMM, docs/thesis.md §5);
* complying → non-complying: β_CN;
* non-complying → complying: β_NC · ``nav_reentry`` (a design choice): a pilot who returns to the
  procedures re-enters the navigation model afresh (default uniform over the S states: mid-flight
  the pattern can be re-joined anywhere; the flight's first event uses ``nav_start`` = π0);
* non-complying → non-complying: β_NN.

Initial: p(z_0 = s) = p_C · nav_start[s], p(z_0 = NC) = p_N.

Emissions (the continuous layer enters through the estimator's MCP estimate ŷ_t with its
covariance P_t, docs/thesis.md §6 "navigation state matching" made probabilistic):

* complying, n = s: kind_t = kind(s) with probability 1 (an MCP of another kind is impossible
  from s), position ~ N(μ_s, Σ_s + P_t) (Σ_s = diag(σ_h², σ_h², σ_v²), the state's covariance);
* non-complying: kind_t ~ ``noncomplying_kind_prob`` [a design choice, uniform over the 4 kinds],
  position uniform over the airspace cylinder (radius R, ceiling H above the field):
  log p = −log(π R² H) (``noncomplying_log_density``, 1/m³), evaluated as that constant for any
  position (an MCP just outside the cylinder is not made impossible).

Goal: with the goal rows of Π made absorbing, h[s, g] = p(the chain started at s reaches goal g
before any other goal), solved from the absorbing-chain linear system (I − Q) h_T = R (never
simulated); h[g, g] = 1 for a goal state (the goal just reached). p(g_t | z_t) = h[n_t] for
complying; non-complying, and complying mass on states from which no goal is reachable, go to
"none". The learned Π is *not* absorbing at goals (touch-and-go: the flight continues after a
threshold), so the dynamics use Π itself; g_t is "the goal the current leg ends at".

The full model (``full=True`` / :func:`sample_flights`; figure: :func:`hier_intent.plotting.plot_dbn_samples`) adds, per flight (docs/thesis.md §1, §2):

* waypoints w_t ~ N(μ_{n_t}, c² Σ_{n_t}) (the realised TCPs, c = 0.5; a complying flight ends at
  its first goal after ``min_events`` events);
* maneuver modes m = (m_h, m_v) per report, from (b, n, x) (``DBN_STRUCTURE``): a TCP is where
  its maneuver *starts* — at a CV→CT (or goal) waypoint the aircraft turns at standard rate
  (3 °/s, CT; thesis §5.4) toward the next CV→CT / goal waypoint and then flies straight (CV;
  a goal far off its gate course is approached via a lead point on the course); a CH→CD
  waypoint, passed abeam, starts a constant-rate climb or descent (CD) toward the altitude
  of the next CD→CH (or goal) waypoint, a CD→CH one ends it (CH). Non-complying events draw the
  modes from :class:`ModeTransitionModel` chains per report, with a turn rate or vertical speed
  drawn at each mode entry; one non-complying event lasts until the next TCP-kind mode change;
* state x = (ξ, η, z, ξ̇, η̇, ż) with mode-dependent linear-Gaussian dynamics: CV constant
  velocity, CT rotation of the velocity at the commanded rate ω (linear given ω), vertical
  ż' = c ż + (1 − c) ż_cmd + w (constant commanded rate in CD, 0 in CH), white acceleration noise;
* ADS-B observations y by :func:`hier_intent.measurement.measure_batch` (Gauss–Markov
  position / velocity errors, Laplace altitude bias, 25 ft quantisation; docs/thesis.md §2, table
  3.1), run unchanged with its draws recorded as Pyro sites.

Context (an observed covariate x per flight, issue #16; :mod:`hier_intent.priors`): a
:class:`~hier_intent.priors.ContextPrior` tilts the discrete layers, never the emissions.
Navigation: Π' = Π with destination log-weights w(x) (rows renormalised); the goal tilt v(x) enters
as Doob's h-transform of Π' by H'(s) = Σ_g h'[s, g] e^{v_g} + (1 − Σ_g h'[s, g]), so that the goal a
complying flight reaches has prior ∝ P'(g) e^{v_g}; π0 and the re-entry distribution get the
weights e^{w} H'; behaviour: logit p(b_0 = C) + u(x) (β, the chain, unchanged)
(:func:`context_tables`, :meth:`DBNParameters.with_context`). A zero tilt is the context-free model
exactly (the same parameter object).

Randomness: :func:`sample_flights` takes a ``numpy.random.Generator``; it draws one 63-bit seed
from it and runs the Pyro model inside ``torch.random.fork_rng`` seeded with it, so torch's
global generator is restored afterwards (no global side effect).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .model import KIND_CODES, ADSBErrorModel, AircraftLimits, Behavior, ModeTransitionModel, TCPKind, check_transition_matrix
from .units import DEG, FPM, KT, wrap_pi

__all__ = [
    "BEHAVIORS",
    "KIND_CODES",
    "KIND_NAMES",
    "DBNParameters",
    "context_tables",
    "context_state_log_weights",
    "context_parameters",
    "flight_context_rows",
    "kind_codes",
    "absorption_probabilities",
    "mcp_log_likelihood",
    "product_log_likelihood",
    "dbn_model",
    "sample_events",
    "FullModelOptions",
    "sample_flights",
    "goal_courses",
]

#: Behaviour values by index of the first axis of every behaviour array.
BEHAVIORS = (Behavior.COMPLYING.value, Behavior.NON_COMPLYING.value)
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
    # h is a probability: the solve's round-off (≈ −1e−17 where the true value is 0) is projected
    # back onto [0, 1], so that log h is −inf there, not NaN
    return np.clip(h, 0.0, 1.0)


def _stochastic_vector(v, n, name) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v < 0) or not np.isclose(v.sum(), 1.0, atol=1e-8):
        raise ValueError(f"{name} must be a probability vector (non-negative, sums to 1)")
    return v


@dataclass(frozen=True, eq=False)
class DBNParameters:
    """Parameters of the discrete layers of the DBN (module docstring; docs/thesis.md §1, §5).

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
        p(MCP kind | non-complying) over :data:`KIND_CODES` [a design choice: uniform].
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
        for name, fn in (("_product_initial", self._make_product_initial),
                         ("_product_transition", self._make_product_transition),
                         ("_goal_table", self._make_goal_table), ("_kind_table", self._make_kind_table)):
            a = fn()
            a.setflags(write=False)
            object.__setattr__(self, name, a)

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
        """p(z_0), (K,): [p_C π0, p_N] (a copy of the array computed once)."""
        return self._product_initial.copy()

    def _make_product_initial(self) -> np.ndarray:
        return np.concatenate([self.behavior_prior[0] * self.nav_start, [self.behavior_prior[1]]])

    def product_transition(self) -> np.ndarray:
        """A, (K, K), ``A[i, j] = p(z_{t+1} = j | z_t = i)`` (module docstring; a copy of the array computed once)."""
        return self._product_transition.copy()

    def _make_product_transition(self) -> np.ndarray:
        S, B = self.n_states, self.behavior_transition
        A = np.empty((S + 1, S + 1))
        A[:S, :S] = B[0, 0] * self.nav_transition
        A[:S, S] = B[0, 1]
        A[S, :S] = B[1, 0] * self.nav_reentry
        A[S, S] = B[1, 1]
        return A

    def goal_table(self) -> np.ndarray:
        """p(g_t | z_t), (K, G + 1): h with "none" = 1 − Σ_g h for complying; e_none for NC."""
        return self._goal_table.copy()

    def _make_goal_table(self) -> np.ndarray:
        S, G = self.n_states, self.n_goals
        T = np.zeros((S + 1, G + 1))
        T[:S, :G] = self.goal_absorption
        T[:S, G] = np.clip(1.0 - self.goal_absorption.sum(axis=1), 0.0, None)  # rounding of 1 − 1
        T[S, G] = 1.0
        return T

    def kind_table(self) -> np.ndarray:
        """p(kind_t | z_t), (K, 4): one-hot kind(s) for complying, ``noncomplying_kind_prob`` for NC."""
        return self._kind_table.copy()

    def _make_kind_table(self) -> np.ndarray:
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

    def with_context(self, prior, x) -> "DBNParameters":
        """The parameters of one flight given its context features x (:func:`context_tables`).

        Parameters
        ----------
        prior : hier_intent.priors.ContextPrior or None
            None or a prior whose tilts are all zero returns ``self`` (the same object).
        x : (F,) or (1, F)
            The flight's context features (one row of :func:`hier_intent.context.context_features`).

        Returns
        -------
        DBNParameters
            ``behavior_prior``, ``nav_start``, ``nav_transition`` and ``nav_reentry`` tilted
            (module docstring, "Context"); everything else shared with ``self``.
        """
        import dataclasses

        if prior is None:
            return self
        X = np.asarray(x, float)
        if X.ndim == 2 and X.shape[0] != 1:
            raise ValueError(f"with_context takes the features of one flight, got shape {X.shape}")
        tabs = context_tables(self, prior, X.reshape(1, -1))
        if tabs is None:
            return self
        bp, start, P, re = (a[0] for a in tabs)
        return dataclasses.replace(self, behavior_prior=bp, nav_start=start, nav_transition=P, nav_reentry=re)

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


# ============================================================================ context
def _check_prior(params: DBNParameters, prior) -> None:
    if prior.n_states != params.n_states or prior.n_goals != params.n_goals:
        raise ValueError(f"the context prior is for S={prior.n_states}, G={prior.n_goals}; "
                         f"the DBN has S={params.n_states}, G={params.n_goals}")


def context_state_log_weights(nav_transition, goal_index, prior, X) -> np.ndarray:
    """Destination log-weights that carry every navigation tilt of a context prior, (N, S).

    w_eff(x) = w(x) + log H'(x), with w = ``prior.state_log_weights(X)``, Π' = Π tilted by w
    (:func:`hier_intent.priors.tilt_rows`), h' its first-passage goal probabilities
    (:func:`absorption_probabilities`) and H'(s) = Σ_g h'[s, g] e^{v_g} + (1 − Σ_g h'[s, g]),
    v = ``prior.goal_log_weights(X)``. Tilting Π by w_eff is tilting Π' by log H' — Doob's
    h-transform for the non-goal states, Π'[i, j] H'(j) / H'(i): the chain conditioned so that the
    goal it reaches is tilted by e^{v} (module docstring, "Context"). Used by the DBN
    (:func:`context_tables`) and the tracker (:mod:`hier_intent.inference.context_tilt`), so both
    tilt the chain alike. A flight without a goal tilt gets w exactly.

    Parameters
    ----------
    nav_transition : (S, S)
        Π, ``P[i, j] = p(next = j | now = i)``.
    goal_index : (G,) int
    prior : hier_intent.priors.ContextPrior
    X : (N, F)

    Returns
    -------
    (N, S), finite.
    """
    from .priors import tilt_rows

    P = np.asarray(nav_transition, float)
    S = P.shape[0]
    goals = np.asarray(goal_index, np.int64)
    w, v = prior.state_log_weights(X), prior.goal_log_weights(X)
    out = np.array(w, float)
    for i in np.flatnonzero(np.any(v, axis=1)) if goals.size else ():
        h = absorption_probabilities(tilt_rows(P, np.arange(S), np.broadcast_to(w[i], (S, S))), goals)
        with np.errstate(divide="ignore"):  # log H' by log-sum-exp over the goals and "none" (finite: H' > 0)
            a = np.concatenate([np.log(h) + v[i], np.log(np.clip(1.0 - h.sum(axis=1), 0.0, None))[:, None]], axis=1)
        m = a.max(axis=1, keepdims=True)
        out[i] += m[:, 0] + np.log(np.exp(a - m).sum(axis=1))
    return out


def context_tables(params: DBNParameters, prior, X):
    """The context-dependent factors of the DBN for N flights (module docstring, "Context").

    With w_eff = :func:`context_state_log_weights` (the state tilt w(x) and the goal tilt v(x)
    as an h-transform) and u = ``prior.behavior_log_odds(X)`` of each flight: Π_x = Π tilted by
    w_eff; π0_x ∝ π0 e^{w_eff} and the re-entry distribution likewise; logit p_x(b_0 = C) =
    logit p(b_0 = C) + u. Then the prior goal distribution of a complying flight is
    P_x(g) ∝ P'(g) e^{v_g} (P' under Π tilted by w alone), as the prior states
    (:mod:`hier_intent.priors`); w ≡ v ≡ u ≡ 0 gives the context-free factors exactly.

    Parameters
    ----------
    params : DBNParameters
    prior : hier_intent.priors.ContextPrior
        For S = ``params.n_states`` states and G = ``params.n_goals`` goals.
    X : (N, F)
        Context features of the N flights.

    Returns
    -------
    (behavior_prior (N, 2), nav_start (N, S), nav_transition (N, S, S), nav_reentry (N, S)), or
    None when every tilt is zero (the context-free parameters apply unchanged).
    """
    from .priors import tilt_log_probs, tilt_rows

    _check_prior(params, prior)
    if X is None:
        raise ValueError("a context prior needs the flights' context features (context=)")
    X = prior.check_features(X, "DBN context")
    w = context_state_log_weights(params.nav_transition, params.goal_index, prior, X)
    u = prior.behavior_log_odds(X)
    if not (np.any(w) or np.any(u)):
        return None
    N, S = len(X), params.n_states
    rows = np.arange(S)
    with np.errstate(divide="ignore"):
        lb = np.log(params.behavior_prior)
    bp = np.exp(tilt_log_probs(lb[None, :], np.stack([u, np.zeros(N)], axis=1)))
    P = np.stack([tilt_rows(params.nav_transition, rows, np.broadcast_to(w[i], (S, S))) for i in range(N)])
    start = tilt_rows(np.broadcast_to(params.nav_start, (N, S)), np.arange(N), w)
    re = tilt_rows(np.broadcast_to(params.nav_reentry, (N, S)), np.arange(N), w)
    return bp, start, P, re


def context_parameters(params: DBNParameters, prior, X) -> list:
    """:meth:`DBNParameters.with_context` of N flights: a list of N parameter sets (``params``
    itself for every flight when ``prior`` is None or its tilts are all zero)."""
    if prior is None:
        return [params] * len(np.atleast_2d(X))
    import dataclasses

    tabs = context_tables(params, prior, X)
    X = prior.check_features(X, "DBN context")
    if tabs is None:
        return [params] * len(X)
    return [dataclasses.replace(params, behavior_prior=bp, nav_start=st, nav_transition=P, nav_reentry=re)
            for bp, st, P, re in zip(*tabs, strict=True)]


def flight_context_rows(context, flight_ids, feature_names=None) -> np.ndarray:
    """Context features of the flights ``flight_ids``, as an (N, F) float array in that order.

    Parameters
    ----------
    context : object with ``X`` (M, F) and ``index`` (M flight ids), DataFrame, dict or array
        Per-flight context: a context frame (``X`` and ``index``, as
        :mod:`hier_intent.context` produces), a DataFrame of numeric feature columns indexed by
        flight id, a dict flight id → (F,) row, or an (N, F) array already in ``flight_ids`` order.
    flight_ids : sequence of str
    feature_names : sequence of str, optional
        The prior's features (``ContextPrior.feature_names``): a DataFrame's or a context frame's
        columns are then selected by name, in this order.

    Raises
    ------
    ValueError
        A flight without a row (the first few named), a named feature the context lacks, or rows
        of different widths.
    """
    ids = [str(f) for f in flight_ids]
    if feature_names is not None and hasattr(context, "X") and hasattr(context, "feature_names"):
        context = pd.DataFrame(np.asarray(context.X, float), columns=list(context.feature_names),
                               index=context.index)
    if feature_names is not None and isinstance(context, pd.DataFrame):
        missing = [c for c in feature_names if c not in context.columns]
        if missing:
            raise ValueError(f"the context lacks the prior's feature(s) {', '.join(map(str, missing))}")
        context = context[list(feature_names)]
    if isinstance(context, pd.DataFrame):
        lookup = {str(k): r for k, r in zip(context.index, context.to_numpy(float))}
    elif hasattr(context, "X") and hasattr(context, "index"):
        lookup = {str(k): r for k, r in zip(context.index, np.asarray(context.X, float))}
    elif isinstance(context, dict):
        lookup = {str(k): np.asarray(r, float).ravel() for k, r in context.items()}
    else:
        X = np.atleast_2d(np.asarray(context, float))
        if len(X) != len(ids):
            raise ValueError(f"context has {len(X)} rows for {len(ids)} flights")
        return X
    missing = [f for f in ids if f not in lookup]
    if missing:
        raise ValueError(f"no context for {len(missing)} flight(s), e.g. {missing[:3]}")
    rows = [lookup[f] for f in ids]
    if len({len(r) for r in rows}) > 1:
        raise ValueError("context rows have different numbers of features")
    return np.array(rows, float).reshape(len(ids), -1)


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


def _observed_mcps(params: DBNParameters, mcp_pos, mcp_cov, mcp_kind, T, n_observed):
    """Checked MCP data as torch tensors: (T, n_observed, (positions, covariances, kinds))."""
    import torch

    pos, cov, kind = _check_mcps(params, mcp_pos, mcp_cov, mcp_kind)
    n_obs_max = pos.shape[0]
    T = n_obs_max if T is None else int(T)
    n_obs = n_obs_max if n_observed is None else int(n_observed)
    if not (0 <= n_obs <= n_obs_max) or T < n_obs:
        raise ValueError(f"n_observed={n_obs} must be ≤ the {n_obs_max} MCPs given and ≤ T={T}")
    return T, n_obs, (torch.as_tensor(pos, dtype=torch.float64), torch.as_tensor(cov, dtype=torch.float64),
                      torch.as_tensor(kind, dtype=torch.long))


def _sampling_mcp_cov(params: DBNParameters, default_mcp_cov):
    """The MCP covariance P_t (3, 3) of sampled events (default 0), as a torch tensor; checks the airspace."""
    import torch

    c0 = np.zeros((3, 3)) if default_mcp_cov is None else np.asarray(default_mcp_cov, float)
    if c0.shape != (3, 3):
        raise ValueError(f"default_mcp_cov must be (3, 3), got {c0.shape}")
    if not (np.isfinite(params.airspace_radius_m) and np.isfinite(params.airspace_ceiling_m)):
        raise ValueError("sampling needs the airspace cylinder (airspace_radius_m, airspace_ceiling_m)")
    return torch.as_tensor(c0, dtype=torch.float64)


def _observe_mcp(params: DBNParameters, tab: dict, t: int, z, pos_t, cov_t, kind_t) -> None:
    """Sites ``kind_t`` (observed) and ``y_t`` (factor log p(ŷ_t | z_t): Gaussian or the uniform density)."""
    import pyro
    import pyro.distributions as dist
    import torch
    from pyro.ops.indexing import Vindex

    nc = z == params.n_states
    zc = torch.where(nc, torch.zeros_like(z), z)  # any valid index where NC (masked below)
    pyro.sample(f"kind_{t}", dist.Categorical(Vindex(tab["kind"])[z]), obs=kind_t[t])
    mvn = dist.MultivariateNormal(Vindex(tab["mean"])[zc, :], Vindex(tab["cov"])[zc, :, :] + cov_t[t])
    log_nc = float(params.noncomplying_log_density)
    lp = torch.where(nc, torch.full(z.shape, log_nc, dtype=torch.float64), mvn.log_prob(pos_t[t]))
    pyro.factor(f"y_{t}", lp)


def _sample_mcp(params: DBNParameters, tab: dict, t: int, z, cov0) -> None:
    """Sites ``kind_t``, ``yc_t`` (complying position), ``yu_t`` (uniforms of the cylinder) and ``y_t``."""
    import pyro
    import pyro.distributions as dist
    import torch
    from pyro.ops.indexing import Vindex

    nc = z == params.n_states
    zc = torch.where(nc, torch.zeros_like(z), z)  # any valid index where NC (masked below)
    pyro.sample(f"kind_{t}", dist.Categorical(Vindex(tab["kind"])[z]))
    y_c = pyro.sample(f"yc_{t}", dist.MultivariateNormal(Vindex(tab["mean"])[zc, :],
                                                         Vindex(tab["cov"])[zc, :, :] + cov0))
    u = pyro.sample(f"yu_{t}", dist.Uniform(torch.zeros(3, dtype=torch.float64),
                                            torch.ones(3, dtype=torch.float64)).to_event(1))
    R, H = params.airspace_radius_m, params.airspace_ceiling_m
    r, th = R * torch.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
    y_nc = torch.stack([r * torch.sin(th), r * torch.cos(th), H * u[..., 2]], dim=-1)
    pyro.deterministic(f"y_{t}", torch.where(nc[..., None], y_nc, y_c))


def _context_model_tables(params: DBNParameters, prior, context):
    """(params, tables, flight index or None) of :func:`dbn_model`: one flight's context folds into
    its parameters; N flights' contexts give tables ``init`` (N, K), ``A`` (N, K, K), ``goal``
    (N, K, G + 1) indexed by the flight plate's position (``torch.arange(N)``)."""
    import torch

    if prior is None:
        return params, _torch_tables(params), None
    X = np.asarray(context, float)
    if X.ndim < 2 or X.shape[0] == 1:
        params = params.with_context(prior, X)
        return params, _torch_tables(params), None
    per = context_parameters(params, prior, X)
    tab = dict(_torch_tables(params))
    for name, fn in (("init", DBNParameters.product_initial), ("A", DBNParameters.product_transition),
                     ("goal", DBNParameters.goal_table)):
        tab[name] = torch.as_tensor(np.stack([fn(p) for p in per]), dtype=torch.float64)
    return params, tab, torch.arange(len(per))


def dbn_model(params: DBNParameters, mcp_pos=None, mcp_cov=None, mcp_kind=None, T=None, *,
              n_observed: int | None = None, default_mcp_cov=None, full: bool = False, full_options=None,
              prior=None, context=None):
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
    full_options : FullModelOptions, optional
        Settings of the continuous layers (default ``FullModelOptions()``).
    prior : hier_intent.priors.ContextPrior, optional
        Context prior: the initial, transition and goal factors are those of
        :meth:`DBNParameters.with_context` (module docstring, "Context"). None: the context-free model.
    context : (F,) or (N, F), optional
        The observed covariate x: one flight's features, or one row per flight of an enclosing
        ``pyro.plate`` of size N at ``dim=-1`` (as :func:`sample_events` uses).

    Returns
    -------
    list of torch tensors
        z_t per event (``full=False``); a dict of the flight (``full=True``).
    """
    import pyro
    import pyro.distributions as dist
    from pyro.ops.indexing import Vindex

    params, tab, fl = _context_model_tables(params, prior, context)
    if fl is not None and full:
        raise ValueError("full=True generates one flight: give it one row of context")
    observed = mcp_pos is not None
    if observed:
        if full:
            raise ValueError("full=True generates a flight; it takes no MCP data")
        T, n_obs, data = _observed_mcps(params, mcp_pos, mcp_cov, mcp_kind, T, n_observed)
    else:
        if T is None:
            raise ValueError("give MCP data or the number of events T")
        T = n_obs = int(T)
        data = _sampling_mcp_cov(params, default_mcp_cov)
    zs = []
    z = None
    for t in pyro.markov(range(T)):
        if fl is None:
            probs = tab["init"] if t == 0 else Vindex(tab["A"])[z]
        else:  # one table per flight of the plate
            probs = tab["init"] if t == 0 else Vindex(tab["A"])[fl, z]
        z = pyro.sample(f"z_{t}", dist.Categorical(probs), infer={"enumerate": "parallel"})
        zs.append(z)
        gp = Vindex(tab["goal"])[z] if fl is None else Vindex(tab["goal"])[fl, z]
        pyro.sample(f"g_{t}", dist.Categorical(gp), infer={"enumerate": "parallel"})
        if t >= n_obs:
            continue
        if observed:
            _observe_mcp(params, tab, t, z, *data)
        else:
            _sample_mcp(params, tab, t, z, data)
    if full:
        return _full_flight(params, zs, full_options or FullModelOptions())
    return zs


def sample_events(params: DBNParameters, n_flights: int, T: int, rng: np.random.Generator, *,
                  mcp_sd_m=(10.0, 10.0, 5.0), prior=None, context=None):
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
    prior : hier_intent.priors.ContextPrior, optional
    context : (N, F), optional
        Each flight's context features (with ``prior``; :func:`dbn_model`).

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
            tr = poutine.trace(dbn_model).get_trace(params, T=T, default_mcp_cov=c0, prior=prior,
                                                    context=_flight_rows(context, n_flights, prior))
    for t in range(T):
        out["z"][:, t] = tr.nodes[f"z_{t}"]["value"].numpy()
        out["goal"][:, t] = tr.nodes[f"g_{t}"]["value"].numpy()
        out["kind"][:, t] = tr.nodes[f"kind_{t}"]["value"].numpy()
        out["pos"][:, t] = tr.nodes[f"y_{t}"]["value"].numpy()
    out["behavior"] = (out["z"] == params.n_states).astype(np.int64)
    out["cov"] = np.broadcast_to(c0, (n_flights, T, 3, 3)).copy()
    return out


def _flight_rows(context, n_flights: int, prior):
    """``context`` as (N, F) rows of N = ``n_flights`` flights (None without a prior)."""
    if prior is None:
        return None
    X = prior.check_features(context, "sample_events context")
    if len(X) != n_flights:
        raise ValueError(f"context has {len(X)} rows for {n_flights} flights")
    return X if n_flights > 1 else X[0]


# ============================================================================ the full model
@dataclass(frozen=True)
class FullModelOptions:
    """Settings of the continuous layers of :func:`dbn_model` with ``full=True`` (a design choice).

    Attributes
    ----------
    speed_range_mps : (2,) m/s
        Ground speed V ~ U(lo, hi) per flight (default 70–100 kt, pattern speeds of table A.1).
    turn_rate : float, rad/s
        Commanded CT rate toward the next waypoint: standard rate 3 °/s (thesis §5.4).
    turn_rate_tight : float, rad/s
        6 °/s when the waypoint lies within two standard-rate turn radii (thesis §5.4).
    turn_on, turn_off : float, rad
        Hysteresis of the heading error |Δψ| that starts (15°) and ends (1°) a CT turn.
    climb_max, descent_max : float, m/s
        Vertical speed limits (700 / 1000 ft/min, table A.1).
    accel_sd : float, m/s²
        White horizontal acceleration noise of the CV / CT models.
    vz_sd : float, m/s
        Vertical-speed noise per report (CH mean-reverting to 0, CD to the commanded rate).
    vz_corr : float
        Lag-1 correlation of that noise (the linear vertical model ż' = c ż + (1 − c) ż_cmd + w).
    nc_turn_rate_range : (2,) rad/s
        |ψ̇| ~ U of a non-complying turn (1.5–6 °/s).
    nc_vertical_speed_range : (2,) m/s
        |ż| ~ U of a non-complying climb or descent (300–1000 ft/min).
    nc_alt_band_m : (2,) m
        Non-complying climbs below the band's floor, descends above its top, else either.
    mode_model : ModeTransitionModel
        Per-report mode chains of a non-complying pilot (docs/thesis.md §3) [a design choice: a turn or a
        climb / descent every ~50 s, lasting ~20 s on average; the estimator's default chains
        (0.95 / 0.9) would change modes every few seconds].
    waypoint_spread : float
        c: a realised TCP is w ~ N(μ_n, c² Σ_n) [a design choice, 0.5: the learned Σ_n is the spread of the
        *estimated* MCPs (detection delay, estimation error and the clustering), wider than the
        places the maneuvers start]; its altitude is floored at the field (0 m).
    min_events : int
        The flight ends at the first goal reached at or after this many events (1: at the first
        goal; more: the chain continues past goals by the learned Π, e.g. touch-and-goes).
    goal_course : tuple of (east, north) or None
        Unit course through each goal (``goal_index`` order): the landing direction at a threshold,
        the downwind direction at a 45° entry point — the directions of the goal-event gates
        (:class:`hier_intent.inference.extraction.GoalEventRules`). :func:`sample_flights` fills it from the
        airport; None: goals are flown to directly.
    goal_align : float, rad
        A goal more than this off its course (30°) is approached via the lead point
        w_g − ``goal_lead_turns`` · r · c (r the standard-rate turn radius): one more turn, as onto
        final, instead of crossing the gate at an angle (where no goal event is seen).
    goal_lead_turns : float
    tail_s : float, s
        A complying flight continues this long past its last waypoint (straight, level), so that
        the estimator sees it cross the last goal's gate.
    lead_in_s : float, s
        A flight starts this long before its first waypoint (outside the estimator's warm-up).
    max_reports : int
        Hard cap of a flight's length (reports).
    leg_timeout_s : float, s
        A waypoint not passed within 3 × (straight-line time) + this is skipped (recorded).
    dt : float, s
        Report period (1 s, docs/thesis.md §2).
    """

    speed_range_mps: tuple = (70.0 * KT, 100.0 * KT)
    turn_rate: float = 3.0 * DEG
    turn_rate_tight: float = 6.0 * DEG
    turn_on: float = 15.0 * DEG
    turn_off: float = 1.0 * DEG
    climb_max: float = AircraftLimits.climb_max  # table A.1 (one source)
    descent_max: float = AircraftLimits.descent_max
    accel_sd: float = 0.02
    vz_sd: float = 0.05
    vz_corr: float = 0.8
    nc_turn_rate_range: tuple = (1.5 * DEG, 6.0 * DEG)
    nc_vertical_speed_range: tuple = (300.0 * FPM, 1000.0 * FPM)
    nc_alt_band_m: tuple = (250.0, 1200.0)
    mode_model: ModeTransitionModel = field(default_factory=lambda: ModeTransitionModel(
        horizontal=np.array([[0.98, 0.02], [0.05, 0.95]]), vertical=np.array([[0.98, 0.02], [0.05, 0.95]])))
    waypoint_spread: float = 0.5
    min_events: int = 1
    goal_course: tuple | None = None
    tail_s: float = 15.0
    goal_align: float = 30.0 * DEG
    goal_lead_turns: float = 1.5
    lead_in_s: float = 40.0
    max_reports: int = 2400
    leg_timeout_s: float = 180.0
    dt: float = 1.0


class _PyroDraws:
    """A ``numpy.random.Generator`` look-alike whose draws are Pyro sample sites.

    :func:`hier_intent.measurement.measure_batch` draws through ``standard_normal``, ``laplace``
    and ``normal``; with this object every draw of the ADS-B error model is a recorded site
    ``{prefix}{i}`` of the Pyro model, and the measurement code runs unchanged.
    """

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.i = 0

    def _site(self, d, shape):
        import pyro

        name = f"{self.prefix}{self.i}"
        self.i += 1
        shape = tuple(int(s) for s in ((shape,) if np.isscalar(shape) else shape))
        return pyro.sample(name, d.expand(shape).to_event(len(shape))).numpy().astype(float)

    def standard_normal(self, size):
        import pyro.distributions as dist
        import torch

        zero, one = torch.tensor(0.0, dtype=torch.float64), torch.tensor(1.0, dtype=torch.float64)
        return self._site(dist.Normal(zero, one), size)

    def normal(self, loc, scale, size):
        return float(loc) + float(scale) * self.standard_normal(size)

    def laplace(self, loc, scale, size):
        import pyro.distributions as dist
        import torch

        return float(loc) + self._site(dist.Laplace(torch.tensor(0.0, dtype=torch.float64),
                                                    torch.tensor(float(scale), dtype=torch.float64)), size)


def _unit_sites(name, shape):
    import pyro
    import pyro.distributions as dist
    import torch

    d = dist.Uniform(torch.tensor(0.0, dtype=torch.float64), torch.tensor(1.0, dtype=torch.float64))
    return pyro.sample(name, d.expand(shape).to_event(len(shape))).numpy().astype(float)


def _level_off_altitude(params, z, W, e, S):
    """Altitude, path length (m) and index of the next CD→CH (else goal, else last) waypoint after e."""
    cd_end, goal = KIND_CODES[TCPKind.CLIMB_DESCENT_END], KIND_CODES[TCPKind.GOAL]
    length = 0.0
    j = e
    while j + 1 < len(z) and z[j + 1] < S:
        length += float(np.hypot(*(W[j + 1, :2] - W[j, :2])))
        j += 1
        if params.nav_kind[z[j]] in (cd_end, goal):
            break
    return float(W[j, 2]), length, j


@dataclass
class _FlightPlan:
    """What is fixed for one flight of the full model once its random sites are drawn.

    Attributes
    ----------
    params : DBNParameters
    o : FullModelOptions
    z : (T,) int
        The flight's events (truncated at its first goal after ``min_events`` events).
    W : (T, 3) m
        Realised waypoints w_t (NaN for a non-complying event).
    kind : (T,) int
        Kind code of each event's state (−1 non-complying).
    horizontal : (T,) bool
        CV→CT or goal events.
    target : (T,) int
        Index of the horizontal waypoint each complying event flies toward.
    V : float, m/s
        Ground speed.
    start_u : (4,), acc : (K_max, 3), mode_u, rate_u : (K_max, 2)
        The flight's uniform / standard-normal draws (Pyro sites ``start``, ``accel``,
        ``mode_u``, ``rate_u``).
    course : (G, 2) or None
        Gate course of each goal.
    goal_pos : dict
        Goal state → its index in ``params.goal_index``.
    """

    params: DBNParameters
    o: FullModelOptions
    z: np.ndarray
    W: np.ndarray
    kind: np.ndarray
    horizontal: np.ndarray
    target: np.ndarray
    V: float
    start_u: np.ndarray
    acc: np.ndarray
    mode_u: np.ndarray
    rate_u: np.ndarray
    course: np.ndarray | None
    goal_pos: dict

    @property
    def S(self) -> int:
        return self.params.n_states

    @property
    def T(self) -> int:
        return len(self.z)

    @property
    def dt(self) -> float:
        return float(self.o.dt)

    @property
    def r_turn(self) -> float:
        """Standard-rate turn radius V / ω (m)."""
        return self.V / self.o.turn_rate


@dataclass
class _FlightState:
    """The guidance loop's state at report k: kinematics, modes and the event being flown."""

    p: np.ndarray            # (3,) position (m, ENU)
    v: np.ndarray            # (2,) horizontal velocity (m/s)
    vz: float                # vertical speed (m/s)
    mh: int = 0              # horizontal mode: 0 CV, 1 CT
    mv: int = 0              # vertical mode: 0 CH, 1 CD
    omega: float = 0.0       # turn rate (rad/s)
    vz_cmd: float = 0.0      # commanded vertical speed (m/s)
    z_cmd: float = np.nan    # commanded altitude (m)
    e: int = 0               # current event
    leg_k: int = 0           # reports flown on the current leg
    leg_limit: float = np.inf
    approached: bool = False
    leveling: bool = False   # a climb / descent is under way when the current event starts
    nc_changes: int = 0
    z_idx: int = -1          # index of the waypoint whose altitude is commanded
    lead_for: int = -1       # the goal whose lead point has been passed
    tail: int = 0            # reports left after the last waypoint
    skipped: list = field(default_factory=list)


def _flight_events(params: DBNParameters, zs, min_events: int) -> np.ndarray:
    """The events z_0..z_{T−1}, truncated at the first goal reached after ``min_events`` events."""
    S = params.n_states
    z = np.array([int(v) for v in zs], dtype=np.int64)
    goals = set(int(g) for g in params.goal_index)
    end = len(z)
    for t, v in enumerate(z):
        if v < S and int(v) in goals and t + 1 >= min_events:
            end = t + 1
            break
    return z[:end]


def _sample_waypoints(params: DBNParameters, z: np.ndarray, o: FullModelOptions) -> tuple[float, np.ndarray]:
    """Ground speed V ~ U(``speed_range_mps``) and waypoints w_t ~ N(μ_n, c² Σ_n) (sites ``speed``, ``w_t``)."""
    import pyro
    import pyro.distributions as dist
    import torch

    S = params.n_states
    f64 = dict(dtype=torch.float64)
    lo, hi = o.speed_range_mps
    V = float(pyro.sample("speed", dist.Uniform(torch.tensor(lo, **f64), torch.tensor(hi, **f64))))
    W = np.full((len(z), 3), np.nan)
    c2 = float(o.waypoint_spread) ** 2
    for t in range(len(z)):
        if z[t] < S:  # realised TCP position w_t ~ N(μ_n, c² Σ_n), altitude floored at the field
            w = pyro.sample(f"w_{t}", dist.MultivariateNormal(torch.tensor(params.nav_mean[z[t]], **f64),
                                                              c2 * torch.tensor(params.nav_cov[z[t]], **f64))).numpy()
            W[t] = [w[0], w[1], max(float(w[2]), 0.0)]
    return V, W


def _horizontal_targets(z: np.ndarray, horizontal: np.ndarray, S: int) -> np.ndarray:
    """Horizontal target of each event: the next CV→CT / goal waypoint of its complying run (−1 NC)."""
    target = np.full(len(z), -1, np.int64)
    nxt = -1
    for t in range(len(z) - 1, -1, -1):
        if z[t] >= S:
            nxt = -1
        else:
            if horizontal[t]:
                nxt = t
            target[t] = nxt if nxt >= 0 else t
    return target


def _flight_plan(params: DBNParameters, zs, o: FullModelOptions) -> _FlightPlan:
    """Draw the flight's sites (in the order ``speed``, ``w_t``, ``start``, ``accel``, ``mode_u``, ``rate_u``)."""
    import pyro
    import pyro.distributions as dist
    import torch

    S = params.n_states
    z = _flight_events(params, zs, o.min_events)
    V, W = _sample_waypoints(params, z, o)
    kind = np.where(z < S, params.nav_kind[np.minimum(z, S - 1)], -1)
    horizontal = (kind == KIND_CODES[TCPKind.TURN_START]) | (kind == KIND_CODES[TCPKind.GOAL])
    Kmax = int(o.max_reports)
    f64 = dict(dtype=torch.float64)
    start_u = _unit_sites("start", (4,))
    acc = pyro.sample("accel", dist.Normal(torch.tensor(0.0, **f64), torch.tensor(1.0, **f64))
                      .expand((Kmax, 3)).to_event(2)).numpy()
    mode_u = _unit_sites("mode_u", (Kmax, 2))
    rate_u = _unit_sites("rate_u", (Kmax, 2))
    course = None if o.goal_course is None else np.asarray(o.goal_course, dtype=float).reshape(-1, 2)
    if course is not None and course.shape[0] != params.n_goals:
        raise ValueError(f"goal_course must give one (east, north) course per goal ({params.n_goals})")
    return _FlightPlan(params=params, o=o, z=z, W=W, kind=kind, horizontal=horizontal,
                       target=_horizontal_targets(z, horizontal, S), V=V, start_u=start_u, acc=acc,
                       mode_u=mode_u, rate_u=rate_u, course=course,
                       goal_pos={int(g): i for i, g in enumerate(params.goal_index)})


def _initial_pose(fp: _FlightPlan) -> tuple[np.ndarray, float]:
    """Start position (3,) m and heading ψ (rad, from north).

    Complying: on the line from the target through w_0 (a goal: along its course), ``lead_in_s``
    before w_0 (arriving climbing / descending at a CD→CH waypoint). Non-complying: anywhere
    within 0.3 R of the field, in the altitude band.
    """
    o, W, z, start_u = fp.o, fp.W, fp.z, fp.start_u
    if z[0] >= fp.S:
        R = 0.3 * (fp.params.airspace_radius_m if np.isfinite(fp.params.airspace_radius_m) else 10000.0)
        r, th = R * np.sqrt(start_u[0]), 2 * np.pi * start_u[1]
        lo_a, hi_a = o.nc_alt_band_m
        p = np.array([r * np.sin(th), r * np.cos(th), lo_a + (hi_a - lo_a) * start_u[2]])
        return p, 2 * np.pi * start_u[3]
    w0 = W[0]
    target0 = fp.target[0]
    dh = W[target0, :2] - w0[:2]
    psi = np.arctan2(dh[0], dh[1]) if target0 != 0 and np.hypot(*dh) > 1.0 else 2 * np.pi * start_u[0]
    if fp.kind[0] == KIND_CODES[TCPKind.GOAL] and fp.course is not None:
        c0 = fp.course[int(np.flatnonzero(fp.params.goal_index == z[0])[0])]
        if np.hypot(*c0) > 0:
            psi = float(np.arctan2(c0[0], c0[1]))
    back = fp.V * o.lead_in_s
    p = np.array([w0[0] - back * np.sin(psi), w0[1] - back * np.cos(psi), W[0, 2]])
    if fp.kind[0] == KIND_CODES[TCPKind.CLIMB_DESCENT_END]:  # arrive climbing / descending
        p[2] = W[0, 2] + (start_u[1] - 0.5) * 1.6 * o.descent_max * o.lead_in_s
        p[2] = max(p[2], 0.0)
    return p, psi


def _initial_state(fp: _FlightPlan) -> _FlightState:
    """The loop's state at report 0: pose, CV / CH modes (CD toward w_0 if arriving off its altitude)."""
    p, psi = _initial_pose(fp)
    st = _FlightState(p=p, v=fp.V * np.array([np.sin(psi), np.cos(psi)]), vz=0.0)
    z, W = fp.z, fp.W
    if z[0] < fp.S and fp.kind[0] == KIND_CODES[TCPKind.CLIMB_DESCENT_END] and abs(W[0, 2] - p[2]) > 1.0:
        st.vz_cmd = float(np.sign(W[0, 2] - p[2])) * 0.8 * fp.o.descent_max
        st.z_cmd = W[0, 2]
        st.vz = st.vz_cmd
    st.leveling = st.vz_cmd != 0.0
    st.leg_limit = _leg_limit(fp, st, 0) if z[0] < fp.S else np.inf
    st.tail = int(round(fp.o.tail_s / fp.dt)) if z[-1] < fp.S else 0
    return st


def _leg_limit(fp: _FlightPlan, st: _FlightState, t_event: int) -> float:
    """Give up waypoint ``t_event`` after 3 × the straight-line time + ``leg_timeout_s`` (s)."""
    return 3.0 * float(np.hypot(*(fp.W[t_event, :2] - st.p[:2]))) / fp.V + fp.o.leg_timeout_s


def _vertical_rate(fp: _FlightPlan, st: _FlightState, z_target: float, length: float) -> float:
    """Constant vertical speed (m/s) reaching ``z_target`` along ``length`` m, ≥ 300 ft/min, within the limits."""
    o = fp.o
    rate = (z_target - st.p[2]) / max(length / fp.V, fp.dt)
    mag = float(np.clip(abs(rate), 300.0 * FPM, o.climb_max if rate > 0 else o.descent_max))
    return mag * (1.0 if z_target > st.p[2] else -1.0)


def _next_event(fp: _FlightPlan, st: _FlightState) -> None:
    """Move on to the next event (a new leg)."""
    st.e += 1
    st.leg_k = 0
    st.approached = False
    st.leveling = st.vz_cmd != 0.0
    if st.e < fp.T and fp.z[st.e] < fp.S:
        st.leg_limit = _leg_limit(fp, st, st.e)


def _steer(fp: _FlightPlan, st: _FlightState) -> tuple[np.ndarray, float, float]:
    """Horizontal mode and turn rate toward the current target (via a goal's lead point).

    Returns the vector to the steering point d (2,) m, its length (m) and the heading error
    Δψ (rad).
    """
    o, e, p = fp.o, st.e, st.p
    t_e = fp.target[e]
    h = fp.W[t_e]
    if fp.course is not None and fp.kind[t_e] == KIND_CODES[TCPKind.GOAL] and st.lead_for != t_e:
        # approach a goal along its gate course: via the lead point w_g − D c when the
        # straight line to the goal is off the course by more than goal_align
        c_g = fp.course[fp.goal_pos[fp.z[t_e]]]
        lead = h[:2] - o.goal_lead_turns * fp.r_turn * c_g
        to_goal = h[:2] - p[:2]
        off = np.arccos(np.clip(to_goal @ c_g / max(float(np.hypot(*to_goal)), 1e-9), -1.0, 1.0))
        to_lead = lead - p[:2]
        if off <= o.goal_align or (to_lead @ c_g) <= 0.0 or float(np.hypot(*to_lead)) < 1.5 * fp.V * fp.dt:
            st.lead_for = t_e  # aligned (or past the lead point): straight for the goal
        else:
            h = np.array([lead[0], lead[1], h[2]])
    d = h[:2] - p[:2]
    dist_h = float(np.hypot(*d))
    heading = np.arctan2(st.v[0], st.v[1])
    dpsi = float(wrap_pi(np.arctan2(d[0], d[1]) - heading))
    if st.mh == 0 and abs(dpsi) > o.turn_on and not (fp.horizontal[e] and dist_h < 0.5 * fp.r_turn):
        st.mh = 1  # (no new turn when about to pass a horizontal waypoint: fly-by, not a circle)
    elif st.mh == 1 and (abs(dpsi) < o.turn_off or np.sign(dpsi) != np.sign(st.omega)):
        st.mh = 0
    if st.mh == 1:
        rate = o.turn_rate_tight if dist_h < 2 * fp.r_turn else o.turn_rate
        st.omega = float(np.sign(dpsi)) * min(rate, abs(dpsi) / fp.dt)
    else:
        st.omega = 0.0
    return d, dist_h, dpsi


def _event_done(fp: _FlightPlan, st: _FlightState, d: np.ndarray, dist_h: float, dpsi: float) -> bool:
    """Whether the current complying event happens at this report (starting / ending a climb)."""
    V, dt, r_turn, e = fp.V, fp.dt, fp.r_turn, st.e
    dw = fp.W[e][:2] - st.p[:2]
    ahead = (dw @ st.v) > 0.0
    at_target = dist_h < 1.5 * V * dt or ((d @ st.v) <= 0.0 and dist_h < 2.0 * r_turn and abs(dpsi) > fp.o.turn_on)
    if fp.horizontal[e]:
        st.approached = st.approached or ahead
        # passed: at the waypoint, or it fell behind after being ahead, within a turn diameter
        return float(np.hypot(*dw)) < 1.5 * V * dt or (st.approached and not ahead
                                                         and float(np.hypot(*dw)) < 2.0 * r_turn)
    if fp.kind[e] == KIND_CODES[TCPKind.CLIMB_DESCENT_END]:
        # level-off: where the commanded altitude is reached (or, already level, when the
        # waypoint is abeam on the way to the target); at the latest at the target
        if st.vz_cmd != 0.0:
            if at_target:
                st.vz_cmd = 0.0  # not there yet at the target: level off now
            return at_target
        return st.leveling or (st.mh == 0 and not ahead) or at_target
    # climb / descent start: when its waypoint is abeam on the way to the target
    # (not while turning toward it), at the latest at the target
    done = (st.mh == 0 and not ahead) or at_target
    if done:
        st.z_cmd, length, st.z_idx = _level_off_altitude(fp.params, fp.z, fp.W, e, fp.S)
        st.vz_cmd = _vertical_rate(fp, st, st.z_cmd, length)
    return done


def _complying_step(fp: _FlightPlan, st: _FlightState) -> None:
    """Modes at one report of a complying event: steer, level off, detect the event, re-plan the rate."""
    W, e = fp.W, st.e
    d, dist_h, dpsi = _steer(fp, st)
    lag = fp.dt / (1.0 - fp.o.vz_corr)  # time constant of ż → ż_cmd: level off that early
    if st.vz_cmd != 0.0 and (st.z_cmd - st.p[2] - st.vz * lag) * st.vz_cmd <= 0.0:
        st.vz_cmd = 0.0  # the commanded altitude is reached: level off (CD→CH)
    done = _event_done(fp, st, d, dist_h, dpsi)
    if done and fp.horizontal[e] and st.vz_cmd != 0.0 and st.z_idx > e:
        # re-plan the constant rate at each waypoint passed (the turns lengthen the path)
        length = sum(float(np.hypot(*(W[i + 1, :2] - W[i, :2]))) for i in range(e, st.z_idx))
        st.vz_cmd = _vertical_rate(fp, st, st.z_cmd, length)
    st.mv = int(st.vz_cmd != 0.0)
    st.leg_k += 1
    if done or st.leg_k * fp.dt > st.leg_limit:
        if not done:
            st.skipped.append(e)
        _next_event(fp, st)


def _noncomplying_step(fp: _FlightPlan, st: _FlightState, k: int) -> None:
    """Modes at report k of a non-complying event: per-report mode chains, rates drawn at each mode entry."""
    o = fp.o
    Ph, Pv = np.asarray(o.mode_model.horizontal), np.asarray(o.mode_model.vertical)
    mh, mv = st.mh, st.mv
    mode_u, rate_u = fp.mode_u[k], fp.rate_u[k]
    new_h = int(mode_u[0] < Ph[mh, 1]) if mh == 0 else int(mode_u[0] >= Ph[1, 0])
    new_v = int(mode_u[1] < Pv[mv, 1]) if mv == 0 else int(mode_u[1] >= Pv[1, 0])
    if new_h == 1 and mh == 0:
        a, b = o.nc_turn_rate_range
        u = rate_u[0]
        st.omega = (a + (b - a) * (2 * u % 1.0)) * (1.0 if u < 0.5 else -1.0)
    if new_v == 1 and mv == 0:
        a, b = o.nc_vertical_speed_range
        u = rate_u[1]
        lo_a, hi_a = o.nc_alt_band_m
        sign = 1.0 if st.p[2] < lo_a else -1.0 if st.p[2] > hi_a else (1.0 if u < 0.5 else -1.0)
        st.vz_cmd = sign * (a + (b - a) * (2 * u % 1.0))
        st.z_cmd = np.inf * sign
    if new_v == 1 and st.p[2] < 0.5 * o.nc_alt_band_m[0] and st.vz_cmd < 0:
        new_v = 0  # no descent into the ground: level off
    if new_h == 0:
        st.omega = 0.0
    if new_v == 0:
        st.vz_cmd = 0.0
    tcp = (new_h == 1 and mh == 0) + (new_v != mv)  # CV→CT, CH→CD, CD→CH (CT→CV is no TCP)
    st.mh, st.mv = new_h, new_v
    st.nc_changes += tcp
    if st.nc_changes:
        st.nc_changes = 0
        _next_event(fp, st)


def _propagate(fp: _FlightPlan, st: _FlightState, k: int) -> None:
    """State x(k+1): linear-Gaussian given the mode and its rate (clockwise rotation by ω dt, noise)."""
    o, dt, acc = fp.o, fp.dt, fp.acc[k]
    v, vz, omega = st.v, st.vz, st.omega
    c, s_ = np.cos(omega * dt), np.sin(omega * dt)
    v_new = np.array([c * v[0] + s_ * v[1], -s_ * v[0] + c * v[1]])
    v_new += o.accel_sd * dt * acc[:2]
    vz_new = o.vz_corr * vz + (1.0 - o.vz_corr) * st.vz_cmd + o.vz_sd * acc[2]
    st.p = st.p + dt * np.array([0.5 * (v[0] + v_new[0]), 0.5 * (v[1] + v_new[1]), 0.5 * (vz + vz_new)])
    st.v, st.vz = v_new, vz_new


def _full_flight(params: DBNParameters, zs, opts: FullModelOptions):
    """Continuous layers of one flight given its sampled events z_0..z_{T−1} (module docstring).

    Guidance of a complying event of nav state s with waypoint w (the maneuver *starts* at a TCP):

    * kind CV→CT or goal (horizontal events): fly to w (standard-rate turn toward it, then
      straight); the event happens when w is passed, and the turn toward the next horizontal
      waypoint starts there;
    * kind CH→CD / CD→CH (vertical events): keep flying toward the next horizontal waypoint;
      the event happens when w is abeam; CH→CD starts a constant-rate climb / descent toward
      the altitude of the next CD→CH (else goal) waypoint, at the rate that gets there along the
      waypoint path (|ż| ≥ 300 ft/min, within the limits), CD→CH levels off. Reaching the
      target altitude early also levels off.

    Every random choice is a Pyro site: ``speed``, ``w_t`` (waypoints), ``start``, ``accel``
    (standard-normal process noise, (K_max, 3)), ``mode_u`` / ``rate_u`` (uniforms of the
    non-complying mode chains and rates, inverse-CDF transformed). The guidance loop is
    deterministic given them: per report, record x(k), set the modes (:func:`_complying_step`,
    :func:`_noncomplying_step`, straight and level past the last waypoint), then
    :func:`_propagate`.
    """
    fp = _flight_plan(params, zs, opts)
    st = _initial_state(fp)
    Kmax, T, S = int(opts.max_reports), fp.T, fp.S
    rec = {k: np.empty(Kmax) for k in ("e", "n", "u", "ve", "vn", "vu", "omega")}
    ev_of = np.empty(Kmax, np.int64)
    k = 0
    while k < Kmax and (st.e < T or st.tail > 0):
        rec["e"][k], rec["n"][k], rec["u"][k] = st.p
        rec["ve"][k], rec["vn"][k], rec["vu"][k] = st.v[0], st.v[1], st.vz
        ev_of[k] = min(st.e, T - 1)
        if st.e >= T:  # past the last waypoint: straight on, at the altitude reached
            st.tail -= 1
            st.omega, st.vz_cmd = 0.0, 0.0
        elif fp.z[st.e] < S:
            _complying_step(fp, st)
        else:
            _noncomplying_step(fp, st, k)
        rec["omega"][k] = st.omega
        _propagate(fp, st, k)
        k += 1
    out = {c: a[:k].copy() for c, a in rec.items()}
    out["event"] = ev_of[:k].copy()
    out["z"] = fp.z
    out["waypoints"] = fp.W
    out["speed"] = fp.V
    out["skipped"] = st.skipped
    out["t"] = fp.dt * np.arange(k)
    return out


def goal_courses(params: DBNParameters, airport) -> tuple:
    """Gate course (east, north) of each goal of ``params`` (``goal_index`` order) at ``airport``.

    Threshold: the landing direction of its runway end; 45° entry point: the downwind direction
    (the opposite). A goal the airport does not list gets (0, 0) (flown to directly). The
    directions of the goal-event gates (:class:`hier_intent.inference.extraction.GoalEventRules`),
    used as :attr:`FullModelOptions.goal_course`.

    Parameters
    ----------
    params : DBNParameters
    airport : Airport

    Returns
    -------
    tuple of (east, north)
        One unit vector (or (0, 0)) per goal.
    """
    by_name = {g.name: g for g in airport.goal_states()}
    out = []
    for gi in params.goal_index:
        g = by_name.get(params.state_names[gi])
        if g is None:
            out.append((0.0, 0.0))
            continue
        dvec = np.asarray(airport.runway_end(g.runway_end).direction, dtype=float)
        dvec = dvec if g.kind == "threshold" else -dvec
        out.append((float(dvec[0]), float(dvec[1])))
    return tuple(out)


def _sampling_setup(params: DBNParameters, n_flights: int, rng, airport, dt: float, max_events: int,
                    error_model: ADSBErrorModel | None, options: FullModelOptions | None, behavior: str | None):
    """Check :func:`sample_flights`' arguments; the (conditioned) parameters, error model, options and field elevation."""
    import dataclasses

    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    if int(n_flights) < 1 or int(max_events) < 1:
        raise ValueError("n_flights and max_events must be ≥ 1")
    em = ADSBErrorModel() if error_model is None else error_model
    if not np.isclose(dt, em.report_period_s):
        raise ValueError(f"dt = {dt} s must equal the error model's report period {em.report_period_s} s")
    o = dataclasses.replace(options or FullModelOptions(), dt=float(dt))
    if behavior is not None:
        if behavior not in BEHAVIORS:
            raise ValueError(f"behavior must be one of {BEHAVIORS}")
        b = BEHAVIORS.index(behavior)
        params = dataclasses.replace(params, behavior_prior=np.eye(2)[b], behavior_transition=np.eye(2))
    ap = airport if airport is not None else (params.airport or None)
    if isinstance(ap, str):
        from .airports import load_airport
        ap = load_airport(ap)
    if ap is not None and o.goal_course is None:
        o = dataclasses.replace(o, goal_course=goal_courses(params, ap))
    elevation = float(ap.elevation_m) if ap is not None else 0.0
    return params, em, o, elevation


def _event_goals(params: DBNParameters, z: np.ndarray) -> np.ndarray:
    """Goal of each event: index of the first complying goal state of its complying run (``n_goals``: none)."""
    S = params.n_states
    goal_of = np.full(len(z), params.n_goals, np.int64)
    nxt = params.n_goals
    for t in range(len(z) - 1, -1, -1):
        if z[t] >= S:
            nxt = params.n_goals
        elif z[t] in params.goal_index:
            nxt = int(np.flatnonzero(params.goal_index == z[t])[0])
        goal_of[t] = nxt
    return goal_of


def _flight_tables(params: DBNParameters, fl: dict, fid: str, i: int, em: ADSBErrorModel, elevation: float):
    """One sampled flight ``fl`` (:func:`_full_flight`) as reports, its true trajectory and the DBN labels.

    The ADS-B reports are measured here (:func:`hier_intent.measurement.measure_batch`, draws
    recorded as Pyro sites ``adsb{i}_*``).
    """
    from .measurement import REPORT_COLUMNS, measure_batch
    from .simulator.trajectory import TrueTrajectory

    S = params.n_states
    K = len(fl["t"])
    pos = np.column_stack([fl["e"], fl["n"], fl["u"]])
    vel = np.column_stack([fl["ve"], fl["vn"]])
    y = measure_batch(_PyroDraws(f"adsb{i}_"), pos[:, None, :], vel[:, None, :], em, elevation)
    reports = pd.DataFrame({"flight_id": np.full(K, fid, dtype=object), "t": fl["t"],
                            **{c: y[c][:, 0] for c in REPORT_COLUMNS[2:]}})
    ev = fl["event"]
    zk = fl["z"][ev]
    goal_of = _event_goals(params, fl["z"])
    speed = np.hypot(fl["ve"], fl["vn"])
    beh = Behavior.COMPLYING if np.all(zk < S) else Behavior.NON_COMPLYING
    traj = TrueTrajectory(flight_id=fid, t=fl["t"], east=fl["e"], north=fl["n"], alt=fl["u"],
                          v_east=fl["ve"], v_north=fl["vn"], v_up=fl["vu"], airspeed=speed,
                          heading=np.mod(np.arctan2(fl["ve"], fl["vn"]), 2 * np.pi),
                          turn_rate=fl["omega"], on_ground=np.zeros(K, bool), behavior=beh,
                          operation="dbn", runway=None)
    labels = pd.DataFrame({
        "behavior": np.where(zk < S, BEHAVIORS[0], BEHAVIORS[1]).astype(object),
        "goal": np.array([params.goal_names[g] for g in goal_of[ev]], dtype=object),
        "dbn_event": ev, "dbn_nav_state": np.where(zk < S, zk, -1), "dbn_goal_index": goal_of[ev],
        "dbn_skipped": np.isin(ev, fl["skipped"])})
    return reports, traj, labels


def sample_flights(params: DBNParameters, n_flights: int, rng: np.random.Generator, *, airport=None, dt: float = 1.0,
                   max_events: int = 16, error_model: ADSBErrorModel | None = None,
                   options: FullModelOptions | None = None, id_prefix: str = "dbn",
                   behavior: str | None = None, prior=None, context=None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Sample flights from the full DBN (:func:`dbn_model` with ``full=True``): reports and truth.

    Per flight: T = ``max_events`` discrete events, the flight truncated after its first
    complying goal; the continuous layers (:class:`FullModelOptions`) and the ADS-B reports
    (:func:`hier_intent.measurement.measure_batch`, its draws recorded as Pyro sites).

    Parameters
    ----------
    params : DBNParameters
    n_flights : int
    rng : numpy.random.Generator
        One seed is drawn from it for torch (``torch.random.fork_rng``: torch's global state is
        unchanged afterwards).
    airport : Airport or str, optional
        Field elevation for the altitude quantisation (default ``params.airport``; elevation 0 if none).
    dt : float, s
        Report period (must equal the error model's, 1 s).
    max_events : int
    error_model : ADSBErrorModel, optional
    options : FullModelOptions, optional
    id_prefix : str
        Flight ids ``f"{id_prefix}-{i:04d}"``.
    behavior : {"complying", "non-complying"}, optional
        Condition every flight's behaviour chain to stay at this value (``poutine.condition`` is
        not needed: the behaviour prior and chain are replaced by a point mass).
    prior : hier_intent.priors.ContextPrior, optional
    context : (N, F), optional
        Each flight's context features: flight i is drawn from :func:`dbn_model` with
        ``context[i]`` as its observed covariate (module docstring, "Context").

    Returns
    -------
    reports : DataFrame
        :data:`hier_intent.measurement.REPORT_COLUMNS`.
    truth : DataFrame
        :data:`hier_intent.simulator.trajectory.TRUTH_COLUMNS` (``behavior`` and ``goal`` per
        report: the current event's behaviour and the goal its leg ends at), plus ``dbn_event``
        (event index), ``dbn_nav_state`` (the state flown to, −1 non-complying), ``dbn_goal_index``
        (index into ``params.goal_names``) and ``dbn_skipped`` (waypoint given up).
    """
    import pyro
    import torch

    from .measurement import REPORT_COLUMNS
    from .simulator.trajectory import truth_frame

    params, em, o, elevation = _sampling_setup(params, n_flights, rng, airport, dt, max_events, error_model,
                                               options, behavior)
    X = _flight_rows(context, int(n_flights), prior)
    X = None if X is None else np.atleast_2d(X)
    seed = int(rng.integers(2**63 - 1))
    reports, trajs, labels = [], [], []
    with torch.random.fork_rng(devices=[]), pyro.get_param_store().scope():
        torch.manual_seed(seed)
        for i in range(int(n_flights)):
            fl = dbn_model(params, T=int(max_events), full=True, full_options=o, prior=prior,
                           context=None if X is None else X[i])
            r, tr, lab = _flight_tables(params, fl, f"{id_prefix}-{i:04d}", i, em, elevation)
            reports.append(r)
            trajs.append(tr)
            labels.append(lab)
    truth = truth_frame(trajs)
    ex = pd.concat(labels, ignore_index=True)
    for c in ("behavior", "goal", "dbn_event", "dbn_nav_state", "dbn_goal_index", "dbn_skipped"):
        truth[c] = ex[c].to_numpy()
    return pd.concat(reports, ignore_index=True)[list(REPORT_COLUMNS)], truth
