"""Navigation-state matching, previous-state filter and next-state likelihood (thesis §5.2.1–5.2.3).

Everything is batched: a leading axis of N aircraft (or M mode change points) against the S
navigation states of a :class:`hier_intent.navigation.NavigationModel`, with no Python loop over
states or aircraft. Likelihoods are carried as logarithms, so nothing underflows.

* :func:`match_states` — alg. 2 on each MCP: among the states of the MCP's kind, maximise
  Q0(s | y_m) = ℓ_h ℓ_v, ℓ = exp(−Δx² / (2σ²)) (eqs. 5.2–5.4). The one implementation of the
  rule: online through :func:`match_navigation_states` (with the model's gate ``log_q0_min``),
  offline through :func:`hier_intent.inference.extraction.label_mcps` (the learner's labels,
  :data:`NO_GATE`).
* :func:`previous_state_step` — the forward filter on each matched MCP (eq. 5.5, through
  :func:`hier_intent.inference.hmm.forward_filter_step`); the first observation of a history starts from
  the matching probabilities Q0 (thesis §5.2.2).
* :func:`goal_crossings` — goal events (:class:`GoalEventRules`): the estimated track crosses a
  goal state's gate between two consecutive estimates. The one implementation of the rule:
  online, batched over aircraft (the tracker), and offline over the report pairs of a whole
  track (:func:`hier_intent.inference.extraction.detect_goal_events`, the learner's MCP
  extraction); they are observations of the goal states like matched MCPs.
* :func:`next_state_likelihood` — Q1(s | x̂, m̂) = max(Q_dir, Q_dist) (eqs. 5.6–5.16) with the
  bearing term (eqs. 5.12–5.14, turn-direction rule in CT mode), the flight-path-angle term
  (eqs. 5.9–5.11, σ_γ by the cosine rule) and the distance term (eqs. 5.15–5.16);
  :func:`next_state_distribution` normalises it (eq. 5.17).

Angles: heading ψ clockwise from north; relative bearing Δψ = wrap(bearing − ψ) ∈ [−π, π)
(positive: the state is to the right); turn rate ψ̇ > 0 for a right (clockwise) turn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hier_intent.airports import Airport
from hier_intent.model import KIND_CODES, HorizontalMode, TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.units import DEG, FT, wrap_pi

from .hmm import forward_filter_step

__all__ = [
    "KIND_CODES",
    "NO_KIND",
    "ModelArrays",
    "Kinematics",
    "kinematics_from_estimates",
    "MatchResult",
    "match_states",
    "match_navigation_states",
    "LOG_Q0_MIN",
    "NO_GATE",
    "MATCH_GATE_KEY",
    "match_gate_log_q0",
    "with_match_gate",
    "NO_HISTORY_KEY",
    "START_STATES_KEY",
    "start_state_mask",
    "ENTRY_POINTS_KEY",
    "at_entry_point",
    "DIST_SD_MAX_KEY",
    "distance_var_h",
    "with_inference_settings",
    "PreviousStateUpdate",
    "previous_state_step",
    "NextStateLikelihood",
    "bearing_log_likelihood",
    "flight_path_angle_sd",
    "next_state_likelihood",
    "next_state_distribution",
    "log_normalise",
    "GoalEventRules",
    "GoalGate",
    "goal_gates",
    "GateArrays",
    "GateCrossings",
    "separated",
    "goal_crossings",
]

#: Code of an MCP that is not a navigation state (CT→CV).
NO_KIND = -1

#: Smallest log Q0 that counts as a match (a design choice): the thesis's alg. 2 keeps a state only when
#: Q0 > Q_max = 0; in double precision exp(−Δ²/2σ²) is 0 below the smallest normal number, so
#: the thesis's matcher returns "none" beyond ≈ 37.6 σ. Computed here in log space, the same
#: gate is stated explicitly (log of the smallest normal double, −708.4).
LOG_Q0_MIN = float(np.log(np.finfo(float).tiny))

#: ``log_q0_min`` of alg. 2 without a gate: every state of the MCP's kind can match, however
#: far (the learner's offline labels, :func:`hier_intent.inference.extraction.label_mcps`); "none"
#: only when the model has no state of the kind.
NO_GATE = -np.inf

#: Key of the model file's ``learner`` record that holds the matching gate g (in standard
#: deviations): an MCP "fits" a state only within g σ (log Q0 ≥ −g²/2). Absent: the thesis's gate,
#: :data:`LOG_Q0_MIN`.
MATCH_GATE_KEY = "match_gate_sigma"


def match_gate_log_q0(gate_sigma) -> float:
    """log Q0 threshold of a matching gate of ``gate_sigma`` standard deviations (None: thesis).

    Extension (a design choice) (docs/navigation_model.md, "matching gate"): alg. 2 keeps any state with
    Q0 > 0, so with states of km-size spreads every maneuver of a random flight matches some
    state and its history survives; with a gate, an MCP farther than g σ (Mahalanobis distance
    over ℓ_h ℓ_v, eq. 5.3: Δh²/σ_h² + Δz²/σ_v² > g²) from every state of its kind matches none,
    does not fit, and rejects the navigation history (alg. 4).
    """
    if gate_sigma is None:
        return LOG_Q0_MIN
    g = float(gate_sigma)
    if not (g > 0 and np.isfinite(g)):
        raise ValueError(f"the matching gate must be a finite number of σ > 0, got {gate_sigma}")
    return max(-0.5 * g * g, LOG_Q0_MIN)


#: Key of the model file's ``learner`` record that switches on alg. 4's k_man = 0 while there
#: is no valid navigation history (:func:`hier_intent.inference.classifier.effective_k_man`). Absent: False
#: (k_man reset only at a rejection), unless :class:`hier_intent.inference.classifier.ClassifierParams` says.
NO_HISTORY_KEY = "no_history_resets"


#: Key of the model file's ``learner`` record that holds the learned track-start points
#: (``{"mean_m": [[e, n, u]…], "var_h_m2": […], "var_v_m2": […], "gate_sigma": g}``, written by
#: :class:`hier_intent.learning.navigation_learner.NavigationModelLearner` ``entry_points``; :func:`at_entry_point`).
#: Absent: the start-of-track pseudo-observation applies wherever a track starts.
ENTRY_POINTS_KEY = "entry_points"


def _entry_arrays(rec) -> tuple | None:
    """(means (E, 3) m, var_h (E,) m², var_v (E,) m², g) of a learner record's entry points, or None."""
    if not rec:
        return None
    try:
        mu = np.asarray(rec["mean_m"], float).reshape(-1, 3)
        vh, vv = np.asarray(rec["var_h_m2"], float), np.asarray(rec["var_v_m2"], float)
        g = float(rec["gate_sigma"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"malformed {ENTRY_POINTS_KEY!r} record in the model file: {exc}") from None
    if not (len(mu) >= 1 and vh.shape == vv.shape == (len(mu),) and np.all(vh > 0) and np.all(vv > 0) and g > 0
            and np.all(np.isfinite(mu))):
        raise ValueError(f"malformed {ENTRY_POINTS_KEY!r} record in the model file")
    return mu, vh, vv, g


def at_entry_point(ma: "ModelArrays", position) -> np.ndarray:
    """(B,) bool: the position (B, 3) m lies within g σ of a learned entry point,
    Δh²/σ_h² + Δz²/σ_v² ≤ g² (per-plane Gaussian distances as alg. 2's Q0); all True when the model
    has none. NaN positions → False."""
    x = np.asarray(position, float).reshape(-1, 3)
    if ma.entry is None:
        return np.ones(len(x), bool)
    mu, vh, vv, g = ma.entry
    dh2 = (x[:, None, 0] - mu[None, :, 0]) ** 2 + (x[:, None, 1] - mu[None, :, 1]) ** 2
    dz2 = (x[:, None, 2] - mu[None, :, 2]) ** 2
    d2 = dh2 / vh[None, :] + dz2 / vv[None, :]  # squared Mahalanobis distance per entry point
    with np.errstate(invalid="ignore"):
        return np.any(d2 <= g * g, axis=1)


#: Key of the model file's ``learner`` record that holds π_start, the smallest initial
#: probability π0(s) of a state a track may start towards (:func:`start_state_mask`). Absent:
#: no start-of-track pseudo-observation (the thesis's alg. 4: no history → not complying).
START_STATES_KEY = "start_state_min"


def start_state_mask(initial, pi_start) -> np.ndarray | None:
    """The start states {s : π0(s) ≥ π_start} (None: the option is off).

    Extension (a design choice) (docs/behavior_classifier.md, "start of track"): an aircraft that has
    observed no navigation state since its track started is at the start of the chain, so its
    next state s(1) is the chain's first state, distributed as π0 (NavigationModel.initial, the
    HMM's initial distribution); alg. 3 then takes ŝ(1) (eq. 5.24) among the states with
    π0(s) ≥ π_start, as it takes it among the states reachable from ŝ(0) with a history.

    Parameters
    ----------
    initial : (S,)
        π0.
    pi_start : float or None
        In (0, 1].
    """
    if pi_start is None:
        return None
    p = float(pi_start)
    if not (0.0 < p <= 1.0):
        raise ValueError(f"the start-state probability must lie in (0, 1], got {pi_start}")
    return np.asarray(initial, float) >= p


#: Key of the model file's ``learner`` record that holds σ_d,max (m), the ceiling of the
#: horizontal s.d. in Q1's distance term (:func:`distance_var_h`). Absent: the states' σ_h.
DIST_SD_MAX_KEY = "q_dist_sd_max_m"


def distance_var_h(var_h, sd_max) -> np.ndarray:
    """Horizontal variances of Q1's distance term (eq. 5.16): min(σ_h², σ_d,max²) per state.

    Extension (a design choice) (docs/navigation_model.md, "distance-term ceiling"): with learned TCP
    states of km-size spreads (median σ_h ≈ 880 m), ℓ_dist = exp(−d² / (2σ_h²)) is large for any
    aircraft within a km of a state, so most random reports that pass alg. 3 with a history
    pass on the distance term of a nearby climb/descent state. The ceiling narrows only that
    term; matching (eq. 5.3) and the bearing term (eq. 5.14) keep σ_h. None: σ_h² (the thesis).

    Parameters
    ----------
    var_h : (S,) m²
    sd_max : float or None, m
    """
    v = np.asarray(var_h, float)
    if sd_max is None:
        return v
    c = float(sd_max)
    if not (c > 0 and np.isfinite(c)):
        raise ValueError(f"the distance-term s.d. ceiling must be a finite number of metres > 0, got {sd_max}")
    return np.minimum(v, c * c)


def with_inference_settings(model: NavigationModel, match_gate_sigma=None, no_history_resets=None, *,
                            start_state_min=None, q_dist_sd_max_m=None) -> NavigationModel:
    """A copy of ``model`` whose ``learner`` record carries the online-inference settings.

    Parameters
    ----------
    model : NavigationModel
    match_gate_sigma : float or None
        :data:`MATCH_GATE_KEY` (None: removed, the thesis's alg. 2).
    no_history_resets : bool or None
        :data:`NO_HISTORY_KEY` (None: removed).
    start_state_min : float or None
        :data:`START_STATES_KEY` (None: removed, no start-of-track pseudo-observation).
    q_dist_sd_max_m : float or None
        :data:`DIST_SD_MAX_KEY` (None: removed, Q1's distance term with the states' σ_h).
    """
    from dataclasses import replace

    rec = dict(model.learner) if isinstance(model.learner, dict) else {}
    for key, val in ((MATCH_GATE_KEY, match_gate_sigma), (NO_HISTORY_KEY, no_history_resets),
                     (START_STATES_KEY, start_state_min), (DIST_SD_MAX_KEY, q_dist_sd_max_m)):
        if val is None:
            rec.pop(key, None)
        elif key == MATCH_GATE_KEY:
            match_gate_log_q0(val)  # validate
            rec[key] = float(val)
        elif key == START_STATES_KEY:
            start_state_mask(np.zeros(1), val)
            rec[key] = float(val)
        elif key == DIST_SD_MAX_KEY:
            distance_var_h(np.zeros(1), val)
            rec[key] = float(val)
        else:
            rec[key] = bool(val)
    return replace(model, learner=rec)


def with_match_gate(model: NavigationModel, gate_sigma) -> NavigationModel:
    """A copy of ``model`` with the matching gate ``gate_sigma`` (other settings kept)."""
    from .config import MatchingConfig

    m = MatchingConfig.from_model(model)
    return with_inference_settings(model, gate_sigma, m.no_history_resets, start_state_min=m.start_state_min,
                                   q_dist_sd_max_m=m.q_dist_sd_max_m)


@dataclass(frozen=True, eq=False)
class ModelArrays:
    """Dense arrays of a navigation model for batched inference (built once per model).

    Attributes
    ----------
    model : NavigationModel
    means : (S, 3) m
        State means (ENU).
    var_h, var_v : (S,) m²
        Horizontal (per axis) and vertical variances; ``sd_h``, ``sd_v`` their square roots.
    kind : (S,) int8
        :data:`KIND_CODES`.
    P : (S, S)
        Transitions, ``P[i, j] = p(next = j | now = i)`` (dense).
    reach : (S, S) bool
        ``P > 0``: j ∈ A(s_i).
    terminal : (S,) bool
        States with a self-transition (``P[i, i] > 0``): a path stops there (alg. 5).
    O : (S, S)
        Observation model ``O[j, k] = φ_j(k)`` (dense).
    goals : (G,) int
        Goal-state indices.
    names : tuple of str
    step : (S, S) m
        3-D distance between state means, |s_i − s_j| (eq. 5.33).
    log_q0_min : float
        Matching gate of alg. 2 (:func:`match_gate_log_q0` of the model's ``learner``
        ``match_gate_sigma``; :data:`LOG_Q0_MIN` without one).
    no_history_resets : bool
        The model's ``learner`` ``no_history_resets`` (False without one): alg. 4's k_man = 0
        while there is no valid history, unless the classifier parameters say otherwise.
    start : (S,) bool or None
        Start states of the start-of-track pseudo-observation (:func:`start_state_mask` of
        ``learner`` ``start_state_min``; None without one: the thesis).
    dist_var_h : (S,) m² or None
        Horizontal variances of Q1's distance term (:func:`distance_var_h` of ``learner``
        ``q_dist_sd_max_m``); None: ``var_h`` (the thesis).
    entry : tuple or None
        Learned track-start points (:data:`ENTRY_POINTS_KEY`, :func:`at_entry_point`); None: none.
    """

    model: NavigationModel
    means: np.ndarray
    var_h: np.ndarray
    var_v: np.ndarray
    sd_h: np.ndarray
    sd_v: np.ndarray
    kind: np.ndarray
    P: np.ndarray
    reach: np.ndarray
    terminal: np.ndarray
    O: np.ndarray
    goals: np.ndarray
    names: tuple
    step: np.ndarray
    log_q0_min: float = LOG_Q0_MIN
    no_history_resets: bool = False
    start: np.ndarray | None = None
    dist_var_h: np.ndarray | None = None
    entry: tuple | None = None

    @classmethod
    def from_model(cls, model: NavigationModel, matching=None) -> "ModelArrays":
        """Arrays of ``model`` with the online-inference settings ``matching``
        (:class:`hier_intent.inference.config.MatchingConfig`; None: what the model file records,
        :meth:`~hier_intent.inference.config.MatchingConfig.from_model`)."""
        if isinstance(model, ModelArrays) and matching is None:
            return model
        if isinstance(model, ModelArrays):
            model = model.model
        if not isinstance(model, NavigationModel):
            raise ValueError(f"expected a NavigationModel, got {type(model).__name__}")
        means = model.means
        var_h, var_v = model.var_h, model.var_v
        P = model.transitions.toarray()
        diff = means[:, None, :] - means[None, :, :]
        if matching is None:
            from .config import MatchingConfig

            matching = MatchingConfig.from_model(model)
        return cls(model=model, means=means, var_h=var_h, var_v=var_v, sd_h=np.sqrt(var_h),
                   sd_v=np.sqrt(var_v), kind=np.array([KIND_CODES[k] for k in model.kinds], np.int8),
                   P=P, reach=P > 0, terminal=np.diag(P) > 0, O=model.observation.toarray(),
                   goals=np.asarray(model.goal_states, np.int64),
                   names=tuple(s.name or f"s{s.index}" for s in model.states),
                   step=np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)),
                   log_q0_min=match_gate_log_q0(matching.match_gate_sigma),
                   no_history_resets=matching.no_history_resets,
                   start=start_state_mask(model.initial, matching.start_state_min),
                   dist_var_h=(None if matching.q_dist_sd_max_m is None
                               else distance_var_h(var_h, matching.q_dist_sd_max_m)),
                   entry=_entry_arrays(matching.entry_points))

    @property
    def n_states(self) -> int:
        return int(self.means.shape[0])


@dataclass
class Kinematics:
    """Current state and mode of N aircraft, as the intent layer uses them (thesis eqs. 2.8–2.10).

    Attributes
    ----------
    position : (N, 3) m
        [east, north, up].
    velocity : (N, 3) m/s
        [v_east, v_north, v_up].
    speed : (N,) m/s
        V = sqrt(ξ̇² + η̇²) (eq. 2.8).
    heading : (N,) rad
        ψ = atan2(ξ̇, η̇), clockwise from north (eq. 2.9).
    turn_rate : (N,) rad/s
        ψ̇ = (η̇ ξ̈ − ξ̇ η̈) / V², > 0 turning right.
    gamma : (N,) rad
        Flight path angle γ = atan(ż / V) (eq. 2.10).
    mode_h, mode_v : (N,) int8
        Estimated (CUSUM steady-state) modes: CV/CT, CH/CD codes.
    """

    position: np.ndarray
    velocity: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    turn_rate: np.ndarray
    gamma: np.ndarray
    mode_h: np.ndarray
    mode_v: np.ndarray

    def __len__(self) -> int:
        return int(self.position.shape[0])

    def take(self, idx) -> "Kinematics":
        """The aircraft ``idx`` (index array or mask)."""
        return Kinematics(*(getattr(self, f)[idx] for f in
                            ("position", "velocity", "speed", "heading", "turn_rate", "gamma",
                             "mode_h", "mode_v")))


def kinematics_from_estimates(x_h, x_v, mode_h, mode_v) -> Kinematics:
    """Kinematics from combined IMM estimates.

    Parameters
    ----------
    x_h : (N, 6)
        [ξ, ξ̇, ξ̈, η, η̇, η̈] (m, m/s, m/s²).
    x_v : (N, 2)
        [z, ż].
    mode_h, mode_v : (N,) int
        CUSUM steady-state modes.

    Returns
    -------
    Kinematics
        A stationary aircraft (V = 0) gets heading 0 (north) and turn rate 0.
    """
    x_h = np.asarray(x_h, float)
    x_v = np.asarray(x_v, float)
    ve, vn, ae, an = x_h[:, 1], x_h[:, 4], x_h[:, 2], x_h[:, 5]
    v2 = ve * ve + vn * vn
    speed = np.sqrt(v2)
    heading = np.arctan2(ve, vn) % (2.0 * np.pi)
    turn_rate = np.divide(vn * ae - ve * an, v2, out=np.zeros_like(v2), where=v2 > 0)  # dψ/dt
    return Kinematics(position=np.column_stack([x_h[:, 0], x_h[:, 3], x_v[:, 0]]),
                      velocity=np.column_stack([ve, vn, x_v[:, 1]]), speed=speed, heading=heading,
                      turn_rate=turn_rate, gamma=np.arctan2(x_v[:, 1], speed),
                      mode_h=np.asarray(mode_h, np.int8), mode_v=np.asarray(mode_v, np.int8))


def _sq_ratio(num2, sd):
    """num² / (2 sd²) with the limits of a zero sd: 0 where num = 0, +inf otherwise."""
    den = 2.0 * sd * sd
    out = np.where(num2 > 0, np.inf, 0.0)
    np.divide(num2, den, out=out, where=den > 0)
    return out


# ================================================================== alg. 2: matching
@dataclass
class MatchResult:
    """Alg. 2 on M mode change points.

    Attributes
    ----------
    state : (M,) int64
        y_s(0) = argmax_s Q0(s | y_m) over states of the MCP's kind (eq. 5.4); −1 = none.
    log_q0 : (M, S)
        log Q0(s | y_m) (eqs. 5.2–5.3); −inf for states of another kind.
    """

    state: np.ndarray
    log_q0: np.ndarray

    @property
    def matched(self) -> np.ndarray:
        return self.state >= 0


def match_states(means, var_h, var_v, state_kind, position, kind, log_q0_min: float = LOG_Q0_MIN) -> MatchResult:
    """Navigation-state matching (thesis alg. 2, eqs. 5.2–5.4) on state arrays, batched over MCPs.

    y_s(0) = argmax over the states s of the MCP's kind of
    log Q0(s | y_m) = −|Δx_h|² / (2 σ_h²(s)) − Δz² / (2 σ_v²(s)) (eq. 5.3 in log space, so that no
    MCP is lost to underflow); ties go to the lower index. The match counts only if its
    log Q0 ≥ ``log_q0_min`` (the gate); "none" (−1) also where the model has no state of the
    kind, and for a non-finite position.

    Parameters
    ----------
    means : (S, 3) m
        State means (ENU).
    var_h, var_v : (S,) m²
        Horizontal (per axis) and vertical variances σ_h², σ_v².
    state_kind : (S,) int
        :data:`KIND_CODES` of the states.
    position : (M, 3) m
        ENU position of each MCP at its change time k_c.
    kind : (M,) int
        :data:`KIND_CODES` of each MCP (``NO_KIND`` for CT→CV: never matched).
    log_q0_min : float
        The gate: :data:`LOG_Q0_MIN` (the thesis in double precision), a model's
        :func:`match_gate_log_q0`, or :data:`NO_GATE`.

    Returns
    -------
    MatchResult
    """
    means = np.asarray(means, float).reshape(-1, 3)
    pos = np.asarray(position, float).reshape(-1, 3)
    kind = np.asarray(kind).reshape(-1)
    d = means[None, :, :] - pos[:, None, :]
    dh2 = d[..., 0] ** 2 + d[..., 1] ** 2
    log_q0 = -dh2 / (2.0 * np.asarray(var_h, float)) - d[..., 2] ** 2 / (2.0 * np.asarray(var_v, float))  # eq. 5.3
    log_q0 = np.where(np.asarray(state_kind)[None, :] == kind[:, None], log_q0, -np.inf)  # alg. 2 line 4
    if log_q0.shape[1] == 0:
        return MatchResult(np.full(len(pos), -1, np.int64), log_q0)
    best = np.argmax(log_q0, axis=1)
    lq = log_q0[np.arange(len(pos)), best]
    ok = (lq > -np.inf) & (lq >= log_q0_min)  # NaN (no position) fails both
    return MatchResult(np.where(ok, best, -1).astype(np.int64), log_q0)


def match_navigation_states(ma: ModelArrays, position, kind, log_q0_min: float | None = None) -> MatchResult:
    """Navigation-state matching (thesis alg. 2, eqs. 5.2–5.4) against a model: :func:`match_states`.

    Parameters
    ----------
    ma : ModelArrays
    position : (M, 3) m
        ENU position of each MCP at its change time k_c.
    kind : (M,) int
        :data:`KIND_CODES` of each MCP (``NO_KIND`` for CT→CV: never matched).
    log_q0_min : float, optional
        A state matches only if log Q0 ≥ this (default ``ma.log_q0_min``: the model's matching
        gate, else :data:`LOG_Q0_MIN`; :data:`NO_GATE`: none).

    Returns
    -------
    MatchResult
    """
    gate = ma.log_q0_min if log_q0_min is None else log_q0_min
    return match_states(ma.means, ma.var_h, ma.var_v, ma.kind, position, kind, gate)


def log_normalise(log_w, axis=-1):
    """Normalise log-weights along ``axis``: returns (log p, log Σ w); rows of all −inf stay −inf."""
    log_w = np.asarray(log_w, float)
    m = np.max(log_w, axis=axis, keepdims=True)
    finite = np.isfinite(m)
    m0 = np.where(finite, m, 0.0)
    with np.errstate(divide="ignore"):
        lse = np.log(np.sum(np.exp(log_w - m0), axis=axis, keepdims=True)) + m0
    lse = np.where(finite, lse, -np.inf)
    out = np.where(finite, log_w - np.where(finite, lse, 0.0), -np.inf)
    return out, np.squeeze(lse, axis=axis)


# ================================================================== eq. 5.5: previous state
@dataclass
class PreviousStateUpdate:
    """Result of :func:`previous_state_step` for the aircraft that observed a navigation state.

    Attributes
    ----------
    belief : (M, S)
        p(s(0) = s_j | Y) after the observation; zeros where it does not fit.
    fits : (M,) bool
        False when the MCP matched no state or every entry of eq. 5.5 is 0 (the maneuver does
        not fit the model, thesis §5.2.2): the caller rejects the history (alg. 4).
    log_norm : (M,)
        log p(y | past) of the forward step (log Σ_j φ_j(y) / S for a fresh history, −inf where it
        does not fit).
    """

    belief: np.ndarray
    fits: np.ndarray
    log_norm: np.ndarray


def previous_state_step(ma: ModelArrays, belief, has_history, match: MatchResult) -> PreviousStateUpdate:
    """Forward filter on matched MCPs (thesis eq. 5.5), batched.

    p(s(0) = s_j | Y) ∝ φ_j(y_s(0)) Σ_i π_ij p(s(−1) = s_i | Y). Without a history (no MCP yet
    or rejected) the belief starts from the state matching (§5.2.2: "initial distribution given by
    the state matching probability"): the matched label seen through the observation model,
    p(s(q) = s_j) ∝ φ_j(y_s(q)) — the forward algorithm's initialisation with a uniform prior
    [reading]. (Spreading it as Q0(s | y_m) over every state of the kind would give every state
    a tiny but non-zero mass, so no later maneuver could ever fail to fit, and alg. 4 would never
    reject a history.)

    Parameters
    ----------
    ma : ModelArrays
    belief : (M, S)
        p(s(−1) | Y) of each aircraft (ignored where ``has_history`` is False).
    has_history : (M,) bool
    match : MatchResult
        Alg. 2 on the M MCPs (one per aircraft row).

    Returns
    -------
    PreviousStateUpdate
    """
    belief = np.asarray(belief, float)
    has_history = np.asarray(has_history, bool)
    M, S = belief.shape
    out = np.zeros((M, S))
    log_norm = np.zeros(M)
    matched = match.matched
    cont = has_history & matched
    if cont.any():
        lik = ma.O[:, match.state[cont]].T  # φ_j(y), (m, S)
        post, ln = forward_filter_step(belief[cont], ma.P, lik)
        out[cont] = post
        log_norm[cont] = ln
    fresh = ~has_history & matched
    if fresh.any():
        lik = ma.O[:, match.state[fresh]].T  # φ_j(y_s(q))
        z = lik.sum(axis=1, keepdims=True)
        out[fresh] = np.divide(lik, z, out=np.zeros_like(lik), where=z > 0)
        with np.errstate(divide="ignore"):
            log_norm[fresh] = np.log(z[:, 0] / S)
    log_norm[~matched] = -np.inf
    fits = matched & (out.max(axis=1) > 0) if S else np.zeros(M, bool)
    return PreviousStateUpdate(out, fits, log_norm)


# ================================================================== eqs. 5.6–5.18: next state
@dataclass
class NextStateLikelihood:
    """Q1 and its parts for N aircraft × S states (logarithms).

    Attributes
    ----------
    log_q1 : (N, S)
        log Q1 = max(log Q_dir, log Q_dist) (eq. 5.6), unnormalised.
    log_q_dir, log_q_dist : (N, S)
        eqs. 5.7 and 5.8.
    log_l_dir_h, log_l_dir_v : (N, S)
        Bearing (eq. 5.13) and flight-path-angle (eq. 5.10) terms.
    delta_psi : (N, S) rad
        Relative bearing Δψ ∈ [−π, π) (eq. 5.12).
    delta_gamma : (N, S) rad
        Δγ = γ_s − γ (eq. 5.9).
    """

    log_q1: np.ndarray
    log_q_dir: np.ndarray
    log_q_dist: np.ndarray
    log_l_dir_h: np.ndarray
    log_l_dir_v: np.ndarray
    delta_psi: np.ndarray
    delta_gamma: np.ndarray


def bearing_log_likelihood(delta_psi, sigma_psi, mode_h, turn_rate):
    """Horizontal direction term log ℓ_dir,h (eq. 5.13), broadcasting.

    In CT mode turning left (ψ̇ < 0) every state with Δψ ∈ [−π, 0) has ℓ = 1; turning right
    (ψ̇ > 0), Δψ ∈ (0, π); otherwise ℓ = exp(−Δψ² / (2σ_ψ²)).

    Parameters
    ----------
    delta_psi : array, rad
        Relative bearing, wrapped to [−π, π).
    sigma_psi : array, rad
        σ_ψ = atan(σ_h / d) (eq. 5.14).
    mode_h : array of int
        Horizontal mode (CT = 1).
    turn_rate : array, rad/s
    """
    delta_psi = np.asarray(delta_psi, float)
    ct = np.asarray(mode_h) == HorizontalMode.CT
    tr = np.asarray(turn_rate, float)
    in_turn = ct & (((tr < 0) & (delta_psi < 0)) | ((tr > 0) & (delta_psi > 0)))
    return np.where(in_turn, 0.0, -_sq_ratio(delta_psi * delta_psi, np.asarray(sigma_psi, float)))


def flight_path_angle_sd(dh, dz, sd_v):
    """σ_γ: angle subtended at the aircraft by the state's vertical s.d. (eq. 5.11, fig. 5-2).

    The triangle has the aircraft, the state mean (a = |(dh, dz)|) and the point σ_v above it
    (b = |(dh, dz + σ_v)|), opposite side c = σ_v; the cosine rule gives
    σ_γ = acos((a² + b² − c²) / (2ab)). Evaluated as atan2(dh σ_v, dh² + dz (dz + σ_v)), the
    same angle without the cancellation of acos near 1.

    Parameters
    ----------
    dh : array, m
        Horizontal distance aircraft → state.
    dz : array, m
        Height of the state above the aircraft.
    sd_v : array, m
        Vertical s.d. of the state.
    """
    dh = np.asarray(dh, float)
    dz = np.asarray(dz, float)
    return np.arctan2(dh * sd_v, dh * dh + dz * (dz + sd_v))


def next_state_likelihood(ma: ModelArrays, kin: Kinematics) -> NextStateLikelihood:
    """Q1(s | x̂, m̂) for every aircraft and state (thesis eqs. 5.6–5.16), O(N S).

    The distance term uses ``ma.dist_var_h`` where the model caps it (:func:`distance_var_h`).

    Parameters
    ----------
    ma : ModelArrays
    kin : Kinematics
        N aircraft.

    Returns
    -------
    NextStateLikelihood
    """
    pos = kin.position
    d = ma.means[None, :, :] - pos[:, None, :]  # (N, S, 3)
    de, dn, dz = d[..., 0], d[..., 1], d[..., 2]
    dh2 = de * de + dn * dn
    dh = np.sqrt(dh2)
    # distance likelihood, eqs. 5.15–5.16 (σ_h capped with the model's q_dist_sd_max_m)
    var_d = ma.var_h if ma.dist_var_h is None else ma.dist_var_h
    log_q_dist = -dh2 / (2.0 * var_d) - dz * dz / (2.0 * ma.var_v)
    # bearing, eqs. 5.12–5.14
    dpsi = wrap_pi(np.arctan2(de, dn) - kin.heading[:, None])
    sig_psi = np.arctan2(ma.sd_h, dh)  # atan(σ_h / d), σ_ψ = π/2 at d = 0
    log_h = bearing_log_likelihood(dpsi, sig_psi, kin.mode_h[:, None], kin.turn_rate[:, None])
    # flight path angle, eqs. 5.9–5.11
    dgam = np.arctan2(dz, dh) - kin.gamma[:, None]
    sig_gam = flight_path_angle_sd(dh, dz, ma.sd_v)
    log_v = -_sq_ratio(dgam * dgam, sig_gam)
    log_q_dir = log_h + log_v  # eq. 5.7
    return NextStateLikelihood(np.maximum(log_q_dir, log_q_dist), log_q_dir, log_q_dist, log_h, log_v,
                               dpsi, dgam)


def next_state_distribution(log_q1):
    """P(s(1) | x̂, m̂) = Q1 / Σ_s Q1 (eq. 5.17), from log Q1 (N, S); returns (N, S) probabilities."""
    lp, _ = log_normalise(log_q1)
    return np.exp(lp)


# ================================================================== goal events
@dataclass(frozen=True)
class GoalEventRules:
    """When a flight "reaches" a goal state of the airport (a design choice) (documented rule).

    A goal state is a gate: a line through the goal's position perpendicular to a direction of
    travel. A goal event is a crossing of the gate, between two consecutive reports, by the
    *estimated* track (the combined IMM estimates, as online), in the gate's direction, with

    * runway thresholds (``threshold_XX``): direction = the landing direction of runway end XX;
      lateral offset from the threshold (across the runway) ≤ ``threshold_half_width_m``; height
      above the field ≤ ``threshold_max_height_m`` — a touchdown, touch-and-go or low pass over
      the threshold on the landing direction, not a pattern or an overflight;
    * pattern entry points (``entry45_XX``, abeam midfield on the downwind leg): direction = the
      downwind direction (opposite to the landing direction of XX); lateral offset from the
      point (across the downwind leg) ≤ ``entry_half_width_m`` (default half the airport's
      pattern offset); height within ``entry_height_band_m`` of pattern altitude — the aircraft
      is on the downwind leg of XX's pattern as it passes midfield;
    * always: ground speed ≥ ``min_speed_mps`` at the crossing (a take-off roll that starts on
      the threshold is no arrival) and the velocity within ``max_angle_rad`` of the direction.

    A second crossing of the same gate within ``min_separation_s`` is ignored (estimate jitter).
    The rule is applied by :func:`goal_crossings`, online and offline.

    Attributes
    ----------
    threshold_half_width_m : float, m (150)
        Runway half-width plus final-approach lateral error and the position noise.
    threshold_max_height_m : float, m (500 ft)
        Covers a 3–4° glide and the low go-arounds (≤ 200 ft over the runway) of a missed approach.
    entry_half_width_m : float or None, m
        None: 0.5 × ``Airport.pattern_offset_m``.
    entry_height_band_m : float, m (300 ft)
    min_speed_mps : float, m/s (20, ≈ 39 kt)
    max_angle_rad : float, rad (45°)
    min_separation_s : float, s (30)
    """

    threshold_half_width_m: float = 150.0
    threshold_max_height_m: float = 500.0 * FT
    entry_half_width_m: float | None = None
    entry_height_band_m: float = 300.0 * FT
    min_speed_mps: float = 20.0
    max_angle_rad: float = 45.0 * DEG
    min_separation_s: float = 30.0


@dataclass(frozen=True)
class GoalGate:
    """One goal state as a gate (see :class:`GoalEventRules`).

    Attributes
    ----------
    name : str
        The goal-state name (``Airport.goal_states()``, e.g. ``"threshold_27"``).
    point : (3,) m
        ENU position of the goal.
    direction : (2,)
        Unit (east, north) direction of travel through the gate.
    half_width_m : float, m
    z_min, z_max : float, m
        Height band above the field.
    """

    name: str
    point: np.ndarray
    direction: np.ndarray
    half_width_m: float
    z_min: float
    z_max: float


def goal_gates(airport: Airport, rules: GoalEventRules = GoalEventRules()) -> list[GoalGate]:
    """The gates of every goal state of an airport, in ``Airport.goal_states()`` order."""
    gates = []
    w_entry = 0.5 * airport.pattern_offset_m if rules.entry_half_width_m is None else rules.entry_half_width_m
    for g in airport.goal_states():
        end = airport.runway_end(g.runway_end)
        p = np.asarray(g.position, float)
        if g.kind == "threshold":
            gates.append(GoalGate(g.name, p, end.direction.copy(), float(rules.threshold_half_width_m),
                                  -np.inf, float(rules.threshold_max_height_m)))
        elif g.kind == "pattern_entry":
            gates.append(GoalGate(g.name, p, -end.direction, float(w_entry),
                                  float(p[2] - rules.entry_height_band_m), float(p[2] + rules.entry_height_band_m)))
        else:
            raise ValueError(f"goal {g.name}: unknown goal kind {g.kind!r}")
    return gates


@dataclass(frozen=True)
class GateArrays:
    """Goal states as gates (:func:`goal_gates`), as arrays for batched tests.

    Attributes
    ----------
    state : (G,) int64
        Goal-state index in the model (−1: gates without a model, :meth:`from_gates`).
    point : (G, 3) m
    direction : (G, 2)
        Unit direction of travel through the gate.
    half_width, z_min, z_max : (G,) m
    min_speed, cos_max, min_separation : float
        From :class:`GoalEventRules`.
    names : tuple of str
        The goal-state names of the gates.
    """

    state: np.ndarray
    point: np.ndarray
    direction: np.ndarray
    half_width: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray
    min_speed: float
    cos_max: float
    min_separation: float
    names: tuple = ()

    @property
    def n_gates(self) -> int:
        return int(self.state.shape[0])

    @classmethod
    def from_gates(cls, gates, rules: GoalEventRules | None = None, state=None) -> "GateArrays":
        """Arrays of a list of :class:`GoalGate` (``state``: their model indices, default −1)."""
        rules = GoalEventRules() if rules is None else rules
        gates = list(gates)
        st = np.full(len(gates), -1, np.int64) if state is None else np.asarray(state, np.int64).reshape(-1)
        arr = lambda f, shape: (np.array([f(g) for g in gates], float).reshape(shape))  # noqa: E731
        return cls(st, arr(lambda g: g.point, (-1, 3)), arr(lambda g: g.direction, (-1, 2)),
                   arr(lambda g: g.half_width_m, (-1,)), arr(lambda g: g.z_min, (-1,)), arr(lambda g: g.z_max, (-1,)),
                   float(rules.min_speed_mps), float(np.cos(rules.max_angle_rad)), float(rules.min_separation_s),
                   tuple(g.name for g in gates))

    @classmethod
    def for_model(cls, ma: "ModelArrays", rules=None) -> "GateArrays":
        """Gates of the model's goal states at its airport (none if the airport is unknown)."""
        from hier_intent.airports import airport_names, load_airport

        rules = GoalEventRules() if rules is None else rules
        gates = []
        if ma.model.airport in airport_names():
            index = {ma.names[g]: int(g) for g in ma.goals}
            gates = [(index[g.name], g) for g in goal_gates(load_airport(ma.model.airport), rules) if g.name in index]
        return cls.from_gates([g for _, g in gates], rules, [i for i, _ in gates])


def separated(t_cross, last_t, min_separation):
    """A crossing at ``t_cross`` counts: at least ``min_separation`` s after the gate's previous
    event ``last_t`` (−inf: none) (:class:`GoalEventRules` ``min_separation_s``)."""
    return t_cross - last_t >= min_separation


@dataclass
class GateCrossings:
    """Goal events of B track segments (consecutive estimate pairs) at G gates (:func:`goal_crossings`).

    Attributes
    ----------
    event : (B, G) bool
        The segment crosses the gate by the rule of :class:`GoalEventRules`.
    t : (B, G) s
        Interpolated crossing time (NaN where no event).
    position : (B, G, 3) m
        Interpolated ENU position at the crossing.
    velocity : (B, G, 3) m/s
        Interpolated ENU velocity at the crossing.
    """

    event: np.ndarray
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


def goal_crossings(gates: GateArrays, t_prev, pos_prev, vel_prev, t, pos, vel, ok, last_t) -> GateCrossings:
    """Goal events between two consecutive estimates, batched (:class:`GoalEventRules`).

    The one implementation of the rule: the tracker calls it with one segment per aircraft;
    :func:`hier_intent.inference.extraction.detect_goal_events` with every segment of a track.
    The crossing is interpolated linearly at the fraction f = −a_prev / (a − a_prev) of the
    segment, a = (x − x_gate) · d the progress through the gate.

    Parameters
    ----------
    gates : GateArrays
    t_prev, t : (B,) s
    pos_prev, pos : (B, 3) m
    vel_prev, vel : (B, 3) m/s
    ok : (B,) bool
        Both estimates exist (a crossing can be tested).
    last_t : (B, G) s
        Time of each gate's previous event (−inf: none; :func:`separated`).

    Returns
    -------
    GateCrossings
    """
    B, G = len(t), gates.n_gates
    if G == 0 or not np.any(ok):
        return GateCrossings(np.zeros((B, G), bool), np.full((B, G), np.nan), np.full((B, G, 3), np.nan),
                             np.full((B, G, 3), np.nan))
    pos_prev, pos = np.asarray(pos_prev, float), np.asarray(pos, float)
    vel_prev, vel = np.asarray(vel_prev, float), np.asarray(vel, float)
    t_prev, t = np.asarray(t_prev, float), np.asarray(t, float)
    d = gates.direction
    perp = np.stack([d[:, 1], -d[:, 0]], axis=1)
    rp = pos_prev[:, None, :2] - gates.point[None, :, :2]
    rn = pos[:, None, :2] - gates.point[None, :, :2]
    ap = np.einsum("bgi,gi->bg", rp, d)  # progress through the gate
    an = np.einsum("bgi,gi->bg", rn, d)
    cross = np.asarray(ok, bool)[:, None] & (ap < 0.0) & (an >= 0.0)
    f = np.divide(-ap, an - ap, out=np.zeros_like(ap), where=cross)
    pc = pos_prev[:, None, :] + f[..., None] * (pos[:, None, :] - pos_prev[:, None, :])
    vc = vel_prev[:, None, :] + f[..., None] * (vel[:, None, :] - vel_prev[:, None, :])
    cp = np.einsum("bgi,gi->bg", rp, perp)  # lateral offset
    cc = cp + f * (np.einsum("bgi,gi->bg", rn, perp) - cp)
    tc = t_prev[:, None] + f * (t[:, None] - t_prev[:, None])
    speed = np.hypot(vc[..., 0], vc[..., 1])
    zc = pc[..., 2]
    good = (cross & (np.abs(cc) <= gates.half_width) & (zc >= gates.z_min) & (zc <= gates.z_max)
            & (speed >= gates.min_speed) & (np.einsum("bgi,gi->bg", vc[..., :2], d) >= gates.cos_max * speed)
            & separated(tc, last_t, gates.min_separation))
    return GateCrossings(good, np.where(good, tc, np.nan), pc, vc)
