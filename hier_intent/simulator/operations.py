"""Airport-operations database (thesis appendix A.3): waypoint sequences for traffic-pattern flights.

Each flight is a chain of behaviors (thesis §2.2 and A.3), sampled with an explicit
``numpy.random.Generator``:

* arrivals (:data:`ARRIVALS`): ``entry45`` (45° entry to the downwind abeam midfield),
  ``left_base`` / ``right_base`` (join the base leg from the pattern side / the other side),
  ``straight_in`` (on the extended final), ``teardrop`` (overfly midfield 500–1,000 ft above
  pattern altitude from the non-pattern side, descend outbound, turn back onto the 45° entry),
  ``right_pattern`` (non-standard: a 45° entry and circuits on the side opposite to the
  published one, i.e. right traffic where left traffic is published);
* ends of an approach (:data:`APPROACH_ENDS`): ``full_stop`` (land, brake, taxi, stop on the
  runway), ``touch_and_go`` (land, roll, take off again), ``missed_approach`` (go around low
  over the runway and climb on the upwind leg);
* ``circuit``: one closed traffic circuit (upwind, crosswind, downwind, base, final);
* ``takeoff`` (a departure's first behavior: from the threshold of the runway in use);
* departures (:data:`DEPARTURES`): ``depart_straight`` (runway heading), ``depart_left`` /
  ``depart_right`` (runway heading to near pattern altitude, then 45° left / right),
  ``depart_downwind`` (crosswind, downwind, then 45° out from the downwind), each to beyond the
  airspace edge.

Grammar (:func:`validate_sequence`): an arrival or ``takeoff``; after an arrival or a
``circuit`` an approach end; after ``takeoff``, ``touch_and_go`` or ``missed_approach`` a
``circuit`` or a departure; ``full_stop`` and the departures end the flight. Example:
``entry45+missed_approach+circuit+full_stop``.

Geometry. Waypoints are placed relative to the runway end in use (:class:`RunwayEnd`,
:meth:`RunwayEnd.pattern_points`, one draw of the pattern per circuit with its own downwind
offset and altitude, see :class:`VFRDisplacement`) and then each is displaced at random to model
VFR navigation accuracy. The runway in use is the into-the-wind end
(:meth:`Airport.runway_for_wind`) of a constant wind drawn per flight (:class:`WindModel`)
unless given. Arrivals start a few NM out (:func:`arrival_start_range`) at or above pattern
altitude; departures start at rest on the runway.

Labels: behavior COMPLYING; goal = the runway end the flight finally lands on (``full_stop``),
else None; operation = ``"+".join(behaviors)``; runway = the runway end in use.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..airports import Airport, RunwayEnd
from ..model import AircraftLimits, Behavior
from ..units import DEG, FPM, FT, KT, NM
from .guidance import FlightPlan

__all__ = [
    "ARRIVALS", "APPROACH_ENDS", "DEPARTURES", "BEHAVIORS",
    "VFRDisplacement", "PilotModel", "WindModel", "OperationMix",
    "sample_sequence", "validate_sequence", "build_plan", "sample_plan", "arrival_start_range",
    "RUNWAY_WIDTH_M", "touchdown_zone_length", "runway_coordinates", "touchdown_checks",
]

ARRIVALS = ("entry45", "left_base", "right_base", "straight_in", "teardrop", "right_pattern")
APPROACH_ENDS = ("full_stop", "touch_and_go", "missed_approach")
DEPARTURES = ("depart_straight", "depart_left", "depart_right", "depart_downwind")
#: Every behavior of the database (thesis appendix A.3).
BEHAVIORS = ARRIVALS + APPROACH_ENDS + ("circuit", "takeoff") + DEPARTURES

#: Runway width used for the touchdown check (100 ft; the airport data give no widths).
RUNWAY_WIDTH_M = 100.0 * FT


def touchdown_zone_length(end: RunwayEnd) -> float:
    """Length of the touchdown zone from the threshold: min(3,000 ft, half the runway), m."""
    return float(min(3000.0 * FT, 0.5 * end.length))


@dataclass(frozen=True)
class VFRDisplacement:
    """Random displacement of waypoints (VFR navigation accuracy), standard deviations in m.

    Each waypoint gets independent zero-mean Gaussian offsets in the runway frame (along the
    landing direction, across it, vertical), by waypoint class:

    * ``pattern`` points (crosswind/downwind/base corners, 45° entry point): ``pattern_sd_m``
      (100 m) along and across, ``vertical_sd_m`` (50 ft) vertically;
    * ``centreline`` points (final-approach turn and fix, departure climb point; kept aligned
      with the runway): ``centreline_along_sd_m`` (100 m) along, ``centreline_cross_sd_m`` (10 m)
      across, ``vertical_sd_m`` vertically;
    * ``far`` points (start-of-entry, teardrop, base-entry and departure points a mile or more
      out): ``far_sd_m`` (0.2 NM) along and across, ``far_vertical_sd_m`` (100 ft);
    * runway points are not displaced (their along-runway positions are drawn uniformly, see
      :func:`build_plan`).

    In addition each circuit (the pattern flown once) scales the nominal downwind offset by
    exp(N(0, ``offset_log_sd``²)) (0.15: ±15 %) and shifts the pattern altitude by
    N(0, ``pattern_altitude_sd_m``²) (50 ft).
    """

    pattern_sd_m: float = 100.0
    centreline_along_sd_m: float = 100.0
    centreline_cross_sd_m: float = 10.0
    far_sd_m: float = 0.2 * NM
    vertical_sd_m: float = 50.0 * FT
    far_vertical_sd_m: float = 100.0 * FT
    offset_log_sd: float = 0.15
    pattern_altitude_sd_m: float = 50.0 * FT

    def sds(self, kind: str) -> tuple[float, float, float]:
        """(along, across, vertical) s.d. of waypoint class ``kind``, m."""
        if kind == "pattern":
            return self.pattern_sd_m, self.pattern_sd_m, self.vertical_sd_m
        if kind == "centreline":
            return self.centreline_along_sd_m, self.centreline_cross_sd_m, self.vertical_sd_m
        if kind == "far":
            return self.far_sd_m, self.far_sd_m, self.far_vertical_sd_m
        if kind == "exact":
            return 0.0, 0.0, 0.0
        raise ValueError(f"unknown waypoint class {kind!r}")


@dataclass(frozen=True)
class PilotModel:
    """Per-flight pilot parameters, each drawn uniformly from its (low, high) range.

    Speeds in kt (airspeeds in the air, ground speeds on the ground), decelerations in kt/s,
    climb rate in ft/min, T_L1 in s (largest commanded turn rate 2 / T_L1: 4.4–6.4 °/s).
    """

    cruise_kt: tuple[float, float] = (90.0, 115.0)
    pattern_kt: tuple[float, float] = (75.0, 90.0)
    base_kt: tuple[float, float] = (68.0, 78.0)
    final_kt: tuple[float, float] = (60.0, 68.0)
    touchdown_kt: tuple[float, float] = (52.0, 57.0)
    climb_kt: tuple[float, float] = (68.0, 80.0)
    taxi_kt: tuple[float, float] = (8.0, 15.0)
    roll_kt: tuple[float, float] = (40.0, 48.0)
    brake_kt_per_s: tuple[float, float] = (1.5, 2.8)
    takeoff_climb_fpm: tuple[float, float] = (500.0, 700.0)
    l1_time_s: tuple[float, float] = (18.0, 26.0)

    def sample(self, rng: np.random.Generator) -> dict:
        """One pilot: a dict of SI values (m/s, m/s², s)."""
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        return {
            "cruise": u(self.cruise_kt) * KT, "pattern": u(self.pattern_kt) * KT,
            "base": u(self.base_kt) * KT, "final": u(self.final_kt) * KT,
            "touchdown": u(self.touchdown_kt) * KT, "climb": u(self.climb_kt) * KT,
            "taxi": u(self.taxi_kt) * KT, "roll": u(self.roll_kt) * KT,
            "brake": u(self.brake_kt_per_s) * KT, "climb_rate": u(self.takeoff_climb_fpm) * FPM,
            "l1_time": u(self.l1_time_s),
        }


@dataclass(frozen=True)
class WindModel:
    """Constant wind per flight: direction uniform, speed Weibull(k=2, scale) clipped to max."""

    scale_kt: float = 9.0
    max_kt: float = 20.0

    def sample(self, rng: np.random.Generator) -> tuple[float, float]:
        """(east, north) wind, m/s, the direction the air moves toward."""
        speed = min(self.scale_kt * rng.weibull(2.0), self.max_kt) * KT
        direction = rng.uniform(0.0, 2.0 * np.pi)
        return float(speed * np.sin(direction)), float(speed * np.cos(direction))


@dataclass(frozen=True)
class OperationMix:
    """Probabilities of the behavior chain (:func:`sample_sequence`).

    Attributes
    ----------
    p_departure : float
        A flight starts with ``takeoff`` (else with an arrival).
    arrival_weights : tuple of float
        Over :data:`ARRIVALS`.
    approach_end_weights : tuple of float
        Over :data:`APPROACH_ENDS`.
    p_circuit : float
        After ``takeoff``, ``touch_and_go`` or ``missed_approach``: fly another circuit
        (else depart).
    departure_weights : tuple of float
        Over :data:`DEPARTURES`.
    max_circuits : int
        After this many circuits the next approach ends in a full stop.
    """

    p_departure: float = 0.35
    arrival_weights: tuple[float, ...] = (0.30, 0.12, 0.10, 0.18, 0.12, 0.18)
    approach_end_weights: tuple[float, ...] = (0.55, 0.30, 0.15)
    p_circuit: float = 0.55
    departure_weights: tuple[float, ...] = (0.25, 0.25, 0.25, 0.25)
    max_circuits: int = 3

    def __post_init__(self):
        for name, w, n in (("arrival_weights", self.arrival_weights, len(ARRIVALS)),
                           ("approach_end_weights", self.approach_end_weights, len(APPROACH_ENDS)),
                           ("departure_weights", self.departure_weights, len(DEPARTURES))):
            w = np.asarray(w, float)
            if w.shape != (n,) or np.any(w < 0) or not np.isclose(w.sum(), 1.0):
                raise ValueError(f"{name} must be {n} non-negative weights summing to 1")
        if not (0.0 <= self.p_departure <= 1.0 and 0.0 <= self.p_circuit <= 1.0):
            raise ValueError("p_departure and p_circuit must be probabilities")
        if self.max_circuits < 0:
            raise ValueError("max_circuits must be >= 0")


def sample_sequence(rng: np.random.Generator, mix: OperationMix = OperationMix()) -> tuple[str, ...]:
    """Draw a behavior chain from the grammar (module docstring) with the probabilities of ``mix``."""
    def pick(names, w):
        return names[int(rng.choice(len(names), p=np.asarray(w, float)))]

    circuits = 0
    if rng.random() < mix.p_departure:
        seq, state = ["takeoff"], "climbout"
    else:
        seq, state = [pick(ARRIVALS, mix.arrival_weights)], "final"
    while True:
        if state == "final":
            end = "full_stop" if circuits >= mix.max_circuits else pick(APPROACH_ENDS, mix.approach_end_weights)
            seq.append(end)
            if end == "full_stop":
                return tuple(seq)
            state = "climbout"
        else:
            if circuits < mix.max_circuits and rng.random() < mix.p_circuit:
                seq.append("circuit")
                circuits += 1
                state = "final"
            else:
                seq.append(pick(DEPARTURES, mix.departure_weights))
                return tuple(seq)


def validate_sequence(seq) -> tuple[str, ...]:
    """Check a behavior chain against the grammar; returns it as a tuple.

    Raises
    ------
    ValueError
        Unknown behavior or a chain the grammar does not allow (with the reason).
    """
    seq = tuple(seq)
    if not seq:
        raise ValueError("empty behavior sequence")
    for b in seq:
        if b not in BEHAVIORS:
            raise ValueError(f"unknown behavior {b!r}; known: {BEHAVIORS}")
    if seq[0] in ARRIVALS:
        state = "final"
    elif seq[0] == "takeoff":
        state = "climbout"
    else:
        raise ValueError(f"a flight starts with an arrival or 'takeoff', not {seq[0]!r}")
    for k, b in enumerate(seq[1:], start=1):
        if state == "end":
            raise ValueError(f"{seq[k - 1]!r} ends the flight; nothing may follow")
        if state == "final":
            if b not in APPROACH_ENDS:
                raise ValueError(f"after {seq[k - 1]!r} comes an approach end {APPROACH_ENDS}, not {b!r}")
            state = "end" if b == "full_stop" else "climbout"
        else:
            if b == "circuit":
                state = "final"
            elif b in DEPARTURES:
                state = "end"
            else:
                raise ValueError(f"after {seq[k - 1]!r} comes 'circuit' or a departure, not {b!r}")
    if state != "end":
        raise ValueError(f"sequence {seq} does not end with 'full_stop' or a departure")
    return seq


def arrival_start_range(airport: Airport) -> tuple[float, float]:
    """Range of an arrival's start distance from the airport, m: [min(3 NM, R/2), min(6 NM, 0.85 R)]."""
    R = airport.airspace_radius_m
    return float(min(3.0 * NM, 0.5 * R)), float(min(6.0 * NM, 0.85 * R))


# --------------------------------------------------------------------------- plan building


class _Frame:
    """Runway frame of one flight: x along the landing direction from the threshold, y toward
    the side of the pattern flown (the published side, or the other one for right_pattern)."""

    def __init__(self, end: RunwayEnd, side: str):
        self.end = end if side == end.pattern_side else replace(end, pattern_side=side)
        self.d = self.end.direction
        self.nrm = self.end.pattern_normal
        self.thr = np.asarray(self.end.threshold, float)
        self.length = self.end.length

    def enu(self, x, y):
        return self.thr + x * self.d + y * self.nrm

    def local(self, p):
        r = np.asarray(p[:2], float) - self.thr
        return float(r @ self.d), float(r @ self.nrm)


class _Builder:
    """Accumulates waypoints (runway frame → ENU) with their speeds, runway flags and labels."""

    def __init__(self, frame: _Frame, rng, disp: VFRDisplacement, airport: Airport, pilot: dict):
        self.f, self.rng, self.disp, self.ap, self.p = frame, rng, disp, airport, pilot
        self.pts, self.v, self.g, self.lab = [], [], [], []

    def add(self, x, y, z, v, label, kind="pattern", ground=False):
        sa, sc, sz = self.disp.sds(kind)
        if not ground:
            x, y, z = x + sa * self.rng.standard_normal(), y + sc * self.rng.standard_normal(), \
                z + sz * self.rng.standard_normal()
        xy = self.f.enu(x, y)
        self.pts.append([xy[0], xy[1], 0.0 if ground else float(z)])
        self.v.append(float(v))
        self.g.append(bool(ground))
        self.lab.append(label)

    def add_enu(self, e, n, z, v, label, kind="far"):
        x, y = self.f.local((e, n))
        self.add(x, y, z, v, label, kind)

    # -- pattern geometry of one circuit (RunwayEnd.pattern_points with a drawn offset/altitude)
    def circuit_points(self):
        ap, d = self.ap, self.disp
        L = ap.pattern_offset_m * float(np.exp(d.offset_log_sd * self.rng.standard_normal()))
        pa = ap.pattern_altitude_m + d.pattern_altitude_sd_m * self.rng.standard_normal()
        pts = self.f.end.pattern_points(L, pa)
        loc = {k: self.f.local(v) + (float(v[2]),) for k, v in pts.items()}
        loc["downwind_abeam"] = (0.0, L, pa)  # abeam the threshold: start of the descent
        return loc, L, pa


def _crab_heading(track_dir, airspeed, wind):
    """Heading that makes good the ground track ``track_dir`` (unit (e, n)) in ``wind``."""
    u = np.asarray(track_dir, float)
    w = np.asarray(wind, float)
    cross = w[0] * u[1] - w[1] * u[0]
    k = w @ u + np.sqrt(max(airspeed**2 - cross**2, 0.0))
    air = k * u - w
    return float(np.arctan2(air[0], air[1]) % (2.0 * np.pi))


class _OperationsBuilder(_Builder):
    """The legs of an airport-operations flight (runway frame, pilot speeds, the airport's pattern).

    Every draw goes through ``self.rng`` in the order the legs are flown.
    """

    def __init__(self, frame: _Frame, rng, disp: VFRDisplacement, airport: Airport, pilot: dict, end: RunwayEnd,
                 max_glide_deg: float):
        super().__init__(frame, rng, disp, airport, pilot)
        self.end = end
        self.max_glide_deg = max_glide_deg
        self.Lr = frame.length
        self.pa0 = airport.pattern_altitude_m
        self.R = airport.airspace_radius_m
        self.ceiling = airport.airspace_ceiling_m
        self.mid_x = 0.5 * self.Lr

    def start_point(self, theta_deg_range, alt_lo=None):
        """An arrival's first waypoint: range :func:`arrival_start_range`, bearing in ``theta_deg_range``."""
        U = self.rng.uniform
        r0 = U(*arrival_start_range(self.ap))
        th = U(*theta_deg_range) * DEG
        z0 = U(self.pa0, min(self.pa0 + 1500.0 * FT, self.ceiling - 300.0 * FT))
        if alt_lo is not None:
            z0 = max(z0, alt_lo)
        self.add(self.mid_x + r0 * np.cos(th), r0 * np.sin(th), z0, self.p["cruise"], "start", kind="exact")

    def final_approach_from_pattern(self, loc):
        """Downwind abeam the threshold, base turn, final turn."""
        P = self.p
        self.add(*loc["downwind_abeam"], P["pattern"], "downwind_abeam")
        x, y, z = loc["base_turn"]
        self.add(x, y, 0.85 * z, P["pattern"], "base_turn")
        x, y, z = loc["final_turn"]
        self.add(x, y, z, P["base"], "final_turn", kind="centreline")

    def cap_glide(self, x_end, z_end):
        """Approach altitudes no higher than a ``max_glide_deg`` path to the aim / go-around point,
        walking back along the approach until the previous runway point (or the start)."""
        e_prev = self.f.enu(x_end, 0.0)
        dist = 0.0
        for k in range(len(self.pts) - 1, -1, -1):
            if self.g[k]:
                break
            dist += float(np.hypot(self.pts[k][0] - e_prev[0], self.pts[k][1] - e_prev[1]))
            e_prev = self.pts[k][:2]
            self.pts[k][2] = min(self.pts[k][2], z_end + dist * np.tan(self.max_glide_deg * DEG))

    def approach_end(self, kind):
        """End an approach: full stop, touch-and-go (then the upwind climb) or a missed approach."""
        U, P, Lr = self.rng.uniform, self.p, self.Lr
        aim = float(np.clip(U(0.04, 0.12) * Lr, 45.0, 250.0))
        if kind == "missed_approach":
            x_ga, z_ga = U(0.2, 0.6) * Lr, U(50.0, 200.0) * FT
            self.cap_glide(x_ga, z_ga)
        else:
            self.cap_glide(aim, 0.0)
        if kind == "full_stop":
            self.add(aim, 0.0, 0.0, P["final"], "aim", ground=True)
            self.add(min(max(U(0.4, 0.7) * Lr, aim + 450.0), 0.9 * Lr), 0.0, 0.0, 0.0, "stop", ground=True)
        elif kind == "touch_and_go":
            self.add(aim, 0.0, 0.0, P["final"], "aim", ground=True)
            self.add(max(U(0.35, 0.5) * Lr, aim + 250.0), 0.0, 0.0, P["roll"], "roll", ground=True)
            self.upwind()
        else:  # missed approach: go around low over the runway
            self.add(x_ga, 0.0, z_ga, P["final"], "go_around", kind="exact")

    def upwind(self):
        """Take-off run and initial climb along the runway centreline (not displaced)."""
        U = self.rng.uniform
        self.add(self.Lr + U(100.0, 400.0), 0.0, U(300.0, 500.0) * FT, self.p["climb"], "upwind", kind="exact")

    def circuit(self):
        """Crosswind, downwind and the approach of one more circuit."""
        loc, L, pa = self.circuit_points()
        x, y, z = loc["crosswind_turn"]
        self.add(x, y, z, self.p["climb"], "crosswind_turn")
        self.add(*loc["downwind_start"], self.p["pattern"], "downwind_start")
        self.final_approach_from_pattern(loc)

    def departure(self, kind):
        """Leave the airspace: downwind departure (45° out from midfield) or straight / ±45° from the runway."""
        U, P, F, pa0, ceiling = self.rng.uniform, self.p, self.f, self.pa0, self.ceiling
        z_cruise = U(pa0 + 500.0 * FT, max(pa0 + 600.0 * FT, min(pa0 + 3500.0 * FT, ceiling - 500.0 * FT)))
        if kind == "depart_downwind":
            loc, L, pa = self.circuit_points()
            self.add(*loc["crosswind_turn"], P["climb"], "crosswind_turn")
            self.add(*loc["downwind_start"], P["pattern"], "downwind_start")
            x, y, z = loc["downwind_mid"]
            self.add(x, y, z, P["pattern"], "downwind_mid")
            out = (-F.d + F.nrm) / np.sqrt(2.0)
            e, n = F.enu(x, y) + 1.2 * self.R * out
            self.add_enu(e, n, z_cruise, P["cruise"], "depart_edge")
            return
        x1 = self.Lr + U(0.5, 1.0) * NM
        z1 = pa0 - U(0.0, 300.0) * FT
        self.add(x1, 0.0, z1, P["climb"], "departure_climb", kind="centreline")
        hdg = self.end.heading + {"depart_straight": 0.0, "depart_left": -45.0, "depart_right": 45.0}[kind] * DEG
        e, n = np.asarray(self.pts[-1][:2]) + 1.2 * self.R * np.array([np.sin(hdg), np.cos(hdg)])
        self.add_enu(e, n, z_cruise, P["cruise"], "depart_edge")

    def first_leg(self, first):
        """The legs of the chain's first behavior (a take-off or an arrival into the pattern)."""
        U, P = self.rng.uniform, self.p
        if first == "takeoff":
            self.add(U(0.0, 30.0), 0.0, 0.0, 0.0, "lineup", ground=True)
            self.upwind()
        elif first in ("entry45", "right_pattern"):
            self.start_point((20.0, 100.0))
            loc, L, pa = self.circuit_points()
            self.add(*loc["entry45"], P["pattern"], "entry45")
            self.add(*loc["downwind_mid"], P["pattern"], "downwind_mid")
            self.final_approach_from_pattern(loc)
        elif first in ("left_base", "right_base"):
            self.base_entry(1.0 if first == "left_base" else -1.0)
        elif first == "straight_in":
            self.start_point((168.0, 192.0))
            loc, L, pa = self.circuit_points()
            x, y, z = loc["final_fix"]
            self.add(x, y, z, P["base"], "final_fix", kind="centreline")
        elif first == "teardrop":
            self.teardrop()

    def base_entry(self, sgn):
        """Arrive on a left (``sgn`` = 1) or right (−1) base."""
        U, P = self.rng.uniform, self.p
        self.start_point((110.0 * sgn, 170.0 * sgn) if sgn > 0 else (-170.0, -110.0))
        loc, L, pa = self.circuit_points()
        x, _, z = loc["base_turn"]
        self.add(x - U(0.0, 0.5) * L, sgn * U(2.0, 3.0) * L, 0.9 * z, P["pattern"], "base_entry", kind="far")
        x, y, z = loc["final_turn"]
        self.add(x, y, z, P["base"], "final_turn", kind="centreline")

    def teardrop(self):
        """Cross overhead above pattern altitude, fly out, turn back onto the 45° entry."""
        U, P, mid_x = self.rng.uniform, self.p, self.mid_x
        over_alt = self.pa0 + U(500.0, 1000.0) * FT
        self.start_point((-150.0, -30.0), alt_lo=over_alt)
        self.add(mid_x, 0.0, over_alt, P["pattern"], "overhead", kind="pattern")
        loc, L, pa = self.circuit_points()
        self.add(mid_x + U(1.5, 2.5) * L, U(2.8, 3.5) * L, pa, P["pattern"], "teardrop_outbound", kind="far")
        self.add(*loc["entry45"], P["pattern"], "entry45")
        self.add(*loc["downwind_mid"], P["pattern"], "downwind_mid")
        self.final_approach_from_pattern(loc)

    def then(self, item):
        """One later behavior of the chain."""
        if item in APPROACH_ENDS:
            self.approach_end(item)
        elif item == "circuit":
            self.circuit()
        else:
            self.departure(item)


def _draw_pilot(pilot_model: PilotModel, limits: AircraftLimits, rng: np.random.Generator) -> dict:
    """A pilot's speeds and habits (:meth:`PilotModel.sample`), its speeds checked against the V limits."""
    pilot = pilot_model.sample(rng)
    for key in ("cruise", "pattern", "base", "final", "touchdown", "climb"):
        if not (limits.v_min <= pilot[key] <= limits.v_max):
            raise ValueError(f"pilot {key} speed {pilot[key] / KT:.1f} kt outside the airspeed limits")
    return pilot


def _start_state(seq, end: RunwayEnd, pts: np.ndarray, pilot: dict, wind) -> tuple[float, float, bool]:
    """(heading, airspeed, on ground) at the start: lined up, or level toward the first waypoint (crabbed)."""
    if seq[0] == "takeoff":
        return end.heading, 0.0, True
    u = pts[1, :2] - pts[0, :2]
    u = u / np.linalg.norm(u)
    return _crab_heading(u, pilot["cruise"], wind), pilot["cruise"], False


def build_plan(airport: Airport, sequence, rng: np.random.Generator, *, wind=None, runway: str | None = None,
               flight_id: str = "ops-0000", displacement: VFRDisplacement = VFRDisplacement(),
               pilot_model: PilotModel = PilotModel(), wind_model: WindModel = WindModel(),
               limits: AircraftLimits = AircraftLimits(), max_glide_deg: float = 6.0) -> FlightPlan:
    """Waypoint plan of one airport-operations flight for a given behavior chain.

    Parameters
    ----------
    airport : Airport
    sequence : sequence of str
        Behavior chain (validated by :func:`validate_sequence`).
    rng : numpy.random.Generator
        Draws the wind (if not given), the pilot, the start and every waypoint displacement.
    wind : (float, float), optional, m/s
        Constant wind (east, north); drawn from ``wind_model`` if None.
    runway : str, optional
        Runway end in use; default the into-the-wind end (:meth:`Airport.runway_for_wind`).
    flight_id : str
    displacement, pilot_model, wind_model : see the classes
    limits : AircraftLimits
        Only to check the pilot's speeds against V limits.
    max_glide_deg : float, deg
        Approach waypoints are lowered where needed so that no approach is steeper than this
        (the 1,000 ft/min descent limit allows ≈ 8.7° at 65 kt).

    Returns
    -------
    FlightPlan
    """
    seq = validate_sequence(sequence)
    if wind is None:
        wind = wind_model.sample(rng)
    wind = (float(wind[0]), float(wind[1]))
    end = airport.runway_end(runway) if runway is not None else airport.runway_for_wind(*wind)
    P = _draw_pilot(pilot_model, limits, rng)
    other = "right" if end.pattern_side == "left" else "left"
    side = other if seq[0] == "right_pattern" else end.pattern_side
    b = _OperationsBuilder(_Frame(end, side), rng, displacement, airport, P, end, max_glide_deg)
    b.first_leg(seq[0])
    for item in seq[1:]:
        b.then(item)
    pts = np.array(b.pts)
    heading, v0, on_ground = _start_state(seq, end, pts, P, wind)
    goal = end.name if seq[-1] == "full_stop" else None
    return FlightPlan(
        flight_id=flight_id, waypoints=pts, speeds=np.array(b.v), ground=np.array(b.g),
        start_heading=heading, start_airspeed=v0, start_on_ground=on_ground, wind=wind,
        l1_time_s=P["l1_time"], touchdown_speed=P["touchdown"], taxi_speed=P["taxi"],
        brake_decel=min(P["brake"], limits.accel_ground), takeoff_climb_rate=min(P["climb_rate"], limits.climb_max),
        behavior=Behavior.COMPLYING, goal=goal, operation="+".join(seq), runway=end.name,
        labels=tuple(b.lab),
        extra={"behaviors": seq, "pattern_side": side, "pilot": dict(P)})


def sample_plan(airport: Airport, rng: np.random.Generator, *, flight_id: str = "ops-0000",
                mix: OperationMix = OperationMix(), sequence=None, **kwargs) -> FlightPlan:
    """Draw a behavior chain (:func:`sample_sequence`, unless ``sequence`` is given) and build its plan.

    ``kwargs`` go to :func:`build_plan` (wind, runway, displacement, pilot_model, wind_model, limits).
    """
    seq = sample_sequence(rng, mix) if sequence is None else sequence
    return build_plan(airport, seq, rng, flight_id=flight_id, **kwargs)


# --------------------------------------------------------------------------- checks


def runway_coordinates(end: RunwayEnd, east, north):
    """(along, across) coordinates, m, of ENU points in the frame of runway end ``end``.

    ``along`` from the threshold in the landing direction, ``across`` positive to the right.
    """
    d = end.direction
    right = np.array([d[1], -d[0]])
    r = np.column_stack([np.asarray(east, float) - end.threshold[0], np.asarray(north, float) - end.threshold[1]])
    return r @ d, r @ right


def touchdown_checks(trajectory, airport: Airport) -> list[dict]:
    """Check every touchdown of a simulated flight against the runway in use.

    Returns
    -------
    list of dict
        Per touchdown: ``along_m``, ``across_m`` (runway frame of the runway in use),
        ``on_runway`` (inside the runway rectangle, width :data:`RUNWAY_WIDTH_M`),
        ``in_touchdown_zone`` (0 ≤ along ≤ :func:`touchdown_zone_length`),
        ``into_wind`` (the runway in use is :meth:`Airport.runway_for_wind` of the flight's wind),
        ``sink_mps`` (vertical speed just before contact), ``turn_rate`` (rad/s).
    """
    tds = trajectory.extra.get("touchdowns", [])
    if not tds:
        return []
    end = airport.runway_end(trajectory.runway)
    into = airport.runway_for_wind(*trajectory.wind).name == end.name
    along, across = runway_coordinates(end, [t["east"] for t in tds], [t["north"] for t in tds])
    out = []
    for t, a, c in zip(tds, along, across):
        out.append({
            "along_m": float(a), "across_m": float(c),
            "on_runway": bool(0.0 <= a <= end.length and abs(c) <= 0.5 * RUNWAY_WIDTH_M),
            "in_touchdown_zone": bool(0.0 <= a <= touchdown_zone_length(end)),
            "into_wind": bool(into), "sink_mps": -t["vertical_speed_before"], "turn_rate": t["turn_rate"],
        })
    return out
