"""Airports: runway ends, traffic-pattern geometry and goal states, loaded from a data file.

The data live in ``hier_intent/data/airports.json`` (format ``hier-intent-airports``, version 1);
nothing here hand-types an airport. Positions are converted once to the airport's local ENU
frame (:class:`hier_intent.units.LocalFrame`, origin at the reference point, altitude above the
field elevation). Goal states of the navigation model (docs/thesis.md §5: "goal states come from
published airport data") are the runway thresholds and the standard pattern entry points.

Traffic-pattern geometry follows the FAA recommended pattern (thesis §2.2, fig. 2-2): upwind,
crosswind, downwind at ``pattern_offset`` from the runway centreline, base, final; the
recommended entry joins downwind at 45° abeam the runway midpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources

import numpy as np

from .units import FT, NM, DEG, LocalFrame, heading_from_velocity, wrap_pi

__all__ = ["RunwayEnd", "Runway", "Airport", "GoalState", "load_airport", "register_airport",
           "airport_names", "into_wind", "AIRPORTS_FORMAT", "AIRPORTS_VERSION"]

AIRPORTS_FORMAT = "hier-intent-airports"
AIRPORTS_VERSION = 1


def into_wind(directions, wind) -> np.ndarray:
    """Index of the landing direction with the largest headwind −w·d, for each wind.

    The one rule "land into the wind" (:meth:`Airport.runway_for_wind`, the runway prior
    :class:`hier_intent.priors.RunwayRulePrior`, the context's runway group). Ties (and calm
    wind) go to the first direction.

    Parameters
    ----------
    directions : (R, 2) float
        Landing direction of each runway end (east, north), unit vectors.
    wind : (N, 2) or (2,) float, m/s
        The vector the air moves *toward* (east, north).

    Returns
    -------
    (N,) int (a 0-d int for one (2,) wind)
    """
    w = np.asarray(wind, float)
    return np.argmax(-(w @ np.asarray(directions, float).reshape(-1, 2).T), axis=-1)


@dataclass(frozen=True)
class GoalState:
    """A goal navigation state s_g = x_pos (docs/thesis.md §1): a known point an aircraft may aim at.

    Attributes
    ----------
    name : str
        E.g. ``"threshold_27"`` or ``"entry45_27"``.
    kind : str
        ``"threshold"`` or ``"pattern_entry"``.
    position : ndarray, shape (3,), m
        ENU position (east, north, up above field).
    runway_end : str
        The runway end the goal belongs to.
    """

    name: str
    kind: str
    position: np.ndarray
    runway_end: str


@dataclass(frozen=True)
class RunwayEnd:
    """One landing direction of a runway.

    Attributes
    ----------
    name : str
        Runway designator, e.g. ``"27"``.
    threshold : ndarray, shape (2,), m
        ENU position of the landing threshold.
    heading : float, rad
        True heading of the landing direction, clockwise from north.
    pattern_side : str
        ``"left"`` or ``"right"``: side of the traffic pattern for this landing direction.
    far_threshold : ndarray, shape (2,), m
        The opposite threshold (departure end of the runway for this direction).
    """

    name: str
    threshold: np.ndarray
    heading: float
    pattern_side: str
    far_threshold: np.ndarray

    @property
    def direction(self) -> np.ndarray:
        """Unit vector (east, north) along the landing direction."""
        return np.array([np.sin(self.heading), np.cos(self.heading)])

    @property
    def side_sign(self) -> float:
        """+1 when the pattern is to the right of the landing direction, −1 for left traffic."""
        return 1.0 if self.pattern_side == "right" else -1.0

    @property
    def pattern_normal(self) -> np.ndarray:
        """Unit vector (east, north) from the centreline toward the pattern side."""
        d = self.direction
        right = np.array([d[1], -d[0]])  # 90° clockwise of the landing direction
        return self.side_sign * right

    @property
    def length(self) -> float:
        """Runway length, m."""
        return float(np.linalg.norm(self.far_threshold - self.threshold))

    def pattern_points(self, offset_m: float, altitude_m: float) -> dict[str, np.ndarray]:
        """Named points of the standard traffic pattern for this landing direction.

        Parameters
        ----------
        offset_m : float, m
            Lateral distance of the downwind leg from the runway centreline.
        altitude_m : float, m
            Pattern altitude above the field.

        Returns
        -------
        dict of str → ndarray, shape (3,), m (ENU)
            ``threshold`` and ``departure_end`` (at 0 m), ``crosswind_turn``, ``downwind_start``,
            ``downwind_mid`` (abeam the runway midpoint, where the 45° entry joins),
            ``base_turn`` (abeam the threshold extended by ``offset_m``), ``final_turn``,
            ``entry45`` (start of the 45° entry leg, ``offset_m`` outside downwind and ahead),
            ``final_fix`` (2 ``offset_m`` out on the extended centreline, for straight-in).
        """
        d, nrm = self.direction, self.pattern_normal
        thr, far = self.threshold, self.far_threshold
        mid = 0.5 * (thr + far)
        L = offset_m

        def p(xy, z):
            return np.array([xy[0], xy[1], z], dtype=float)

        return {
            "threshold": p(thr, 0.0),
            "departure_end": p(far, 0.0),
            "crosswind_turn": p(far + L * d, 0.7 * altitude_m),
            "downwind_start": p(far + L * d + L * nrm, altitude_m),
            "downwind_mid": p(mid + L * nrm, altitude_m),
            "base_turn": p(thr - L * d + L * nrm, altitude_m),
            "final_turn": p(thr - L * d, 0.5 * altitude_m),
            "entry45": p(mid + L * nrm + L * nrm + L * d, altitude_m),
            "final_fix": p(thr - 2.0 * L * d, 0.6 * altitude_m),
        }


@dataclass(frozen=True)
class Runway:
    """A physical runway with its two landing directions."""

    name: str
    ends: tuple[RunwayEnd, RunwayEnd]


@dataclass(frozen=True)
class Airport:
    """An airport and its local frame.

    Attributes
    ----------
    name : str
    frame : LocalFrame
        ENU frame about the reference point; altitude is above the field elevation.
    elevation_m : float
        Field elevation above mean sea level, m.
    pattern_altitude_m : float
        Traffic-pattern altitude above the field, m.
    pattern_offset_m : float
        Lateral distance from the centreline to the downwind leg, m.
    airspace_radius_m, airspace_ceiling_m : float
        The airspace cylinder (radius about the reference point, ceiling above the field), m.
    runways : tuple of Runway
    synthetic : bool
    timezone : str
        IANA time-zone name of the field (``zoneinfo``), for local time of day (data file key
        ``timezone``; default ``"UTC"`` when the entry names none).
    """

    name: str
    description: str
    frame: LocalFrame
    elevation_m: float
    pattern_altitude_m: float
    pattern_offset_m: float
    airspace_radius_m: float
    airspace_ceiling_m: float
    runways: tuple[Runway, ...]
    synthetic: bool = False
    extra: dict = field(default_factory=dict, compare=False)
    timezone: str = "UTC"

    @property
    def tzinfo(self):
        """The field's time zone as a :class:`zoneinfo.ZoneInfo`."""
        from zoneinfo import ZoneInfo
        return ZoneInfo(self.timezone)

    @property
    def runway_ends(self) -> tuple[RunwayEnd, ...]:
        """Every landing direction at the airport."""
        return tuple(e for r in self.runways for e in r.ends)

    def runway_end(self, name: str) -> RunwayEnd:
        """The runway end called ``name`` (e.g. ``"27"``)."""
        for e in self.runway_ends:
            if e.name == name:
                return e
        raise KeyError(f"airport {self.name} has no runway end {name!r}; "
                       f"ends: {[e.name for e in self.runway_ends]}")

    def runway_for_wind(self, wind_east_mps: float, wind_north_mps: float) -> RunwayEnd:
        """The runway end to land on for a wind blowing *toward* (east, north), in m/s.

        Pilots land into the wind: the chosen end maximises the headwind component
        −w·d (d the landing direction). With calm wind the first end listed is used.
        """
        w = np.array([wind_east_mps, wind_north_mps], dtype=float)
        ends = self.runway_ends
        if np.allclose(w, 0.0):
            return ends[0]
        return ends[int(into_wind([e.direction for e in ends], w))]

    def goal_states(self) -> list[GoalState]:
        """Goal states for the navigation model: each threshold and each 45° entry point."""
        goals = []
        for e in self.runway_ends:
            pts = e.pattern_points(self.pattern_offset_m, self.pattern_altitude_m)
            goals.append(GoalState(f"threshold_{e.name}", "threshold", pts["threshold"], e.name))
            goals.append(GoalState(f"entry45_{e.name}", "pattern_entry", pts["downwind_mid"], e.name))
        return goals

    def inside_airspace(self, east, north, up) -> np.ndarray:
        """Boolean mask of points inside the airspace cylinder."""
        r = np.hypot(np.asarray(east, float), np.asarray(north, float))
        up = np.asarray(up, float)
        return (r <= self.airspace_radius_m) & (up <= self.airspace_ceiling_m)


def check_airports_file(raw: dict) -> dict:
    """Validate the format name and version of a parsed airports file; returns it unchanged."""
    if raw.get("format") != AIRPORTS_FORMAT or raw.get("version") != AIRPORTS_VERSION:
        raise ValueError(f"airports file has format {raw.get('format')!r} version "
                         f"{raw.get('version')!r}; expected {AIRPORTS_FORMAT!r} version {AIRPORTS_VERSION}")
    if not isinstance(raw.get("airports"), dict):
        raise ValueError("airports file has no 'airports' mapping")
    return raw


@lru_cache(maxsize=1)
def _load_raw() -> dict:
    text = resources.files("hier_intent").joinpath("data/airports.json").read_text()
    return check_airports_file(json.loads(text))


def airport_names() -> list[str]:
    """Names of the airports in the data file."""
    return sorted(_load_raw()["airports"])


def _end_xy(end: dict, frame: LocalFrame) -> np.ndarray:
    if "east_m" in end:
        return np.array([end["east_m"], end["north_m"]], dtype=float)
    e, n, _ = frame.to_enu(end["lat_deg"], end["lon_deg"], frame.h0_m)
    return np.array([float(e), float(n)])


def register_airport(name: str, entry: dict) -> Airport:
    """Add an airport for this session, from an entry in the format of ``data/airports.json``.

    Every function that takes an airport name (the tracker, the learner, the plots) then knows it.
    The entry is checked by loading it; the data file itself is not changed.

    Parameters
    ----------
    name : str
        A name not yet in the data file.
    entry : dict
        ``reference`` (``lat_deg``, ``lon_deg``, ``elevation_ft``), ``pattern_altitude_agl_ft``,
        ``pattern_offset_nm``, ``airspace`` (``radius_nm``, ``ceiling_ft``) and ``runways`` (each with
        ``name`` and two ``ends``: ``name``, ``east_m`` / ``north_m`` or ``lat_deg`` / ``lon_deg``,
        ``pattern_side`` ``"left"`` or ``"right"``), optional ``timezone`` (IANA name, default
        ``"UTC"``), as the airports of the data file.

    Returns
    -------
    Airport

    Raises
    ------
    ValueError
        If ``name`` is already known or the entry is incomplete.
    """
    airports = _load_raw()["airports"]
    if name in airports:
        raise ValueError(f"airport {name!r} is already known; choose another name")
    airports[name] = entry
    try:
        return load_airport(name)
    except (KeyError, TypeError, ValueError) as e:
        del airports[name]
        raise ValueError(f"airport {name!r}: incomplete or invalid entry ({type(e).__name__}: {e})") from None


@lru_cache(maxsize=None)
def load_airport(name: str) -> Airport:
    """Load airport ``name`` (``"thesis"``, ``"KBTP"``, ``"YJLC"``) from the data file.

    Raises
    ------
    KeyError
        If the airport is not in the file (the message lists the known names).
    """
    raw = _load_raw()["airports"]
    if name not in raw:
        raise KeyError(f"unknown airport {name!r}; known airports: {sorted(raw)}")
    a = raw[name]
    ref = a["reference"]
    elev = ref["elevation_ft"] * FT
    frame = LocalFrame(ref["lat_deg"], ref["lon_deg"], elev)
    runways = []
    for r in a["runways"]:
        e0, e1 = r["ends"]
        p0, p1 = _end_xy(e0, frame), _end_xy(e1, frame)
        h0 = float(heading_from_velocity(*(p1 - p0)))
        h1 = float(heading_from_velocity(*(p0 - p1)))
        for e, h in ((e0, h0), (e1, h1)):
            if "heading_deg" in e and abs(float(wrap_pi(e["heading_deg"] * DEG - h))) > 2.0 * DEG:
                raise ValueError(f"{name} runway {e['name']}: stated heading {e['heading_deg']}° "
                                 f"disagrees with its thresholds ({h / DEG:.1f}°)")
        ends = (RunwayEnd(e0["name"], p0, h0, e0["pattern_side"], p1),
                RunwayEnd(e1["name"], p1, h1, e1["pattern_side"], p0))
        runways.append(Runway(r["name"], ends))
    return Airport(
        name=name,
        description=a.get("description", ""),
        frame=frame,
        elevation_m=elev,
        pattern_altitude_m=a["pattern_altitude_agl_ft"] * FT,
        pattern_offset_m=a["pattern_offset_nm"] * NM,
        airspace_radius_m=a["airspace"]["radius_nm"] * NM,
        airspace_ceiling_m=a["airspace"]["ceiling_ft"] * FT,
        runways=tuple(runways),
        synthetic=bool(ref.get("synthetic", False)),
        extra={"source": a.get("source", "")},
        timezone=_check_timezone(name, a.get("timezone", "UTC")),
    )


def _check_timezone(name: str, tz) -> str:
    """``tz`` if it is an IANA time-zone name ``zoneinfo`` knows, else a one-line ValueError."""
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError
    try:
        ZoneInfo(str(tz))
    except (ZoneInfoNotFoundError, ValueError, TypeError):
        raise ValueError(f"airport {name}: unknown time zone {tz!r} (an IANA name such as "
                         f"'America/New_York')") from None
    return str(tz)
