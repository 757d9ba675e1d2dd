"""Reference-path tracking for the traffic simulator (thesis appendix A.2), vectorised over aircraft.

Every aircraft follows its own waypoint path (a :class:`FlightPlan`); one batched
:class:`~hier_intent.dynamics.DubinsState` holds all of them and per-aircraft index arrays
hold each one's active segment. The control laws:

* **lateral pure pursuit** (eqs. A.6–A.7): a reference point lies L1 ahead on the path (the
  far intersection of a circle of radius L1 about the aircraft with the path, carried onto the
  next segment near a corner); η is the angle from the ground track to the line of sight,
  a_cmd = 2 V² sin η / L1 and Δψ = a_cmd Δt / V, i.e. the commanded turn rate
  ψ̇_cmd = 2 V sin η / L1 (|η| > 90° commands the full 2 V / L1 toward the point);
  L1 = T_L1 · V with a per-pilot time T_L1, so the largest commanded rate is 2 / T_L1 (or one
  constant distance, :attr:`GuidanceSettings.l1_distance_m`, the ``thesis`` traffic);
* **vertical pure pursuit** (eq. A.8, "the same law on flight path angle"): η_v = γ_ref − γ,
  γ_ref the flight path angle from the aircraft to the reference altitude L1 ahead,
  Δγ = 2 V sin(η_v) Δt / L1 and ż_cmd = V tan(γ + Δγ). Reference altitude: linear between
  waypoints when descending (glide paths), the next waypoint's altitude when climbing (climb
  at the best rate, then level; thesis: large steps are limited by the ż constraints);
* **airspeed** by minimum-time control (eq. A.10): u_V = (V_ref − V) / Δt, clipped by
  :func:`~hier_intent.dynamics.step` to the table A.1 acceleration limit (bang-bang);
* **take-off**: full acceleration on the runway, climb commanded; the dynamics keep ż = 0
  until V ≥ V_TO (55 kt), then the aircraft rotates (ż ramps at |z̈|max) and lifts off;
* **flare and landing**: on a segment that ends on the runway, once the sink meets the flare
  profile ż_f(h) = −(c + min(sqrt(2 a_f h), h / τ_f)) (or below :attr:`GuidanceSettings.flare_latch_m`)
  the vertical command follows ż_f. The square-root part decelerates the sink at a_f, the
  linear part (below h = 2 a_f τ_f²) makes h decay exponentially to a touchdown sink of
  c = ½ z̈max Δt (1 − Δt/τ_f), so the step to ż = 0 at contact stays inside |z̈| ≤ z̈max.
  The airspeed target is the pilot's touchdown speed. After touchdown: ground steering on the
  centreline (L1 = max(2.5 s · V, 30 m)), braking at the pilot's deceleration to taxi speed
  and to a stop at the last waypoint (full stop), or a roll to the next point and a new
  take-off (touch-and-go).

All commands go through :func:`hier_intent.dynamics.step`, so the table A.1 limits hold exactly
at every integration sub-step (default Δt = 0.2 s); the state is recorded every report period
(1 s). :func:`fly_plans` also records per-flight limit maxima over the sub-steps and the
touchdown and lift-off events (``TrueTrajectory.extra``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..dynamics import SURFACE_LAYER_M, DubinsState, step
from ..model import AircraftLimits, Behavior
from ..units import DEG, wrap_pi
from .trajectory import TrueTrajectory

__all__ = [
    "FlightPlan",
    "GuidanceSettings",
    "fly_plans",
    "pure_pursuit_turn_rate",
    "pure_pursuit_vertical_speed",
    "min_time_accel",
    "flare_vertical_speed",
    "touchdown_sink_rate",
    "LIMIT_STAT_KEYS",
]

#: Keys of ``TrueTrajectory.extra["limit_max"]`` (maxima over all integration sub-steps, SI).
LIMIT_STAT_KEYS = (
    "airspeed_min_air", "airspeed_max", "accel_max_air", "accel_max_ground", "climb_max",
    "descent_max", "vert_accel_max", "turn_rate_max", "turn_accel_max",
    "vertical_speed_on_ground_slow",
)


@dataclass(frozen=True)
class GuidanceSettings:
    """Integration and guidance constants shared by all pilots.

    Attributes
    ----------
    dt : float, s
        Integration sub-step Δt.
    report_period : float, s
        Recording period (ADS-B report period, 1 s); a multiple of ``dt``.
    l1_min_m : float, m
        Lower bound of the airborne L1 distance.
    l1_distance_m : float or None, m
        A constant airborne L1 distance for every pilot (thesis A.2: "a constant distance"; the
        ``thesis`` traffic); None (default): L1 = T_L1 · V with the pilot's T_L1.
    l1_final_fraction : float
        k: on the final approach L1 ≤ max(k · distance to go to the runway, ``l1_min_m``).
    l1_cross_track_factor : float
        c: on the final approach L1 ≥ c · |cross-track error|.
    l1_flare_m : float, m
        L1 bound below twice the surface-layer depth on a landing (de-crab as the wind fades).
    l1_ground_time_s, l1_ground_min_m : float
        Ground steering L1 = max(l1_ground_time_s · V, l1_ground_min_m).
    flare_decel : float, m/s²
        a_f, the sink deceleration of the flare (below z̈max = 1.016 m/s²).
    flare_tau : float, s
        τ_f, time constant of the final exponential part of the flare.
    flare_latch_m : float, m
        Below this height on a landing segment the flare starts whatever the sink.
    max_flight_path_angle : float, rad
        Clip of the commanded γ before ż = V tan γ (ż is limited anyway).
    max_duration_s : float, s
        A flight still active after this long is ended and flagged ``truncated``.
    surface_layer_m : float, m
        Depth of the surface wind layer passed to :func:`~hier_intent.dynamics.step`.
    """

    dt: float = 0.2
    report_period: float = 1.0
    l1_min_m: float = 150.0
    l1_distance_m: float | None = None
    l1_final_fraction: float = 0.3
    l1_flare_m: float = 80.0
    l1_cross_track_factor: float = 2.5
    l1_ground_time_s: float = 2.5
    l1_ground_min_m: float = 30.0
    flare_decel: float = 0.4
    flare_tau: float = 1.5
    flare_latch_m: float = 8.0
    max_flight_path_angle: float = 15.0 * DEG
    max_duration_s: float = 4.0 * 3600.0
    surface_layer_m: float = SURFACE_LAYER_M

    def __post_init__(self):
        if not (0.0 < self.dt <= self.report_period):
            raise ValueError(f"need 0 < dt <= report_period, got dt={self.dt}, report_period={self.report_period}")
        n = self.report_period / self.dt
        if abs(n - round(n)) > 1e-9:
            raise ValueError(f"report_period ({self.report_period} s) must be a multiple of dt ({self.dt} s)")
        if self.dt >= self.flare_tau:
            raise ValueError("dt must be smaller than flare_tau")
        if self.l1_distance_m is not None and not self.l1_distance_m >= self.l1_min_m:
            raise ValueError(f"l1_distance_m must be ≥ l1_min_m ({self.l1_min_m} m), got {self.l1_distance_m}")

    @property
    def substeps(self) -> int:
        """Integration sub-steps per report."""
        return int(round(self.report_period / self.dt))


@dataclass
class FlightPlan:
    """One flight's waypoint path, pilot parameters and labels (input of :func:`fly_plans`).

    Attributes
    ----------
    flight_id : str
    waypoints : ndarray, shape (W, 3), m
        ENU waypoints; ``waypoints[0]`` is the start position. W ≥ 2.
    speeds : ndarray, shape (W,), m/s
        For an airborne segment, the target airspeed of the segment *ending* at the waypoint;
        for a runway waypoint, the target ground speed of the roll toward it, 0 meaning "stop
        here" (full stop; the flight ends when stopped).
    ground : ndarray of bool, shape (W,)
        The waypoint is on the runway (its altitude must be 0). A segment from an airborne to a
        runway waypoint is a landing, from a runway to an airborne waypoint a take-off.
    start_heading : float, rad
    start_airspeed : float, m/s
    start_on_ground : bool
    wind : (float, float), m/s
        Constant wind (east, north) above the surface layer.
    l1_time_s : float, s
        T_L1 of this pilot (L1 = T_L1 · V).
    touchdown_speed, taxi_speed : float, m/s
    brake_decel : float, m/s²
        Braking deceleration on the roll-out (≤ the 3 kt/s ground limit).
    takeoff_climb_rate : float, m/s
        Vertical speed commanded at rotation.
    behavior : Behavior
    goal : str or None
    operation : str
    runway : str or None
    labels : tuple of str
        A name per waypoint (for plots and tests).
    extra : dict
        Copied into ``TrueTrajectory.extra``.
    """

    flight_id: str
    waypoints: np.ndarray
    speeds: np.ndarray
    ground: np.ndarray
    start_heading: float
    start_airspeed: float
    start_on_ground: bool
    wind: tuple[float, float]
    l1_time_s: float
    touchdown_speed: float
    taxi_speed: float
    brake_decel: float
    takeoff_climb_rate: float
    behavior: Behavior = Behavior.COMPLYING
    goal: str | None = None
    operation: str = ""
    runway: str | None = None
    labels: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.waypoints = np.asarray(self.waypoints, dtype=float)
        self.speeds = np.asarray(self.speeds, dtype=float)
        self.ground = np.asarray(self.ground, dtype=bool)
        W = len(self.waypoints)
        if self.waypoints.shape != (W, 3) or W < 2:
            raise ValueError(f"flight {self.flight_id}: waypoints must have shape (W>=2, 3), got {self.waypoints.shape}")
        if self.speeds.shape != (W,) or self.ground.shape != (W,):
            raise ValueError(f"flight {self.flight_id}: speeds and ground must have shape ({W},)")
        if not np.all(np.isfinite(self.waypoints)) or not np.all(np.isfinite(self.speeds)):
            raise ValueError(f"flight {self.flight_id}: non-finite waypoint or speed")
        if np.any(self.waypoints[self.ground, 2] != 0.0):
            raise ValueError(f"flight {self.flight_id}: runway waypoints must have altitude 0")
        seg = np.hypot(*np.diff(self.waypoints[:, :2], axis=0).T)
        if np.any(seg < 1.0):
            raise ValueError(f"flight {self.flight_id}: consecutive waypoints closer than 1 m")
        if self.start_on_ground != bool(self.ground[0]):
            raise ValueError(f"flight {self.flight_id}: start_on_ground must match ground[0]")
        if self.labels and len(self.labels) != W:
            raise ValueError(f"flight {self.flight_id}: need one label per waypoint")


# --------------------------------------------------------------------------- control laws


def pure_pursuit_turn_rate(ground_speed, eta, l1):
    """Lateral pure pursuit, eqs. A.6–A.7: ψ̇_cmd = a_cmd / V = 2 V sin η / L1.

    Parameters
    ----------
    ground_speed : array_like, m/s
        V (ground speed; the law is geometric in the ground frame).
    eta : array_like, rad
        Angle from the ground track to the line of sight to the reference point (positive:
        reference to the right). For |η| > 90° sin η is replaced by ±1 (turn at the full
        2 V / L1 toward the point instead of the vanishing sin η near 180°).
    l1 : array_like, m

    Returns
    -------
    ndarray, rad/s
    """
    eta = np.asarray(eta, float)
    s = np.where(np.abs(eta) > 0.5 * np.pi, np.sign(eta), np.sin(eta))
    return 2.0 * np.asarray(ground_speed, float) * s / np.asarray(l1, float)


def pure_pursuit_vertical_speed(speed, vertical_speed, gamma_ref, l1, dt, max_gamma=15.0 * DEG):
    """Vertical pure pursuit on flight path angle, eq. A.8, as a vertical-speed command.

    a_v = 2 V² sin(η_v) / L1 with η_v = γ_ref − γ, γ = atan(ż / V); over Δt the flight path
    angle changes by Δγ = a_v Δt / V, so ż_cmd = V tan(γ + Δγ) (γ + Δγ clipped to
    ±``max_gamma``). The earth-frame correction of eq. A.9 (÷ cos γ) is omitted as in the thesis
    (|γ| ≲ 5°).

    Parameters
    ----------
    speed : array_like, m/s
    vertical_speed : array_like, m/s
    gamma_ref : array_like, rad
    l1 : array_like, m
    dt : float, s
    max_gamma : float, rad

    Returns
    -------
    ndarray, m/s
    """
    V = np.maximum(np.asarray(speed, float), 1.0)
    gam = np.arctan2(np.asarray(vertical_speed, float), V)
    gam_cmd = np.clip(gam + 2.0 * V * np.sin(np.asarray(gamma_ref, float) - gam) * dt / np.asarray(l1, float),
                      -max_gamma, max_gamma)
    return V * np.tan(gam_cmd)


def min_time_accel(v_ref, v, dt):
    """Minimum-time airspeed tracking, eq. A.10: u_V = (V_ref − V) / Δt (the dynamics clip it)."""
    return (np.asarray(v_ref, float) - np.asarray(v, float)) / dt


def touchdown_sink_rate(settings: GuidanceSettings, limits: AircraftLimits) -> float:
    """c = ½ z̈max Δt (1 − Δt/τ_f), m/s: the sink at contact of the flare profile.

    With the exponential final flare, the last sub-step before contact has a sink of at most
    c / (1 − Δt/τ_f) = ½ z̈max Δt, so zeroing ż at contact changes ż by less than z̈max Δt.
    """
    return 0.5 * limits.vert_accel_max * settings.dt * (1.0 - settings.dt / settings.flare_tau)


def flare_vertical_speed(h, settings: GuidanceSettings, limits: AircraftLimits):
    """Flare profile ż_f(h) = −(c + min(sqrt(2 a_f h), h / τ_f)), m/s (h ≥ 0, m above the field).

    Along the square-root branch the sink decreases at a_f; along the linear branch (below
    h = 2 a_f τ_f²) |dż/dt| = |ż| / τ_f ≤ 2 a_f + c / τ_f (0.86 m/s² with the defaults, below
    z̈max = 1.016 m/s²), and h decays exponentially to the contact sink c
    (:func:`touchdown_sink_rate`).
    """
    h = np.maximum(np.asarray(h, float), 0.0)
    c = touchdown_sink_rate(settings, limits)
    return -(c + np.minimum(np.sqrt(2.0 * settings.flare_decel * h), h / settings.flare_tau))


# --------------------------------------------------------------------------- the batch


class _Batch:
    """Per-aircraft arrays of the flights being integrated (rows can be dropped when done)."""

    PER_ROW = ("fid", "n_wp", "l1_time", "v_td", "v_taxi", "a_brake", "climb_vs", "we", "wn", "idx", "flare")
    PER_WP = ("E", "N", "Z", "V", "G")

    def __init__(self, plans: list[FlightPlan]):
        n = len(plans)
        W = max(len(p.waypoints) for p in plans)
        self.E = np.empty((n, W))
        self.N = np.empty((n, W))
        self.Z = np.empty((n, W))
        self.V = np.empty((n, W))
        self.G = np.empty((n, W), dtype=bool)
        for r, p in enumerate(plans):  # one-off packing, not the hot loop
            w = len(p.waypoints)
            for arr, col in ((self.E, p.waypoints[:, 0]), (self.N, p.waypoints[:, 1]),
                             (self.Z, p.waypoints[:, 2]), (self.V, p.speeds), (self.G, p.ground)):
                arr[r, :w] = col
                arr[r, w:] = col[-1]
        self.fid = np.arange(n)
        self.n_wp = np.array([len(p.waypoints) for p in plans])
        self.l1_time = np.array([p.l1_time_s for p in plans], float)
        self.v_td = np.array([p.touchdown_speed for p in plans], float)
        self.v_taxi = np.array([p.taxi_speed for p in plans], float)
        self.a_brake = np.array([p.brake_decel for p in plans], float)
        self.climb_vs = np.array([p.takeoff_climb_rate for p in plans], float)
        self.we = np.array([p.wind[0] for p in plans], float)
        self.wn = np.array([p.wind[1] for p in plans], float)
        self.idx = np.ones(n, dtype=int)
        self.flare = np.zeros(n, dtype=bool)

    def keep(self, mask):
        for name in self.PER_ROW + self.PER_WP:
            setattr(self, name, getattr(self, name)[mask])

    def __len__(self):
        return len(self.fid)


def _segment(B: _Batch, rows, i, px, py):
    """Geometry of segment i−1 → i: start, end, length, unit vector, along-track s, cross-track."""
    ax, ay = B.E[rows, i - 1], B.N[rows, i - 1]
    bx, by = B.E[rows, i], B.N[rows, i]
    dx, dy = bx - ax, by - ay
    ln = np.maximum(np.hypot(dx, dy), 1e-6)
    ux, uy = dx / ln, dy / ln
    rx, ry = px - ax, py - ay
    s = rx * ux + ry * uy
    xt = rx * uy - ry * ux
    return ax, ay, bx, by, ln, ux, uy, s, xt


def _commands(st: DubinsState, B: _Batch, S: GuidanceSettings, L: AircraftLimits):
    """Guidance commands (u_V, ψ̇_cmd, ż_cmd) for every aircraft; advances B.idx and B.flare."""
    dt = S.dt
    rows = np.arange(len(B))
    px, py, h, V = st.east, st.north, st.alt, st.airspeed
    g = st.on_ground
    vge, vgn = st.ground_velocity(B.we, B.wn, S.surface_layer_m)
    Vg = np.hypot(vge, vgn)
    track = np.where(Vg > 0.5, np.arctan2(vge, vgn), st.heading)
    L1_air = np.maximum(B.l1_time * Vg, S.l1_min_m) if S.l1_distance_m is None else S.l1_distance_m
    L1 = np.where(g, np.maximum(S.l1_ground_time_s * Vg, S.l1_ground_min_m), L1_air)

    # Waypoint sequencing: passed abeam the end (a runway point followed by a take-off segment
    # only once on the ground: a floating aircraft keeps landing), the corner inside the L1
    # circle (airborne points), or a landing segment already on the ground.
    i = B.idx
    for it in range(5):
        ax, ay, bx, by, ln, ux, uy, s, xt = _segment(B, rows, i, px, py)
        gA, gB = B.G[rows, i - 1], B.G[rows, i]
        last = i >= B.n_wp - 1
        dist_b = np.hypot(px - bx, py - by)
        g_next = B.G[rows, np.minimum(i + 1, B.n_wp - 1)]
        adv = ~last & (((s >= ln) & (g | ~gB | g_next)) | (~gB & (dist_b < L1)) | (g & gB & ~gA))
        if it == 4 or not adv.any():
            break
        i = i + adv
    B.idx = i
    gB = B.G[rows, i]
    last = i >= B.n_wp - 1

    # Final approach: L1 shrinks with the distance to go to the runway (pilots line up
    # visually), L1 = min(T_L1 V, max(k d_rwy, c |xt|, L1_min)); d_rwy along the path to the
    # next runway waypoint when it ends this segment or the next one; the c |xt| bound keeps
    # the line-of-sight intercept angle ≤ asin(1/c) while still converging to the line.
    j = np.minimum(i + 1, B.n_wp - 1)
    cx, cy = B.E[rows, j], B.N[rows, j]
    lnc = np.maximum(np.hypot(cx - bx, cy - by), 1e-6)
    to_go = np.maximum(ln - s, 0.0)
    d_rwy = np.where(gB, to_go, np.where(B.G[rows, j] & ~last, to_go + lnc, np.inf))
    L1 = np.where(g, L1, np.minimum(L1, np.maximum(np.maximum(S.l1_final_fraction * d_rwy,
                                                              S.l1_cross_track_factor * np.abs(xt)),
                                                   S.l1_min_m)))
    # In the surface wind layer of a landing the crab must come off as the wind fades: tighter L1.
    low = ~g & gB & (h < 2.0 * S.surface_layer_m)
    L1 = np.where(low, np.minimum(L1, S.l1_flare_m), L1)

    # Reference point L1 ahead on the path (carried onto the next segment past the corner).
    ahead = np.sqrt(np.maximum(L1**2 - xt**2, (0.25 * L1) ** 2))
    s_ref = s + ahead
    over = s_ref - ln
    use_next = (over > 0.0) & ~last
    step_c = over / lnc  # beyond C the reference continues along B→C (never behind the aircraft)
    ref_x = np.where(use_next, bx + step_c * (cx - bx), ax + s_ref * ux)
    ref_y = np.where(use_next, by + step_c * (cy - by), ay + s_ref * uy)
    za, zb, zc = B.Z[rows, i - 1], B.Z[rows, i], B.Z[rows, j]
    z_cur = np.where(zb > za, zb, za + (zb - za) * np.clip(s_ref / ln, 0.0, 1.0))
    z_nxt = np.where(zc > zb, zc, zb + (zc - zb) * np.clip(over / lnc, 0.0, 1.0))
    z_ref = np.where(use_next, z_nxt, z_cur)

    # Lateral pure pursuit (eqs. A.6–A.7), on the ground track.
    eta = wrap_pi(np.arctan2(ref_x - px, ref_y - py) - track)
    tr_cmd = pure_pursuit_turn_rate(Vg, eta, L1)

    # Vertical pure pursuit (eq. A.8).
    d_ref = np.maximum(np.hypot(ref_x - px, ref_y - py), 1.0)
    gamma_ref = np.arctan2(z_ref - h, d_ref)
    vs_cmd = pure_pursuit_vertical_speed(Vg, st.vertical_speed, gamma_ref, L1, dt, S.max_flight_path_angle)

    # Flare on a landing segment (airborne, segment ends on the runway).
    landing = ~g & gB
    prof = flare_vertical_speed(h, S, L)
    flare = landing & (B.flare | (st.vertical_speed <= prof) | (h < S.flare_latch_m))
    B.flare = flare
    vs_cmd = np.where(flare, prof, vs_cmd)

    # Airspeed (eq. A.10) in the air; take-off, roll-out and braking on the ground.
    v_b = B.V[rows, i]
    a_air = min_time_accel(np.where(flare, B.v_td, v_b), V, dt)
    takeoff = g & ~gB
    d_rem = np.maximum(ln - s, 0.0)
    v_stop = np.minimum(B.v_taxi, np.sqrt(2.0 * B.a_brake * d_rem))
    v_ground_ref = np.where(v_b <= 0.0, v_stop, v_b)
    a_gnd = np.clip(min_time_accel(v_ground_ref, V, dt), -B.a_brake, L.accel_ground)
    accel = np.where(g, np.where(takeoff, L.accel_ground, a_gnd), a_air)
    vs_cmd = np.where(g, np.where(takeoff, B.climb_vs, 0.0), vs_cmd)

    stopped = g & last & gB & (v_b <= 0.0) & (V <= 0.0)
    passed_end = last & ~gB & (s >= ln)
    return accel, tr_cmd, vs_cmd, stopped | passed_end


def fly_plans(plans: list[FlightPlan], limits: AircraftLimits = AircraftLimits(),
              settings: GuidanceSettings = GuidanceSettings(), airspace_radius_m: float = np.inf,
              batch_size: int = 1024, progress: bool = False) -> list[TrueTrajectory]:
    """Fly every plan with the guidance laws and the Dubins dynamics; record true trajectories.

    Flights are integrated together (one batched state per batch of ``batch_size``) at
    ``settings.dt`` and recorded every ``settings.report_period``. A flight ends when it has
    stopped on the runway (full stop), passed its last airborne waypoint, left the airspace
    cylinder radius (``airspace_radius_m``) in the air, or after ``settings.max_duration_s``
    (then ``extra["truncated"]`` is True).

    Parameters
    ----------
    plans : list of FlightPlan
    limits : AircraftLimits
    settings : GuidanceSettings
    airspace_radius_m : float, m
    batch_size : int
    progress : bool
        Show a tqdm bar (flights finished).

    Returns
    -------
    list of TrueTrajectory
        In the order of ``plans``; t = 0 at each flight's start. ``extra`` holds the plan's
        ``extra`` plus ``limit_max`` (dict, :data:`LIMIT_STAT_KEYS`, maxima over sub-steps;
        ``airspeed_min_air`` is a minimum), ``touchdowns`` and ``liftoffs`` (lists of dicts with
        t, east, north, airspeed, heading, turn_rate, vertical_speed_before), ``truncated``,
        ``waypoints``, ``waypoint_labels``.
    """
    if batch_size < 1:
        raise ValueError("batch_size must be >= 1")
    ids = [p.flight_id for p in plans]
    if len(set(ids)) != len(ids):
        raise ValueError("flight ids of the plans must be unique")
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(plans), desc="airport operations", unit="flight")
    out: list[TrueTrajectory] = []
    try:
        for b0 in range(0, len(plans), batch_size):
            out.extend(_fly_batch(plans[b0:b0 + batch_size], limits, settings, airspace_radius_m, bar))
    finally:
        if bar is not None:
            bar.close()
    return out


_REC = ("east", "north", "alt", "v_east", "v_north", "v_up", "airspeed", "heading", "turn_rate", "on_ground")


def _update_limit_stats(stats: dict, B: "_Batch", st: DubinsState, new: DubinsState, dt: float,
                        L: AircraftLimits) -> None:
    """Running extremes of the table A.1 quantities over one sub-step st → new (per flight of the batch)."""
    def upd(key, rows_mask, value, fn):
        if rows_mask.any():
            f = B.fid[rows_mask]
            stats[key][f] = fn(stats[key][f], value[rows_mask])

    air = ~st.on_ground & ~new.on_ground
    gnd = st.on_ground & new.on_ground
    dv = np.abs(new.airspeed - st.airspeed) / dt
    allm = np.ones(len(B), dtype=bool)
    upd("airspeed_min_air", ~new.on_ground, new.airspeed, np.minimum)
    upd("airspeed_max", allm, new.airspeed, np.maximum)
    upd("accel_max_air", air, dv, np.maximum)
    upd("accel_max_ground", gnd, dv, np.maximum)
    upd("climb_max", allm, new.vertical_speed, np.maximum)
    upd("descent_max", allm, -new.vertical_speed, np.maximum)
    upd("vert_accel_max", allm, np.abs(new.vertical_speed - st.vertical_speed) / dt, np.maximum)
    upd("turn_rate_max", allm, np.abs(new.turn_rate), np.maximum)
    upd("turn_accel_max", allm, np.abs(new.turn_rate - st.turn_rate) / dt, np.maximum)
    upd("vertical_speed_on_ground_slow", new.on_ground & (new.airspeed < L.v_takeoff),
        np.abs(new.vertical_speed), np.maximum)


def _record_ground_events(events: dict, B: "_Batch", st: DubinsState, new: DubinsState, t_now: float) -> None:
    """Touchdowns and lift-offs between st and new (time ``t_now``, s), appended per flight."""
    touch = ~st.on_ground & new.on_ground
    lift = st.on_ground & ~new.on_ground
    if not (touch.any() or lift.any()):
        return
    for kind, m in (("touchdowns", touch), ("liftoffs", lift)):
        for r in np.flatnonzero(m):
            events[kind][B.fid[r]].append({
                "t": float(t_now), "east": float(new.east[r]), "north": float(new.north[r]),
                "airspeed": float(new.airspeed[r]), "heading": float(new.heading[r]),
                "turn_rate": float(new.turn_rate[r]),
                "vertical_speed_before": float(st.vertical_speed[r])})


def _batch_trajectories(plans, rec_rows: list, rec_k: list, rec_vals: list, stats: dict, events: dict,
                        truncated: np.ndarray, T: float) -> list[TrueTrajectory]:
    """The records of a batch (flight index, report index, state) as one TrueTrajectory per plan."""
    n = len(plans)
    rows = np.concatenate(rec_rows)
    ks = np.concatenate(rec_k)
    vals = np.concatenate(rec_vals)
    order = np.lexsort((ks, rows))
    rows, ks, vals = rows[order], ks[order], vals[order]
    bounds = np.searchsorted(rows, np.arange(n + 1))
    out = []
    for f, p in enumerate(plans):  # one slice per flight
        a, b = bounds[f], bounds[f + 1]
        v = vals[a:b]
        extra = dict(p.extra)
        extra.update({
            "limit_max": {key: float(stats[key][f]) for key in LIMIT_STAT_KEYS},
            "touchdowns": events["touchdowns"][f], "liftoffs": events["liftoffs"][f],
            "truncated": bool(truncated[f]),
            "waypoints": p.waypoints.copy(), "waypoint_labels": tuple(p.labels),
        })
        out.append(TrueTrajectory(
            flight_id=p.flight_id, t=ks[a:b] * T,
            east=v[:, 0].copy(), north=v[:, 1].copy(), alt=v[:, 2].copy(),
            v_east=v[:, 3].copy(), v_north=v[:, 4].copy(), v_up=v[:, 5].copy(),
            airspeed=v[:, 6].copy(), heading=v[:, 7].copy(), turn_rate=v[:, 8].copy(),
            on_ground=v[:, 9].astype(bool), behavior=p.behavior, goal=p.goal,
            operation=p.operation, runway=p.runway, wind=(float(p.wind[0]), float(p.wind[1])),
            extra=extra))
    return out


def _fly_batch(plans, L: AircraftLimits, S: GuidanceSettings, radius: float, bar) -> list[TrueTrajectory]:
    """Fly plans together (sub-steps of ``S.dt``, a record every ``S.report_period``) until each has
    finished, left the airspace or reached ``S.max_duration_s``."""
    n = len(plans)
    B = _Batch(plans)
    st = DubinsState.create(B.E[:, 0], B.N[:, 0], B.Z[:, 0],
                            np.array([p.start_airspeed for p in plans]),
                            np.array([p.start_heading for p in plans]), 0.0, 0.0,
                            np.array([p.start_on_ground for p in plans]))
    dt, T, nsub = S.dt, S.report_period, S.substeps
    big = np.inf
    stats = {k: np.full(n, -big) for k in LIMIT_STAT_KEYS}
    stats["airspeed_min_air"] = np.full(n, big)
    events: dict = {"touchdowns": [[] for _ in range(n)], "liftoffs": [[] for _ in range(n)]}
    truncated = np.zeros(n, dtype=bool)
    rec_rows: list = []
    rec_k: list = []
    rec_vals: list = []

    def record(k):
        ve, vn = st.ground_velocity(B.we, B.wn, S.surface_layer_m)
        rec_rows.append(B.fid.copy())
        rec_k.append(np.full(len(B), k))
        rec_vals.append(np.column_stack([st.east, st.north, st.alt, ve, vn, st.vertical_speed,
                                         st.airspeed, st.heading, st.turn_rate, st.on_ground]))

    record(0)
    k = 0
    kmax = int(np.ceil(S.max_duration_s / T))
    while len(B):
        done = np.zeros(len(B), dtype=bool)
        for i_sub in range(nsub):
            accel, tr_cmd, vs_cmd, fin = _commands(st, B, S, L)
            done |= fin
            new = step(st, accel, tr_cmd, vs_cmd, dt, L, B.we, B.wn, S.surface_layer_m)
            _update_limit_stats(stats, B, st, new, dt, L)  # from consecutive sub-steps (thesis table A.1)
            _record_ground_events(events, B, st, new, k * T + (i_sub + 1) * dt)
            st = new
        k += 1
        record(k)
        done |= ~st.on_ground & (np.hypot(st.east, st.north) > radius)
        if k >= kmax:
            truncated[B.fid[~done]] = True
            done[:] = True
        if done.any():
            keep = ~done
            B.keep(keep)
            st = st.subset(keep)
            if bar is not None:
                bar.update(int(done.sum()))
    return _batch_trajectories(plans, rec_rows, rec_k, rec_vals, stats, events, truncated, T)
