"""The ``daily`` traffic: several days of airport operations with UTC timestamps, an operation mix
that depends on local time of day and day of week, and an hourly wind that decides the runway.

.. code-block:: python

    import numpy as np
    from hier_intent.airports import load_airport
    from hier_intent.simulator.daily import simulate_daily
    ds = simulate_daily(load_airport("thesis"), 200, 60, np.random.default_rng(0), days=7)
    ds.reports["t"].dt.tz                     # UTC
    ds.reports[["wind_east_mps", "wind_north_mps", "runway"]]   # the context the field reports

This module only *schedules* (docs/simulator.md "daily", every rate there an assumption: the
thesis gives none). The flights themselves are the simulator's: :func:`schedule_flights` draws,
for each flight, a start time (a day, weekend days weighted up, then a uniform time within the
field's opening hours, local time), a *kind* (``training``, ``transit``, ``mixed``: an
:class:`~hier_intent.simulator.operations.OperationMix` each) by day type and time band, the
departure directions by time band, and a behavior chain from that mix
(:func:`~hier_intent.simulator.operations.sample_sequence`); :func:`hourly_wind` draws the field's
wind, hour by hour, and :func:`~hier_intent.context.runway_state` (the ICAO rule: into the wind,
kept up to a 5-kt tailwind) turns it into the runway in use. :func:`simulate_daily` then flies the
chains with :func:`~hier_intent.simulator.core.simulate_dataset` (the ``daily`` settings of
:func:`~hier_intent.simulator.traffic.traffic_settings`) and stamps each flight's reports with its
start time (:func:`stamp_start_times`).

Every draw comes from the one ``numpy.random.Generator`` passed in, in a fixed order (schedule,
wind, flights, measurement errors): a seed fixes the data set.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import pandas as pd

from ..airports import Airport
from ..context import runway_state
from ..units import KT
from .core import SimulatedDataset, simulate_dataset
from .operations import OperationMix, sample_sequence

__all__ = ["DEFAULT_START", "DEFAULT_DAYS", "KINDS", "BANDS", "DailySchedule", "DailyPlan", "hourly_wind",
           "local_days", "schedule_flights", "simulate_daily", "spread_start_times", "stamp_start_times", "time_band"]

#: Default first instant of the daily traffic (``--start``): 2026-06-01 00:00 UTC; the days are then
#: the local days from the next local midnight (Monday 1 June at the US airports).
DEFAULT_START = "2026-06-01T00:00:00Z"
#: Default number of days (``--days``).
DEFAULT_DAYS = 7
#: Kinds of operation, each an OperationMix (:attr:`DailySchedule.mixes`).
KINDS = ("training", "transit", "mixed")
#: Local time bands (name, first hour, end hour) of the schedule.
BANDS = (("morning", 7.0, 11.0), ("midday", 11.0, 15.0), ("afternoon", 15.0, 20.0))


def _mixes() -> dict:
    return {
        # circuits and touch-and-goes from the field: take off, fly up to 3 circuits
        "training": OperationMix(p_departure=0.8, p_circuit=0.85, approach_end_weights=(0.10, 0.80, 0.10)),
        # to or from the field without circuits (the operations grammar has no overflight)
        "transit": OperationMix(p_departure=0.5, p_circuit=0.05, approach_end_weights=(0.90, 0.05, 0.05),
                                max_circuits=1),
        # the simulator's default mix
        "mixed": OperationMix(),
    }


@dataclass(frozen=True)
class DailySchedule:
    """Every rate of the daily traffic (docs/simulator.md "daily": assumed, the thesis gives none).

    Attributes
    ----------
    weekend_weight : float
        Traffic of a Saturday or Sunday relative to a weekday (a flight's day is drawn with these
        weights).
    kind_weights : dict
        ``(day type, band)`` → weights over :data:`KINDS`; day type ``"weekday"`` or ``"weekend"``,
        band one of :data:`BANDS` (local time; the start time is uniform over 07:00–20:00).
    departure_weights : dict
        band → weights over ``DEPARTURES`` (straight, left, right, downwind), replacing the kind's.
    mixes : dict
        kind → :class:`OperationMix`.
    wind_scale_kt, wind_max_kt : float, kt
        The day's mean wind: speed Weibull(k = 2, scale) clipped to max, direction uniform.
    wind_hourly_sd_mps : float, m/s
        Stationary s.d. of the hourly departure from the day's mean (each component, AR(1)).
    wind_hourly_phi : float
        AR(1) coefficient of that departure from one hour to the next.
    """

    weekend_weight: float = 1.5
    kind_weights: dict = field(default_factory=lambda: {
        ("weekday", "morning"): (0.30, 0.30, 0.40), ("weekday", "midday"): (0.10, 0.70, 0.20),
        ("weekday", "afternoon"): (0.30, 0.40, 0.30),
        ("weekend", "morning"): (0.70, 0.10, 0.20), ("weekend", "midday"): (0.30, 0.40, 0.30),
        ("weekend", "afternoon"): (0.40, 0.30, 0.30)})
    departure_weights: dict = field(default_factory=lambda: {
        "morning": (0.40, 0.30, 0.20, 0.10), "midday": (0.25, 0.25, 0.25, 0.25),
        "afternoon": (0.10, 0.20, 0.30, 0.40)})
    mixes: dict = field(default_factory=_mixes)
    wind_scale_kt: float = 9.0
    wind_max_kt: float = 20.0
    wind_hourly_sd_mps: float = 1.5
    wind_hourly_phi: float = 0.8

    def __post_init__(self):
        for key, w in self.kind_weights.items():
            w = np.asarray(w, float)
            if w.shape != (len(KINDS),) or np.any(w < 0) or not np.isclose(w.sum(), 1.0):
                raise ValueError(f"kind_weights[{key}] must be {len(KINDS)} non-negative weights summing to 1")
        if set(self.mixes) != set(KINDS):
            raise ValueError(f"mixes must name exactly the kinds {KINDS}")
        if self.weekend_weight <= 0 or not (0.0 <= self.wind_hourly_phi < 1.0) or self.wind_hourly_sd_mps < 0:
            raise ValueError("weekend_weight must be > 0, wind_hourly_phi in [0, 1), wind_hourly_sd_mps >= 0")

    def record(self) -> dict:
        """JSON-able description (for ``meta.json``)."""
        return {"weekend_weight": self.weekend_weight, "bands": [list(b) for b in BANDS],
                "kind_weights": {f"{d}/{b}": list(w) for (d, b), w in self.kind_weights.items()},
                "departure_weights": {b: list(w) for b, w in self.departure_weights.items()},
                "mixes": {k: asdict(m) for k, m in self.mixes.items()},
                "wind_scale_kt": self.wind_scale_kt, "wind_max_kt": self.wind_max_kt,
                "wind_hourly_sd_mps": self.wind_hourly_sd_mps, "wind_hourly_phi": self.wind_hourly_phi}


def time_band(local_hour) -> np.ndarray:
    """Band name (:data:`BANDS`) of local hours (float, 0–24); outside every band: ``"night"``."""
    h = np.asarray(local_hour, float)
    out = np.full(h.shape, "night", dtype=object)
    for name, lo, hi in BANDS:
        out[(h >= lo) & (h < hi)] = name
    return out


def _start(start) -> pd.Timestamp:
    ts = pd.Timestamp(start)
    return ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")


def hourly_wind(start, days: int, rng: np.random.Generator, schedule: DailySchedule = DailySchedule()):
    """The field's wind for each hour of ``days`` days from ``start`` (the METAR of that hour).

    w(h) = w̄(day of h) + e(h): the day's mean w̄ has speed min(scale · Weibull(2), max) and a
    uniform direction; e is a stationary AR(1) in each component, e(h) = φ e(h−1) +
    sd √(1 − φ²) ε(h), ε ~ N(0, 1). Days are 24-hour blocks from ``start``.

    Returns
    -------
    hours : DatetimeIndex (UTC), length 24·days
    wind : (24·days, 2) float, m/s, the (east, north) vector the air moves toward
    """
    n = 24 * int(days)
    speed = np.minimum(schedule.wind_scale_kt * rng.weibull(2.0, size=days), schedule.wind_max_kt) * KT
    direction = rng.uniform(0.0, 2.0 * np.pi, size=days)
    mean = np.column_stack([speed * np.sin(direction), speed * np.cos(direction)])
    eps = rng.standard_normal((n, 2)) * schedule.wind_hourly_sd_mps
    e = np.empty((n, 2))
    e[0] = eps[0]
    scale = np.sqrt(1.0 - schedule.wind_hourly_phi ** 2)
    for h in range(1, n):
        e[h] = schedule.wind_hourly_phi * e[h - 1] + scale * eps[h]
    hours = pd.date_range(_start(start), periods=n, freq="h")
    return hours, mean[np.arange(n) // 24] + e


def _runway_by_hour(airport: Airport, hours: pd.DatetimeIndex, wind: np.ndarray) -> np.ndarray:
    """Runway end in use each hour: :func:`runway_state` over each local day's opening hours
    (:data:`BANDS`; the first pilot of the day lands into the wind, night hours decide nothing),
    else, with more than one runway, into the wind (:meth:`Airport.runway_for_wind`)."""
    ends = airport.runway_ends
    if len(ends) != 2:
        return np.array([airport.runway_for_wind(*w).name for w in wind], dtype=object)
    loc = hours.tz_convert(airport.timezone)
    w = wind @ np.asarray(ends[0].direction, float)
    w = np.where(np.asarray(time_band(loc.hour)) == "night", np.nan, w)
    t = np.asarray((hours - hours[0]) / pd.Timedelta(seconds=1), float)
    return runway_state(w, loc.date.astype(str), t, ends[0].name, ends[1].name, calm_runway=ends[0].name)


@dataclass
class DailyPlan:
    """What :func:`schedule_flights` drew (one entry per flight; operations first, then random).

    Attributes
    ----------
    start_utc : DatetimeIndex (UTC)
        Each flight's first report time.
    kind : (n_ops,) str
        :data:`KINDS` of each operation.
    band, day_type : (n_ops + n_random,) str
        Local time band and ``"weekday"`` / ``"weekend"`` of each start.
    sequences : list of tuples of str
        Behavior chain of each operation.
    wind : (n_ops + n_random, 2) float, m/s
        The field's wind at each start (toward).
    runway : (n_ops + n_random,) str
        Runway end in use at each start.
    hours, hourly : DatetimeIndex, (H, 2) float
        The hourly wind (:func:`hourly_wind`).
    hourly_runway : (H,) str
        The runway end in use each hour.
    """

    start_utc: pd.DatetimeIndex
    kind: np.ndarray
    band: np.ndarray
    day_type: np.ndarray
    sequences: list
    wind: np.ndarray
    runway: np.ndarray
    hours: pd.DatetimeIndex
    hourly: np.ndarray
    hourly_runway: np.ndarray

    def mix_table(self) -> dict:
        """``{"<day type>/<band>": {kind: count}}`` of the operations (the table of docs/simulator.md)."""
        n = len(self.kind)
        c = Counter(zip(self.day_type[:n], self.band[:n], self.kind))
        out: dict = {}
        for (d, b, k), v in sorted(c.items()):
            out.setdefault(f"{d}/{b}", {})[str(k)] = int(v)
        return out


def local_days(start, days: int, tz: str) -> pd.DatetimeIndex:
    """The ``days`` local calendar days (naive local midnights) from the first local midnight at or
    after ``start``."""
    loc = _start(start).tz_convert(tz)
    first = loc.normalize()
    if first < loc:
        first = (loc + pd.Timedelta(days=1)).normalize()
    return pd.date_range(first.tz_localize(None), periods=int(days), freq="D")


def _draw_starts(n: int, dates: pd.DatetimeIndex, tz: str, schedule: DailySchedule,
                 rng: np.random.Generator) -> pd.DatetimeIndex:
    """Start instants: a local calendar day (weekends weighted), then U[07:00, 20:00) local time."""
    w = np.where(dates.day_of_week >= 5, schedule.weekend_weight, 1.0)
    day = rng.choice(len(dates), size=n, p=w / w.sum())
    hour = rng.uniform(BANDS[0][1], BANDS[-1][2], size=n)
    naive = pd.DatetimeIndex(dates[day] + pd.to_timedelta(hour, unit="h"))
    return naive.tz_localize(tz, ambiguous=np.zeros(n, bool), nonexistent="shift_forward").tz_convert("UTC")


def schedule_flights(airport: Airport, n_ops: int, n_random: int, rng: np.random.Generator, *,
                     start=DEFAULT_START, days: int = DEFAULT_DAYS,
                     schedule: DailySchedule = DailySchedule()) -> DailyPlan:
    """Draw the daily schedule (module docstring): start times, kinds, chains, wind and runway.

    Parameters
    ----------
    airport : Airport
        Its time zone (local time) and runway ends.
    n_ops, n_random : int
        Airport operations and random maneuvering flights.
    rng : numpy.random.Generator
    start : str or Timestamp
        First instant (UTC unless it names an offset); the days are the local calendar days from
        the first local midnight at or after ``start`` (:func:`local_days`).
    days : int
        Number of days (≥ 1).
    schedule : DailySchedule

    Returns
    -------
    DailyPlan
    """
    if days < 1 or n_ops < 0 or n_random < 0:
        raise ValueError(f"days must be >= 1 and counts >= 0, got days={days}, n_ops={n_ops}, n_random={n_random}")
    t0 = _start(start)
    starts = _draw_starts(n_ops + n_random, local_days(t0, days, airport.timezone), airport.timezone, schedule, rng)
    loc = starts.tz_convert(airport.timezone)
    band = time_band(loc.hour + loc.minute / 60.0)
    day_type = np.where(loc.day_of_week >= 5, "weekend", "weekday").astype(object)
    kinds, seqs = [], []
    for k in range(n_ops):
        w = schedule.kind_weights[(day_type[k], band[k])]
        kind = KINDS[int(rng.choice(len(KINDS), p=np.asarray(w, float)))]
        mix = replace(schedule.mixes[kind], departure_weights=tuple(schedule.departure_weights[band[k]]))
        kinds.append(kind)
        seqs.append(sample_sequence(rng, mix))
    hours, hourly = hourly_wind(t0.floor("h"), days + 2, rng, schedule)  # covers every start (≤ days + 1 after t0)
    idx = np.clip(np.asarray((starts - hours[0]) // pd.Timedelta(hours=1), int), 0, len(hours) - 1)
    runway_h = _runway_by_hour(airport, hours, hourly)
    return DailyPlan(start_utc=starts, kind=np.array(kinds, dtype=object), band=band, day_type=day_type,
                     sequences=seqs, wind=hourly[idx], runway=runway_h[idx], hours=hours, hourly=hourly,
                     hourly_runway=runway_h)


def stamp_start_times(ds: SimulatedDataset, starts) -> SimulatedDataset:
    """Turn each flight's simulator clock into UTC timestamps: a report at simulator time t of the
    k-th trajectory is at ``starts[k]`` + t seconds (``t`` of reports and truth becomes
    timezone-aware UTC; a flight's first report is at t = 0).

    Parameters
    ----------
    ds : SimulatedDataset
    starts : sequence of timestamps, one per ``ds.trajectories`` entry (UTC unless they name a zone)

    Returns
    -------
    SimulatedDataset
        The same object, its ``reports`` and ``truth`` replaced; ``meta["time"] = "utc"``.
    """
    ids = [tr.flight_id for tr in ds.trajectories]
    if len(starts) != len(ids):
        raise ValueError(f"got {len(starts)} start times for {len(ids)} flights")
    start_ns = pd.Series([_start(s).value for s in starts], index=ids, dtype="int64")  # ns since the epoch
    for name in ("reports", "truth"):
        frame = getattr(ds, name).copy()
        s0 = start_ns.reindex(frame["flight_id"].astype(str).to_numpy()).to_numpy("int64")
        frame["t"] = pd.to_datetime(s0, unit="ns", utc=True) + pd.to_timedelta(frame["t"].to_numpy(float), unit="s")
        frame.attrs = dict(getattr(ds, name).attrs)
        setattr(ds, name, frame)
    ds.meta["time"] = "utc"
    return ds


def spread_start_times(ds: SimulatedDataset, start, days: int, rng: np.random.Generator) -> SimulatedDataset:
    """``--start``/``--days`` for any traffic: each flight starts at a time uniform over
    [start, start + days) (drawn after every other draw, so the flights are those of the same seed
    without timestamps), then :func:`stamp_start_times`."""
    if days < 1:
        raise ValueError(f"days must be >= 1, got {days}")
    offset = rng.uniform(0.0, 86400.0 * days, size=len(ds.trajectories))
    t0 = _start(start)
    ds = stamp_start_times(ds, [t0 + pd.Timedelta(seconds=float(x)) for x in offset])
    ds.meta.update({"start": t0.isoformat(), "days": int(days)})
    return ds


def _field_context(frame: pd.DataFrame, ids: list, plan: DailyPlan) -> pd.DataFrame:
    """Add the field's wind and runway at each flight's start as per-report columns."""
    k = pd.Series(np.arange(len(ids)), index=ids).reindex(frame["flight_id"].astype(str).to_numpy()).to_numpy()
    out = frame.copy()
    out["wind_east_mps"] = plan.wind[k, 0]
    out["wind_north_mps"] = plan.wind[k, 1]
    out["runway"] = plan.runway[k]
    out.attrs = dict(frame.attrs)
    return out


def simulate_daily(airport: Airport, n_ops: int, n_random: int, rng: np.random.Generator, *,
                   start=DEFAULT_START, days: int = DEFAULT_DAYS, schedule: DailySchedule = DailySchedule(),
                   error_model=None, progress: bool = False) -> SimulatedDataset:
    """The ``daily`` traffic data set (module docstring).

    Parameters
    ----------
    airport : Airport
    n_ops, n_random : int
        Airport operations (ids ``ops-0000``…) and random maneuvering flights (``rnd-0000``…) over
        all the days.
    rng : numpy.random.Generator
    start : str or Timestamp
        :func:`schedule_flights`.
    days : int
    schedule : DailySchedule
    error_model : ADSBErrorModel, optional
    progress : bool

    Returns
    -------
    SimulatedDataset
        ``t`` timezone-aware UTC in reports and truth; the reports carry the field's context at each
        flight's start (``wind_east_mps``, ``wind_north_mps``: the hour's wind, toward; ``runway``:
        the end in use); the truth adds ``kind`` (:data:`KINDS`, ``"random"``), ``band`` and
        ``day_type``; ``meta["daily"]`` records the schedule, its mix table and the opening hours
        (07:00–20:00 local on the N days) each runway end was in use.
    """
    plan = schedule_flights(airport, n_ops, n_random, rng, start=start, days=days, schedule=schedule)
    ds = simulate_dataset(airport, n_ops, n_random, rng, error_model, progress, traffic="daily",
                          sequences=plan.sequences, winds=[tuple(w) for w in plan.wind[:n_ops]],
                          runways=list(plan.runway[:n_ops]))
    ids = [tr.flight_id for tr in ds.trajectories]
    ds = stamp_start_times(ds, list(plan.start_utc[:len(ids)]))
    ds.reports = _field_context(ds.reports, ids, plan)
    kind = np.concatenate([plan.kind, np.full(len(ids) - n_ops, "random", dtype=object)])
    k = pd.Series(np.arange(len(ids)), index=ids).reindex(ds.truth["flight_id"].astype(str).to_numpy()).to_numpy()
    ds.truth = ds.truth.assign(kind=kind[k], band=plan.band[k], day_type=plan.day_type[k])
    t0 = _start(start)
    ds.meta.update({"start": t0.isoformat(), "days": int(days), "timezone": airport.timezone})
    loc = plan.hours.tz_convert(airport.timezone)
    days_in = local_days(t0, days, airport.timezone)
    open_ = (time_band(loc.hour) != "night") & np.isin(loc.tz_localize(None).normalize(), days_in)
    ds.meta["daily"] = {"schedule": schedule.record(), "mix_table": plan.mix_table(),
                        "runway_opening_hours": {str(r): int(c) for r, c in Counter(plan.hourly_runway[open_]).items()}}
    return ds
