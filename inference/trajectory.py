"""Trajectory generation along navigation paths (thesis §5.4.2), closed form, batched over paths.

Each path n = (s_1, …, s_m) of an aircraft at x̂ (heading ψ, turn rate ψ̇, speed V) becomes a
chain of segments whose position is known in closed form at any time t ≥ 0 (t = 0: now):

* **Constant airspeed** V (floored at ``min_speed``, see :class:`TrajectoryParams`).
* **Leg to each state** (eqs. 5.39–5.49): from the leg's start point A with heading ψ_A, turn
  toward the next state B — right if the relative bearing Δψ = wrap(bearing(A→B) − ψ_A) > 0,
  left if < 0 — at the standard rate ω = 3 °/s on a circle of radius r = V/ω (eq. 5.39) tangent
  to the velocity at A, until the bearing to B is zero (the tangent point T, θ₂ = acos(r/d_c),
  eq. 5.42), then fly the straight tangent line T→B (length sqrt(d_c² − r²) = r tan θ₂, eq. 5.43).
  If B lies inside that turning circle (d_c < r) the rate is raised until the circle through A
  (tangent to the velocity) passes through B: r' = d² / (2 d |sin Δψ|), a pure arc of 2|Δψ|
  (fig. 5-5). If that needs more than ``max_turn_rate`` (6 °/s) the state is **skipped**: the
  next leg starts from the same point and heading.
* **Vertical**: constant vertical speed between consecutive (non-skipped) states, from each
  state's altitude at its arrival time to the next (eqs. 5.50–5.51). A zero-length leg (a state
  at the horizontal position of the previous one) keeps the altitude (a design choice).
* **Start-up** (§5.4.2 "Propagation from initial state") [a design choice, thesis gives no numbers]:

  - CT mode, turning toward s_1 (s_1 on the turn side, the eq. 5.13 rule): keep the current
    turn rate |ψ̇| (limited to [``min_ct_rate``, ``max_turn_rate``]) until aligned, then the
    tangent leg (the leg rule above with ω = |ψ̇|);
  - CT mode turning away from s_1: keep the current turn while the relative bearing grows up
    to ``divergence`` (15°, ≈ 5 s at standard rate, the order of the CUSUM's delay in declaring
    the end of a turn; heading change only), then a course correction: the standard-rate leg;
  - CV mode and s_1 ahead within ``align_sigma`` (1) horizontal s.d. of the current track
    line: keep the current velocity to the point of closest approach J (where the aircraft
    "reaches" s_1, thesis: "when the distance to that state is at a minimum"); the next leg
    starts at J with the current heading;
  - s_1 behind the aircraft (|Δψ| ≥ 90°, so the distance to it grows) and within
    ``passed_sigma`` (3) horizontal s.d. (1 s.d. if it is on the side of a current turn, which
    would reach it again): the aircraft has just passed its closest approach, so s_1 counts as
    reached now ("reached when the distance to that state is at a minimum"; the distance term
    Q_dist, eq. 5.16, is what makes such a state likely) — instead of a loop back to the state's
    mean — and the start-up rules apply to s_2;
  - otherwise: the course correction (standard-rate leg to s_1) at once;
  - vertically, the current vertical speed is kept while the vertical separation to the
    first state decreases: if ż moves toward z(s_1) and reaches it before the arrival time t_1,
    climb/descend at ż then hold z(s_1); otherwise constant vertical speed to z(s_1) at t_1.

* **After the last state**: straight at the final heading, level (``within_path`` is False
  there, so callers can tell extrapolation from prediction).
* **Leaving aircraft** (``exit_radius_m``) [a design choice, not in the thesis]: an aircraft beyond
  R_exit moving away from the field flies none of its paths' states, only that extrapolation
  of its current track (the learned chain has no exit states; its outer states' successors
  lead back into the pattern, which a departure never flies).

Each predicted point carries its path's probability (eq. 5.1). :func:`combine_paths` gives
the probability-weighted mean over an aircraft's paths and its most likely path — the path
whose first segment is most likely (thesis §6.1.3), ties broken by the path probability.

Arrays: n paths, K segments (start-up, one leg per state, the final extrapolation), Q times.
Only a Python loop over the path depth runs; everything else is vectorised over paths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hier_intent.model import CT_TURN_RATE_THRESHOLD, HorizontalMode
from hier_intent.units import DEG, KT, wrap_pi

from .baselines import NO_INTENT_WINDOW_S
from .matching import Kinematics, ModelArrays
from .search import PathSet

#: Key of the learned transition shapes in a model's learner record
#: (:mod:`hier_intent.learning.transition_shapes` writes it).
SHAPES_KEY = "transition_shapes"

__all__ = ["TrajectoryParams", "PathTrajectories", "build_trajectories", "TrajectorySet", "combine_paths",
           "turn_to", "turn_limits", "SHAPES_KEY"]

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class TrajectoryParams:
    """Parameters of the trajectory generator (module docstring).

    Attributes
    ----------
    standard_rate : float, rad/s
        3 °/s (thesis §5.4.2).
    max_turn_rate : float, rad/s
        6 °/s: a state needing more is skipped.
    min_ct_rate : float, rad/s
        Lower limit of the kept current turn rate in CT mode (1.5 °/s, the CT label threshold).
    divergence : float, rad
        Start-up divergence threshold of the relative bearing (15°) (a design choice).
    align_sigma : float
        CV start-up: s_1 counts as aligned when its cross-track offset is ≤ this many
        horizontal s.d. (1) (a design choice).
    passed_sigma : float
        Start-up: a first state behind the aircraft within this many horizontal s.d. counts as
        just passed (3) [a design choice; on the 40 simulated test operations 2 → 3 σ lowered the 20-s
        error, beyond 3 σ nothing changed].
    min_speed : float, m/s
        V used for prediction is max(V, min_speed) (a design choice): 1 m/s, only so that an aircraft at
        rest has a finite path time D/V; the prediction keeps the estimated speed otherwise
        (a landing roll slows down; constant speed, as the thesis assumes, is the better guess
        than any airborne speed).
    residual_candidate : bool
        :func:`combine_paths` (when given the mode-only propagation) adds it as one more
        candidate with the residual probability 1 − Σ P(n) (thesis §5.4.1: the no-intent
        trajectory "can also be used as a candidate … a safety margin") [a design choice, default True].
    residual_window_s : float or None, s
        The residual candidate counts at look-ahead times t ≤ this only (default 40 s,
        :data:`hier_intent.inference.baselines.NO_INTENT_WINDOW_S`: the thesis's window of the propagation
        without intent, §5.4.1); beyond it the paths' probabilities are renormalised over the
        paths [a design choice; None: at every t. Val400, learned model, RMS at 40/100/200/300 s:
        always 441/2,000/5,097/8,700 m, never 491/1,922/4,668/8,271 m, t ≤ 40 s
        441/1,922/4,668/8,271 m]. :func:`combine_paths`'s ``residual_window_s``.
    ground_alt_m : float, m
        A path ending at an absorbing state (:func:`hier_intent.inference.search.continue_paths`) at most
        this high above the field is a full stop: the aircraft rolls out and stops (15 m)
        (a design choice).
    rollout_decel : float, m/s²
        Deceleration of that roll-out (3 kt/s, the ground |V̇| limit of table A.1): the last
        segment is V² / (2 a) long, then the position is held.
    exit_radius_m : float or None, m
        Leaving aircraft (:func:`_kept_length`): beyond this horizontal distance from the field
        and moving away from it, the aircraft flies none of its paths' states but on along its
        current track, instead of turning back to the states of the pattern (the learned chain
        has no exit states; the successors of the outer level-off states lead back in) [a design choice,
        default 2.5 km, just outside the pattern; val400, learned model, with the other defaults,
        RMS at 100/200/300 s: None 2,308/5,498/8,565 m, 2 km 1,992/4,717/8,257, 2.5 km
        1,907/4,590/8,142, 3 km 1,922/4,668/8,271, 3.5 km 1,935/4,747/8,404; None: off, the
        thesis's legs to every state (§5.4.2)].
    exit_cos : float
        "Moving away": radial speed ≥ ``exit_cos`` · V (0.7, within ≈ 45° of the outward
        radial) (a design choice).
    loop_limit_deg : float or None, °
        Models carrying learned transition shapes (``model.learner["transition_shapes"]``,
        :mod:`hier_intent.learning.transition_shapes`): a leg s_{i−1} → s_i whose turn exceeds
        max(this, the largest heading change training flights flew on that transition) is skipped
        like an infeasible one — a path turns more than this within one leg only where training
        flights did (issue 22) [a design choice, 300°; None: off]. The first leg's limit is the largest over
        the transitions into s_1. No effect on a model without shapes.
    fly_exit_states : bool
        Learned exit states (:attr:`hier_intent.navigation.NavigationModel.exit_states`, where
        training flights left the region): False — a path is flown up to its first exit state,
        then on along its last heading (an exit state marks leaving, not a waypoint) (a design choice);
        True — flown to like any state. No effect on a model without exit states.
    """

    standard_rate: float = 3.0 * DEG
    max_turn_rate: float = 6.0 * DEG
    min_ct_rate: float = CT_TURN_RATE_THRESHOLD
    divergence: float = 15.0 * DEG
    align_sigma: float = 1.0
    passed_sigma: float = 3.0
    min_speed: float = 1.0
    residual_candidate: bool = True
    residual_window_s: float | None = NO_INTENT_WINDOW_S
    ground_alt_m: float = 15.0
    rollout_decel: float = 3.0 * KT
    exit_radius_m: float | None = 2500.0
    exit_cos: float = 0.7
    fly_exit_states: bool = False
    loop_limit_deg: float | None = 300.0

    def __post_init__(self):
        if not (0 < self.standard_rate <= self.max_turn_rate):
            raise ValueError("need 0 < standard_rate ≤ max_turn_rate")
        if not (0 < self.min_ct_rate <= self.max_turn_rate):
            raise ValueError("need 0 < min_ct_rate ≤ max_turn_rate")
        if not (0 <= self.divergence < np.pi) or self.align_sigma < 0 or self.passed_sigma < 0 \
                or not self.min_speed > 0:
            raise ValueError("divergence must lie in [0, π), align_sigma, passed_sigma ≥ 0, min_speed > 0")
        if self.exit_radius_m is not None and not self.exit_radius_m >= 0:
            raise ValueError(f"exit_radius_m must be ≥ 0 or None, got {self.exit_radius_m}")
        if not (-1.0 <= self.exit_cos <= 1.0):
            raise ValueError(f"exit_cos must lie in [-1, 1], got {self.exit_cos}")
        if self.residual_window_s is not None and not self.residual_window_s >= 0:
            raise ValueError(f"residual_window_s must be ≥ 0 or None, got {self.residual_window_s}")
        if not self.rollout_decel > 0:
            raise ValueError(f"rollout_decel must be > 0, got {self.rollout_decel}")
        if self.loop_limit_deg is not None and not self.loop_limit_deg > 0:
            raise ValueError(f"loop_limit_deg must be > 0 or None, got {self.loop_limit_deg}")

    def speed(self, v):
        """The prediction speed max(V, min_speed)."""
        return np.maximum(np.asarray(v, float), self.min_speed)


def _last_at_or_before(edges, t):
    """(n, Q) index of the last column of ``edges`` (n, K) that is ≤ t (Q,), clipped to [0, K − 1]."""
    k = np.zeros((edges.shape[0], t.shape[0]), np.int64)
    for j in range(1, edges.shape[1]):  # K ≤ path depth + 2: a short loop of (n, Q) comparisons
        k += edges[:, j, None] <= t[None, :]
    return k


def _right_normal(psi):
    """Unit vector (east, north) 90° clockwise of heading ψ."""
    return np.stack([np.cos(psi), -np.sin(psi)], axis=-1)


def turn_to(A, psi, B, omega, V, max_rate):
    """One leg A → B (eqs. 5.39–5.45): standard (or given) rate turn, then the tangent line.

    Parameters
    ----------
    A : (n, 2) m
        Start point (east, north).
    psi : (n,) rad
        Heading at A.
    B : (n, 2) m
        Target point.
    omega : (n,) rad/s
        Turn rate magnitude to use (> 0).
    V : (n,) m/s
    max_rate : float, rad/s
        A target needing a faster turn is infeasible (skipped).

    Returns
    -------
    dict of (n,) or (n, 2) arrays
        ``sigma`` (turn direction +1 right / −1 left / 0 straight), ``omega`` (rate used),
        ``r`` (radius), ``c`` (centre), ``alpha0`` (compass bearing of A from c), ``tau_a``
        (turn time), ``T`` (tangent point), ``psi_T`` (heading after the turn), ``tau_s``
        (straight time), ``feasible``, ``raised`` (rate raised, fig. 5-5).
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    psi = np.asarray(psi, float)
    V = np.asarray(V, float)
    omega = np.asarray(omega, float)
    dv = B - A
    d = np.hypot(dv[:, 0], dv[:, 1])
    dpsi = wrap_pi(np.arctan2(dv[:, 0], dv[:, 1]) - psi)
    sigma = np.where((d > 0) & (dpsi != 0), np.sign(dpsi), 0.0)
    nside = sigma[:, None] * _right_normal(psi)
    y = np.einsum("ij,ij->i", dv, nside)  # = d |sin Δψ| ≥ 0
    r = V / omega
    c = A + r[:, None] * nside
    dcv = B - c
    dc = np.hypot(dcv[:, 0], dcv[:, 1])
    turning = sigma != 0
    inside = turning & (dc < r)
    r_req = np.divide(d * d, 2.0 * y, out=np.full_like(d, np.inf), where=y > 0)
    om_req = V / r_req
    feasible = ~inside | (om_req <= max_rate * (1.0 + 1e-12))
    raised = inside & feasible
    # outside the circle: tangent point (θ₂ = acos(r / d_c), eq. 5.42)
    ratio = np.clip(np.divide(r, dc, out=np.ones_like(r), where=dc > 0), -1.0, 1.0)
    th2 = np.arccos(ratio)
    alpha_B = np.arctan2(dcv[:, 0], dcv[:, 1])
    alpha_T = alpha_B - sigma * th2
    alpha0 = psi - sigma * (np.pi / 2)
    th1 = np.mod(sigma * (alpha_T - alpha0), TWO_PI)
    th1 = np.where(th1 > TWO_PI - 1e-9, 0.0, th1)  # rounding of an already-aligned start
    L = np.sqrt(np.maximum(dc * dc - r * r, 0.0))  # = r tan θ₂ (eq. 5.43)
    # raised rate: arc through B, turn angle 2|Δψ|
    r_out = np.where(raised, r_req, r)
    om_out = np.where(raised, om_req, omega)
    c_out = np.where(raised[:, None], A + np.where(raised, r_req, 0.0)[:, None] * nside, c)
    tau_a = np.where(raised, 2.0 * np.abs(dpsi) / om_out, np.where(turning, th1 / omega, 0.0))
    alpha_end = alpha0 + sigma * om_out * tau_a
    T = np.where(turning[:, None], c_out + r_out[:, None] * np.stack([np.sin(alpha_end), np.cos(alpha_end)], -1), A)
    T = np.where(raised[:, None], B, T)
    psi_T = np.where(turning, alpha_end + sigma * (np.pi / 2), psi)
    tau_s = np.where(raised, 0.0, np.where(turning, L, d) / V)
    return {"sigma": sigma, "omega": om_out, "r": r_out, "c": c_out, "alpha0": alpha0, "tau_a": tau_a, "T": T,
            "psi_T": np.mod(psi_T, TWO_PI), "tau_s": tau_s, "feasible": feasible, "raised": raised, "dpsi": dpsi}


@dataclass
class PathTrajectories:
    """Closed-form trajectories of n paths (module docstring); evaluate with :meth:`positions`.

    Attributes
    ----------
    aircraft : (n,) int64
    probability : (n,)
        Path probability carried by every point.
    V : (n,) m/s
        Prediction speed.
    t0 : (n, K) s
        Segment start times (segment 0: start-up; k = 1..m: leg to state k; K−1: extrapolation).
    sigma, omega, r, alpha0, tau_a, tau_s, psi_T : (n, K)
    c, T : (n, K, 2)
        Arc centre and straight-leg start point of each segment.
    knot_t, knot_z : (n, m_max + 1)
        Vertical knots: arrival time and altitude at the aircraft (0) and each state (skipped
        states repeat the previous knot).
    first_knot : (n,) int64
        First knot with a positive time (the start-up vertical rule applies before it).
    vz0 : (n,) m/s
        Current vertical speed; ``reach_t`` (n,) time the start-up climb/descent at ż reaches
        z(first state) (inf when the rule does not apply).
    end_time : (n,) s
        Arrival at the last (non-skipped) state.
    searched_end_time : (n,) s
        Arrival at the last state the search itself found (``PathSet.n_searched``; before the
        chain continuation, :func:`hier_intent.inference.search.continue_paths`).
    skipped : (n, m_max) bool
        States skipped as infeasible (> ``max_turn_rate``).
    reach_point : (n, m_max, 3) m
        Where each leg ends (the state mean, or J for an aligned CV start, NaN if skipped).
    """

    aircraft: np.ndarray
    probability: np.ndarray
    V: np.ndarray
    t0: np.ndarray
    sigma: np.ndarray
    omega: np.ndarray
    r: np.ndarray
    alpha0: np.ndarray
    tau_a: np.ndarray
    tau_s: np.ndarray
    psi_T: np.ndarray
    c: np.ndarray
    T: np.ndarray
    knot_t: np.ndarray
    knot_z: np.ndarray
    first_knot: np.ndarray
    vz0: np.ndarray
    reach_t: np.ndarray
    end_time: np.ndarray
    skipped: np.ndarray
    reach_point: np.ndarray
    searched_end_time: np.ndarray | None = None

    def __post_init__(self):
        if self.searched_end_time is None:
            self.searched_end_time = np.asarray(self.end_time, float).copy()

    def __len__(self) -> int:
        return int(self.aircraft.shape[0])

    def positions(self, t) -> np.ndarray:
        """Positions at look-ahead times ``t`` (Q,) s ≥ 0: (n, Q, 3) [east, north, up], m."""
        t = np.atleast_1d(np.asarray(t, float))
        n, K = self.t0.shape
        Q = t.shape[0]
        if n == 0:
            return np.zeros((0, Q, 3))
        # segment: the last one starting at or before t (zero-length segments are passed over)
        k = _last_at_or_before(self.t0, t)
        fi = (np.arange(n) * K)[:, None] + k  # flat (path, segment) index, (n, Q)
        g = lambda a: np.take(a.reshape(-1), fi)  # noqa: E731
        tau = t[None, :] - g(self.t0)
        ta = g(self.tau_a)
        sg = g(self.sigma)
        arc = (tau <= ta) & (sg != 0)
        alpha = g(self.alpha0) + sg * g(self.omega) * np.minimum(tau, ta)
        c = np.take(self.c.reshape(-1, 2), fi, axis=0)
        rr = g(self.r)
        Tp = np.take(self.T.reshape(-1, 2), fi, axis=0)
        ps = g(self.psi_T)
        u = np.minimum(np.maximum(tau - ta, 0.0), g(self.tau_s)) * self.V[:, None]
        east = np.where(arc, c[..., 0] + rr * np.sin(alpha), Tp[..., 0] + u * np.sin(ps))
        north = np.where(arc, c[..., 1] + rr * np.cos(alpha), Tp[..., 1] + u * np.cos(ps))
        return np.stack([east, north, self._altitude(t)], axis=-1)

    def _altitude(self, t):
        kt, kz = self.knot_t, self.knot_z
        n, M = kt.shape
        j = _last_at_or_before(kt, t)  # last knot at or before t
        fj = (np.arange(n) * M)[:, None] + j
        fn = (np.arange(n) * M)[:, None] + np.minimum(j + 1, M - 1)
        t_a, t_b = np.take(kt.reshape(-1), fj), np.take(kt.reshape(-1), fn)
        z_a, z_b = np.take(kz.reshape(-1), fj), np.take(kz.reshape(-1), fn)
        span = t_b - t_a
        frac = np.divide(t[None, :] - t_a, span, out=np.zeros_like(span), where=span > 0)
        z = np.where(span > 0, z_a + np.clip(frac, 0.0, 1.0) * (z_b - z_a), z_a)  # eq. 5.51; hold after the end
        # start-up rule before the first knot with a positive time
        f = self.first_knot
        tf = kt[np.arange(n), f]
        zf = kz[np.arange(n), f]
        z0 = kz[:, 0]
        early = (t[None, :] < tf[:, None]) & (tf[:, None] > 0)
        keep_vz = np.isfinite(self.reach_t)[:, None]
        z_keep = np.where(t[None, :] < self.reach_t[:, None], z0[:, None] + self.vz0[:, None] * t[None, :], zf[:, None])
        z_lin = z0[:, None] + np.divide((zf - z0)[:, None] * t[None, :], tf[:, None],
                                        out=np.zeros((n, t.shape[0])), where=tf[:, None] > 0)
        return np.where(early, np.where(keep_vz, z_keep, z_lin), z)

    def within_path(self, t) -> np.ndarray:
        """(n, Q) bool: t ≤ the arrival time at the last state (not extrapolated)."""
        t = np.atleast_1d(np.asarray(t, float))
        return t[None, :] <= self.end_time[:, None]


def _kept_length(ma: ModelArrays, paths: PathSet, x0, v_xy, params: TrajectoryParams) -> np.ndarray:
    """(n,) number of leading states of each path that are flown (``TrajectoryParams`` ``exit_radius_m``).

    An aircraft leaving the region the navigation model covers — beyond R_exit from the field
    (horizontal |x̂| > R_exit) and moving away from it (radial speed ≥ ``exit_cos`` · V) — flies
    none of its paths' states (0; the learned chain has no exit states, and the successors of the
    outer states lead back to the pattern): its trajectory is the straight, level extrapolation
    of the current track (module docstring); the others keep every state (``paths.length``)."""
    length = paths.length.copy()
    ex = getattr(ma.model, "exit_states", np.zeros(0, np.int64))
    if not params.fly_exit_states and len(paths) and ex.size:  # stop before the first exit state
        is_ex = np.isin(paths.states, ex)
        first = np.where(is_ex.any(axis=1), np.argmax(is_ex, axis=1), paths.states.shape[1])
        length = np.minimum(length, first)
    if params.exit_radius_m is None or len(paths) == 0:
        return length
    R, c = float(params.exit_radius_m), float(params.exit_cos)
    r0 = np.hypot(x0[:, 0], x0[:, 1])
    V = np.hypot(v_xy[:, 0], v_xy[:, 1])
    leaving = (r0 > R) & (V > 0) & (np.einsum("ij,ij->i", x0[:, :2], v_xy) >= c * V * r0)
    length[leaving] = 0
    return length


def _empty_trajectories(paths: PathSet, V, vz0, standard_rate: float) -> PathTrajectories:
    """The arrays of n paths before the steps of :func:`build_trajectories` fill them in."""
    n, m = len(paths), paths.states.shape[1]
    K = m + 2
    z = np.zeros
    return PathTrajectories(paths.aircraft, paths.probability, V, z((n, K)), z((n, K)), np.full((n, K), standard_rate),
                            z((n, K)), z((n, K)), z((n, K)), z((n, K)), z((n, K)), z((n, K, 2)), z((n, K, 2)),
                            z((n, m + 1)), z((n, m + 1)), z(n, np.int64), vz0, z(n), z(n), z((n, m), bool),
                            np.full((n, m, 3), np.nan))


@dataclass
class _Start:
    """Where the legs start after the start-up segment (module docstring, "Start-up").

    Attributes
    ----------
    A : (n, 2) m
        Start point of the first leg; ``psi`` (n,) rad its heading; ``t`` (n,) s its time.
    f : (n,) int
        Index of the first state still ahead (1 if s_1 was just passed).
    length : (n,) int
        States flown (:func:`_kept_length`); ``leaving`` (n,) bool: fewer than the path's.
    toward, aligned : (n,) bool
        CT start-up turning toward the first target; CV start-up aligned with it.
    cur_rate : (n,) rad/s
        The kept current turn rate.
    """

    A: np.ndarray
    psi: np.ndarray
    t: np.ndarray
    f: np.ndarray
    length: np.ndarray
    leaving: np.ndarray
    toward: np.ndarray
    aligned: np.ndarray
    cur_rate: np.ndarray


def _bearing_to(ma: ModelArrays, states, x0, psi0):
    """Horizontal distance (n,) m and relative bearing Δψ (n,) rad from x̂ to each state's mean."""
    dv = ma.means[states, :2] - x0[:, :2]
    return np.hypot(dv[:, 0], dv[:, 1]), wrap_pi(np.arctan2(dv[:, 0], dv[:, 1]) - psi0)


def _startup(ma: ModelArrays, paths: PathSet, kin: Kinematics, V, params: TrajectoryParams,
             traj: PathTrajectories) -> _Start:
    """The start-up segment 0 of every path (module docstring, "Start-up"), written into ``traj``."""
    a = paths.aircraft
    n = len(paths)
    rows = np.arange(n)
    x0, psi0, rate0 = kin.position[a], kin.heading[a], kin.turn_rate[a]
    cur_rate = np.clip(np.abs(rate0), params.min_ct_rate, params.max_turn_rate)
    turning_now = (kin.mode_h[a] == HorizontalMode.CT) & (rate0 != 0)
    s1 = paths.states[:, 0]
    d1, dpsi1 = _bearing_to(ma, s1, x0, psi0)
    turn_side1 = turning_now & (np.sign(rate0) == np.sign(dpsi1))
    lim = np.where(turn_side1, min(1.0, params.passed_sigma), params.passed_sigma)
    passed = (np.abs(dpsi1) >= np.pi / 2) & (d1 <= lim * ma.sd_h[s1])
    f = np.where(passed, 1, 0)  # leg of the first state still ahead (the start-up rules apply to it)
    length = _kept_length(ma, paths, x0, kin.velocity[a, :2], params)
    has_tgt = length > f
    tgt = paths.states[rows, np.clip(np.minimum(f, length - 1), 0, None)]
    d0, dpsi0 = _bearing_to(ma, tgt, x0, psi0)
    toward = has_tgt & turning_now & (np.sign(rate0) == np.sign(dpsi0)) & (dpsi0 != 0)
    away = has_tgt & turning_now & ~toward
    along = d0 * np.cos(dpsi0)
    cross = np.abs(d0 * np.sin(dpsi0))
    aligned = has_tgt & ~turning_now & (along > 0) & (cross <= params.align_sigma * ma.sd_h[tgt])
    A = x0[:, :2].copy()
    # CT turning away: keep the turn until |Δψ| reaches the divergence threshold
    s_away = np.sign(rate0)
    tau_away = np.where(away, np.maximum(params.divergence - np.abs(dpsi0), 0.0) / cur_rate, 0.0)
    c0 = A + (V / cur_rate)[:, None] * (s_away[:, None] * _right_normal(psi0))
    traj.sigma[:, 0] = np.where(away, s_away, 0.0)
    traj.omega[:, 0] = cur_rate
    traj.r[:, 0] = V / cur_rate
    traj.alpha0[:, 0] = psi0 - s_away * np.pi / 2
    traj.c[:, 0] = c0
    traj.tau_a[:, 0] = tau_away
    traj.psi_T[:, 0] = psi0
    traj.tau_s[:, 0] = np.where(aligned, along / V, 0.0)
    al_end = traj.alpha0[:, 0] + traj.sigma[:, 0] * cur_rate * tau_away
    A_away = c0 + traj.r[:, 0][:, None] * np.stack([np.sin(al_end), np.cos(al_end)], -1)
    J = A + np.maximum(along, 0.0)[:, None] * np.stack([np.sin(psi0), np.cos(psi0)], -1)
    traj.T[:, 0] = np.where(away[:, None], A_away, A)
    A = np.where(away[:, None], A_away, np.where(aligned[:, None], J, A))
    psi = np.where(away, np.mod(psi0 + s_away * cur_rate * tau_away, TWO_PI), psi0.copy())
    t = tau_away + traj.tau_s[:, 0]
    return _Start(A, psi, t, f, length, length < paths.length, toward, aligned, cur_rate)


def turn_limits(ma: ModelArrays, params: TrajectoryParams) -> tuple[np.ndarray, np.ndarray] | None:
    """Largest turn (rad) allowed on each leg from learned transition shapes (``loop_limit_deg``):
    (S, S) for a leg a → b and (S,) for a first leg into b; None when the model carries no shapes
    or the limit is off."""
    rec = ma.model.learner.get(SHAPES_KEY) if isinstance(getattr(ma.model, "learner", None), dict) else None
    if rec is None or params.loop_limit_deg is None:
        return None
    S = ma.P.shape[0]
    lim = np.full((S, S), float(params.loop_limit_deg))
    for key, v in rec.get("transitions", {}).items():
        a, b = (int(x) for x in key.split(">"))
        if a < S and b < S:
            lim[a, b] = max(lim[a, b], float(v["max_abs_turn_deg"]))
    return np.radians(lim), np.radians(lim.max(axis=0))


def _fly_legs(ma: ModelArrays, paths: PathSet, x0, V, params: TrajectoryParams, traj: PathTrajectories, st: _Start):
    """One leg per state (eqs. 5.39–5.51), written into ``traj``; returns the end (t, A, ψ) of each path."""
    A, psi, t = st.A.copy(), st.psi.copy(), st.t.copy()
    t_start = st.t
    limits = turn_limits(ma, params)
    for i in range(paths.states.shape[1]):
        k = i + 1
        traj.t0[:, k] = t
        # finished paths (and, below, skipped states): a zero-length straight segment at the current point
        traj.c[:, k] = A
        traj.T[:, k] = A
        traj.psi_T[:, k] = psi
        traj.alpha0[:, k] = psi
        traj.knot_t[:, k] = t
        traj.knot_z[:, k] = traj.knot_z[:, k - 1]
        L = np.flatnonzero(st.length > i)  # the legs to compute
        if not len(L):
            continue
        AL, psiL, VL, fL = A[L], psi[L], V[L], st.f[L]
        B = ma.means[paths.states[L, i]]
        first = fL == i
        # a just-passed state is reached where the aircraft is; J replaces an aligned first target
        Bxy = np.where(((fL > i) | (first & st.aligned[L]))[:, None], AL, B[:, :2])
        om = np.where(first & st.toward[L], st.cur_rate[L], params.standard_rate)
        leg = turn_to(AL, psiL, Bxy, om, VL, params.max_turn_rate)
        ok = leg["feasible"]
        if limits is not None:  # no loop that training flights did not fly on this transition
            cap = limits[1][paths.states[L, i]] if i == 0 else limits[0][paths.states[L, i - 1], paths.states[L, i]]
            ok = ok & (leg["omega"] * leg["tau_a"] <= cap)
        traj.skipped[L, i] = ~ok
        traj.sigma[L, k] = np.where(ok, leg["sigma"], 0.0)
        traj.omega[L, k] = np.where(ok, leg["omega"], params.standard_rate)
        traj.r[L, k] = np.where(ok, leg["r"], 0.0)
        traj.alpha0[L, k] = leg["alpha0"]
        traj.c[L, k] = np.where(ok[:, None], leg["c"], AL)
        traj.tau_a[L, k] = np.where(ok, leg["tau_a"], 0.0)
        traj.T[L, k] = np.where(ok[:, None], leg["T"], AL)
        traj.psi_T[L, k] = np.where(ok, leg["psi_T"], psiL)
        traj.tau_s[L, k] = np.where(ok, leg["tau_s"], 0.0)
        dur = traj.tau_a[L, k] + traj.tau_s[L, k]
        tL = t[L] + dur
        t[L] = tL
        A[L] = np.where(ok[:, None], Bxy, AL)
        psi[L] = np.where(ok, leg["psi_T"], psiL)
        gone = fL > i  # just passed: reached at t = 0, where the aircraft was
        traj.knot_t[L, k] = np.where(gone, 0.0, tL)
        vdur = dur + np.where(first, t_start[L], 0.0)  # the first target's leg includes the start-up
        traj.knot_z[L, k] = np.where(ok & ~gone & (vdur > 0), B[:, 2], traj.knot_z[L, k - 1])
        Lok = L[ok]
        traj.reach_point[Lok, i, :2] = np.where(gone[ok, None], x0[Lok, :2], Bxy[ok])
        traj.reach_point[Lok, i, 2] = traj.knot_z[Lok, k]
    return t, A, psi


def _extrapolation(ma: ModelArrays, paths: PathSet, V, params: TrajectoryParams, traj: PathTrajectories, st: _Start,
                   t, A, psi) -> None:
    """The last segment, beyond the last state: straight and level; a full stop at an absorbing
    ground state (or the known goal) rolls out over V² / (2a) and holds."""
    a = paths.aircraft
    rows = np.arange(len(paths))
    traj.t0[:, -1] = t
    traj.T[:, -1] = A
    traj.psi_T[:, -1] = psi
    last = paths.states[rows, np.maximum(st.length - 1, 0)]
    P_last = ma.P[last]
    off = P_last * (np.arange(ma.P.shape[0])[None, :] != last[:, None])
    absorbing = P_last[rows, last] >= off.max(axis=1)
    at_goal = paths.informed[a] & (last == paths.goal[a]) & (st.length == paths.n_searched)  # destination
    stop = (absorbing | at_goal) & (ma.means[last, 2] <= params.ground_alt_m) & ~(st.leaving & (st.length == 0))
    traj.tau_s[:, -1] = np.where(stop, V / (2.0 * params.rollout_decel), np.inf)  # V²/(2a) at V, then hold
    traj.c[:, -1] = A


def _vertical_startup(knot_t, knot_z, z0, vz0):
    """The vertical start-up rule (module docstring): the first knot with a positive time (n,) and
    the time (n,) s the current vertical speed ż reaches its altitude (inf: the rule does not apply)."""
    n = knot_t.shape[0]
    pos_knot = knot_t > 0
    first = np.where(pos_knot.any(axis=1), np.argmax(pos_knot, axis=1), 0).astype(np.int64)
    tf = knot_t[np.arange(n), first]
    dz = knot_z[np.arange(n), first] - z0
    approach = (dz * vz0 > 0) & (tf > 0)
    t_reach = np.divide(dz, vz0, out=np.full(n, np.inf), where=approach)
    return first, np.where(approach & (t_reach <= tf), t_reach, np.inf)


def build_trajectories(ma: ModelArrays, paths: PathSet, kin: Kinematics,
                       params: TrajectoryParams = TrajectoryParams()) -> PathTrajectories:
    """Closed-form trajectories of every path (thesis §5.4.2, module docstring).

    Steps: the start-up segment (:func:`_startup`), one leg per state (:func:`_fly_legs`,
    eqs. 5.39–5.51), the extrapolation beyond the last state (:func:`_extrapolation`) and the
    vertical start-up rule (:func:`_vertical_startup`).

    Parameters
    ----------
    ma : ModelArrays
    paths : PathSet
        Paths of the N aircraft of ``kin``.
    kin : Kinematics
        N aircraft (rows match ``paths.aircraft``).
    params : TrajectoryParams

    Returns
    -------
    PathTrajectories
    """
    n, m = len(paths), paths.states.shape[1]
    a = paths.aircraft
    x0 = kin.position[a]
    traj = _empty_trajectories(paths, params.speed(kin.speed[a]), kin.velocity[a, 2], params.standard_rate)
    if n == 0:
        return traj
    V = traj.V
    traj.knot_z[:, 0] = x0[:, 2]
    st = _startup(ma, paths, kin, V, params, traj)
    t, A, psi = _fly_legs(ma, paths, x0, V, params, traj, st)
    _extrapolation(ma, paths, V, params, traj, st, t, A, psi)
    traj.first_knot, traj.reach_t = _vertical_startup(traj.knot_t, traj.knot_z, x0[:, 2], traj.vz0)
    traj.end_time = t.copy()
    traj.searched_end_time = traj.knot_t[np.arange(n), np.clip(np.minimum(paths.n_searched, st.length), 0, m)]
    return traj


@dataclass
class TrajectorySet:
    """Predicted positions of N aircraft at Q look-ahead times.

    Attributes
    ----------
    lookahead_s : (Q,) s
    path_positions : (n, Q, 3) m
        Every path's position; ``path_probability`` (n,) goes with each of its points.
    path_aircraft : (n,) int64
    path_probability : (n,)
    within_path : (n, Q) bool
        False where the point extrapolates beyond the path's last state.
    mean : (N, Q, 3) m
        Probability-weighted mean over the aircraft's paths (NaN without paths).
    most_likely : (N, Q, 3) m
        The most likely path (first segment most likely) (NaN without paths).
    most_likely_path : (N,) int64
        Its row in the path arrays (−1: none).
    """

    lookahead_s: np.ndarray
    path_positions: np.ndarray
    path_aircraft: np.ndarray
    path_probability: np.ndarray
    within_path: np.ndarray
    mean: np.ndarray
    most_likely: np.ndarray
    most_likely_path: np.ndarray


def combine_paths(paths: PathSet, pos: np.ndarray, within: np.ndarray, lookahead, residual=None,
                  residual_window_s: float | None = TrajectoryParams.residual_window_s) -> TrajectorySet:
    """Probability-weighted mean and most likely path per aircraft.

    mean = (Σ_n P(n) x_n(t) + r x_0(t)) / (Σ_n P(n) + r): the paths' probabilities renormalised
    over the aircraft's paths; with ``residual`` (x_0, the no-intent propagation) it is one more
    candidate of weight r = max(0, 1 − Σ_n P(n)), the probability of every path the search cut
    off (thesis §5.3.1 "residual probability"; §5.4.1: the no-intent trajectory as a candidate),
    at look-ahead times t ≤ ``residual_window_s`` (r = 0 beyond; None: every t);
    r = 0 for aircraft whose paths come from the informed search (they all reach the known goal).

    Parameters
    ----------
    paths : PathSet
    pos : (n, Q, 3)
        :meth:`PathTrajectories.positions` at ``lookahead``.
    within : (n, Q) bool
    lookahead : (Q,) s
    residual : (N, Q, 3), optional
        The residual candidate (mode-only propagation); default none.
    residual_window_s : float or None, s
        :class:`TrajectoryParams` ``residual_window_s`` (default 40 s).

    Returns
    -------
    TrajectorySet
    """
    N = paths.n_aircraft
    Q = pos.shape[1]
    off = paths.offsets
    w = paths.probability
    # per-aircraft sums over its own paths, added in path order (np.add.at is unbuffered and ordered): an
    # aircraft's prediction does not depend on the other aircraft of the call (a cumulative sum over
    # every path, differenced per aircraft, rounds with the paths before it)
    a = np.repeat(np.arange(N), np.diff(off))
    wsum = np.zeros(N)
    np.add.at(wsum, a, w)
    num = np.zeros((N, Q, 3))
    np.add.at(num, a, w[:, None, None] * pos)
    if residual is not None:
        # none for aircraft without paths, nor for informed ones (every candidate reaches the known goal)
        r = np.where((wsum > 0) & ~np.asarray(paths.informed, bool), np.maximum(1.0 - wsum, 0.0), 0.0)
        la = np.asarray(lookahead, float)
        rt = r[:, None] * (np.ones(Q) if residual_window_s is None else (la <= residual_window_s))[None, :]  # (N, Q)
        num = num + rt[:, :, None] * np.asarray(residual, float)
        wsum = wsum[:, None] + rt
    else:
        wsum = np.broadcast_to(wsum[:, None], (N, Q))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where((wsum > 0)[:, :, None], num / np.where(wsum > 0, wsum, 1.0)[:, :, None], np.nan)
    ml = np.full(N, -1, np.int64)
    if len(paths):
        order = np.lexsort((-paths.probability, -paths.first_probability, paths.aircraft))
        first_rows = order[np.searchsorted(paths.aircraft[order], np.arange(N))[paths.n_paths > 0]]
        ml[paths.n_paths > 0] = first_rows
    most = np.full((N, Q, 3), np.nan)
    has = ml >= 0
    most[has] = pos[ml[has]]
    return TrajectorySet(np.asarray(lookahead, float), pos, paths.aircraft, paths.probability, within, mean, most, ml)
