"""Aircraft dynamics for simulation: the Dubins airplane with the limits of thesis table A.1.

Thesis appendix A, eqs. A.1–A.5::

    ξ̇ = V sin ψ + f(z) w_ξ,   η̇ = V cos ψ + f(z) w_η,   ż = u_z,   V̇ = u_V,   ψ̇ = u_ψ

with V the airspeed, ψ the heading (clockwise from north) and (w_ξ, w_η) a constant wind (the
ground track differs from the heading when there is wind). The control inputs are rate-limited
so that every limit of table A.1 holds *exactly* after each step:

* |V̇| ≤ 1 kt/s in the air, ≤ 3 kt/s on the ground; 50 ≤ V ≤ 130 kt in the air;
* −1000 ≤ ż ≤ 700 ft/min; |z̈| ≤ 200 ft/min/s; ż = 0 on the ground below take-off speed;
* |ψ̇| ≤ 10 °/s; |ψ̈| ≤ 5 °/s².

**Surface wind layer.** f(z) = clip(z / h_s, 0, 1) scales the wind linearly to zero over the
lowest h_s = :data:`SURFACE_LAYER_M` (10 m) above the field (a simplified wind gradient). At the
runway surface the wind is therefore zero, so the ground velocity, V and ψ are continuous
through touchdown and lift-off (no crab-angle or headwind jump), ground speed equals airspeed
on the ground and the take-off test V ≥ V_TO is an airspeed test. Above h_s (every airborne
flight except the last seconds of a landing or the first of a take-off) the wind is constant.

On the ground the aircraft rolls along its heading at V and may steer (nose-wheel steering,
with the same |ψ̇|, |ψ̈| limits, so the turn rate is continuous through touchdown); it lifts off
once V ≥ V_TO and a climb is commanded. Everything is vectorised over a leading batch axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import AircraftLimits

__all__ = ["DubinsState", "step", "STATE_FIELDS", "SURFACE_LAYER_M", "wind_factor", "turn_arc"]

#: Column order of the packed state array used by :func:`step`.
STATE_FIELDS = ("east", "north", "alt", "airspeed", "heading", "turn_rate", "vertical_speed")

#: Depth h_s of the surface wind layer, m: the wind grows linearly from 0 at the field to its
#: full value at h_s (see the module docstring).
SURFACE_LAYER_M = 10.0


def wind_factor(alt, surface_layer_m: float = SURFACE_LAYER_M):
    """f(z) = clip(z / h_s, 0, 1), the fraction of the wind felt at altitude ``alt`` (m above field)."""
    if surface_layer_m <= 0.0:
        return np.where(np.asarray(alt, float) > 0.0, 1.0, 0.0)
    return np.clip(np.asarray(alt, float) / surface_layer_m, 0.0, 1.0)


@dataclass
class DubinsState:
    """Batched Dubins-airplane state (all arrays shape (N,), SI units).

    Attributes
    ----------
    east, north, alt : m (ENU, altitude above the field)
    airspeed : m/s (equal to the ground speed on the ground, where the wind is zero)
    heading : rad, clockwise from north
    turn_rate : rad/s (ψ̇, positive right)
    vertical_speed : m/s (ż)
    on_ground : bool
    """

    east: np.ndarray
    north: np.ndarray
    alt: np.ndarray
    airspeed: np.ndarray
    heading: np.ndarray
    turn_rate: np.ndarray
    vertical_speed: np.ndarray
    on_ground: np.ndarray

    @classmethod
    def create(cls, east, north, alt, airspeed, heading, turn_rate=0.0, vertical_speed=0.0,
               on_ground=False) -> "DubinsState":
        """Broadcast scalars or arrays into a batched state."""
        arrs = np.broadcast_arrays(*[np.atleast_1d(np.asarray(x, dtype=float)) for x in
                                     (east, north, alt, airspeed, heading, turn_rate, vertical_speed)])
        n = arrs[0].shape
        g = np.broadcast_to(np.asarray(on_ground, dtype=bool), n).copy()
        return cls(*[a.astype(float).copy() for a in arrs], on_ground=g)

    def copy(self) -> "DubinsState":
        return DubinsState(*(getattr(self, f).copy() for f in STATE_FIELDS), on_ground=self.on_ground.copy())

    def subset(self, index) -> "DubinsState":
        """The aircraft selected by ``index`` (boolean mask or integer array)."""
        return DubinsState(*(getattr(self, f)[index] for f in STATE_FIELDS), on_ground=self.on_ground[index])

    def ground_velocity(self, wind_east=0.0, wind_north=0.0, surface_layer_m: float = SURFACE_LAYER_M):
        """Ground velocity (east, north), m/s: air velocity plus the wind felt at the altitude."""
        f = np.where(self.on_ground, 0.0, wind_factor(self.alt, surface_layer_m))
        ve = self.airspeed * np.sin(self.heading) + f * wind_east
        vn = self.airspeed * np.cos(self.heading) + f * wind_north
        return ve, vn


def step(s: DubinsState, accel_cmd, turn_rate_cmd, vertical_speed_cmd, dt: float,
         limits: AircraftLimits = AircraftLimits(), wind_east=0.0, wind_north=0.0,
         surface_layer_m: float = SURFACE_LAYER_M) -> DubinsState:
    """Advance the batched Dubins airplane by ``dt`` seconds under rate-limited commands.

    Parameters
    ----------
    s : DubinsState
        Current state, batch shape (N,).
    accel_cmd : array_like, shape (N,) or scalar, m/s²
        Commanded longitudinal acceleration u_V (clipped to the table A.1 limit).
    turn_rate_cmd : array_like, rad/s
        Commanded turn rate u_ψ; ψ̇ moves toward it at most |ψ̈|max·dt per step (also on the
        ground: nose-wheel steering).
    vertical_speed_cmd : array_like, m/s
        Commanded vertical speed u_z; ż moves toward it at most |z̈|max·dt per step.
    dt : float, s
    limits : AircraftLimits
    wind_east, wind_north : array_like, m/s
        Wind velocity above the surface layer (the direction the air moves toward).
    surface_layer_m : float, m
        Depth h_s of the surface wind layer (:func:`wind_factor`).

    Returns
    -------
    DubinsState
        The new state (a new object; ``s`` is not modified). After every step:
        |ΔV| ≤ a_max dt, |Δψ̇| ≤ ψ̈max dt, |Δż| ≤ z̈max dt (also at touchdown when the
        incoming sink is below z̈max dt), and the range limits of table A.1.
    """
    L = limits
    n = s.east.shape
    ground = s.on_ground
    # Longitudinal: |V̇| ≤ accel limit, V within [v_min, v_max] in the air.
    a_lim = np.where(ground, L.accel_ground, L.accel_air)
    u_v = np.clip(np.broadcast_to(np.asarray(accel_cmd, float), n), -a_lim, a_lim)
    v = s.airspeed + u_v * dt
    v = np.where(ground, np.clip(v, 0.0, L.v_max), np.clip(v, L.v_min, L.v_max))
    # Lateral: |ψ̈| ≤ turn_accel_max, |ψ̇| ≤ turn_rate_max (in the air and steering on the ground).
    tr_cmd = np.broadcast_to(np.asarray(turn_rate_cmd, float), n)
    dtr = np.clip(tr_cmd - s.turn_rate, -L.turn_accel_max * dt, L.turn_accel_max * dt)
    tr = np.clip(s.turn_rate + dtr, -L.turn_rate_max, L.turn_rate_max)
    # Vertical: |z̈| ≤ vert_accel_max, −descent_max ≤ ż ≤ climb_max; ż = 0 on the ground below V_TO.
    vs_cmd = np.broadcast_to(np.asarray(vertical_speed_cmd, float), n)
    vs_cmd = np.where(ground & (v < L.v_takeoff), 0.0, vs_cmd)
    vs_cmd = np.where(ground, np.maximum(vs_cmd, 0.0), vs_cmd)
    dvs = np.clip(vs_cmd - s.vertical_speed, -L.vert_accel_max * dt, L.vert_accel_max * dt)
    vs = np.clip(s.vertical_speed + dvs, -L.descent_max, L.climb_max)
    alt = s.alt + 0.5 * (s.vertical_speed + vs) * dt
    # Kinematics (eqs. A.1–A.3), trapezoidal in heading and speed; wind of the mid-step altitude.
    f = wind_factor(0.5 * (s.alt + np.maximum(alt, 0.0)), surface_layer_m)
    hdg_mid = s.heading + 0.5 * (s.turn_rate + tr) * dt
    v_mid = 0.5 * (s.airspeed + v)
    east = s.east + (v_mid * np.sin(hdg_mid) + f * wind_east) * dt
    north = s.north + (v_mid * np.cos(hdg_mid) + f * wind_north) * dt
    heading = np.mod(s.heading + 0.5 * (s.turn_rate + tr) * dt, 2.0 * np.pi)
    # Touchdown: at or below the field the aircraft is on the ground with ż = 0; a positive
    # ż lifts a rolling aircraft (only possible at V ≥ V_TO, see above).
    touch = alt <= 0.0
    alt = np.maximum(alt, 0.0)
    on_ground = touch
    vs = np.where(on_ground, 0.0, vs)
    return DubinsState(east, north, alt, v, heading, tr, vs, on_ground)


def turn_arc(speed, heading, turn_rate, t):
    """Horizontal displacement after ``t`` s of a constant-rate turn (exact arc; thesis eqs. 5.35–5.36).

    The chord of the arc has length V t sinc(ψ̇t/2) and points along ψ + ψ̇t/2, so

        Δξ = V t sinc(ψ̇t/2) sin(ψ + ψ̇t/2),   Δη = V t sinc(ψ̇t/2) cos(ψ + ψ̇t/2),

    which tends to the straight line V t (sin ψ, cos ψ) as ψ̇ → 0 (no division by ψ̇).

    Parameters
    ----------
    speed : array-like, m/s
        Horizontal speed V.
    heading : array-like, rad
        Heading ψ, clockwise from north.
    turn_rate : array-like, rad/s
        ψ̇ (positive: to the right).
    t : array-like, s
        Times since the start of the turn. All four broadcast together.

    Returns
    -------
    east, north : ndarray, m
        Δξ and Δη, of the broadcast shape.
    """
    t = np.asarray(t, float)
    half = 0.5 * np.asarray(turn_rate, float) * t
    chord = np.asarray(speed, float) * t * np.sinc(half / np.pi)
    mid = np.asarray(heading, float) + half
    return chord * np.sin(mid), chord * np.cos(mid)
