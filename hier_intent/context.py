"""Context features: wind, local time of day, day of week, season, runway in use and any user
column, as a float design matrix for the context priors (:mod:`hier_intent.priors`; docs/priors.md;
thesis ch. 7, a navigation model "with parameters that vary depending on time of day, day of the
week, or the season").

.. code-block:: python

    from hier_intent.context import ContextEncoder
    enc = ContextEncoder(["wind", "time_of_day", "runway"]).fit(train_reports, airport)
    ctx = enc.transform(test_reports, per="flight")     # ContextFrame
    ctx.X.shape, ctx.feature_names, ctx.groups["wind"]  # (N, F), names, ("wind_east_ms", "wind_north_ms")

Feature groups (:data:`CONTEXT_GROUPS`; any other name is a column of the reports):

* ``wind`` → ``wind_east_ms``, ``wind_north_ms`` (m/s): columns ``wind_east_mps``,
  ``wind_north_mps`` (the vector the air moves *toward*), or the METAR pair ``wind_dir_deg``
  (the direction the wind blows *from*, deg true) and ``wind_speed_kt``
  (:func:`wind_from_metar`);
* ``time_of_day`` → ``tod_sin``, ``tod_cos``: local wall-clock time h (hours, the airport's time
  zone) on the unit circle, sin and cos of 2π h / 24;
* ``day_of_week`` → ``weekend`` (1 on local Saturdays and Sundays), with ``weekday_onehot`` also
  ``dow=Mon`` … ``dow=Sun``;
* ``season`` → ``season_sin``, ``season_cos``: local day of year d, sin and cos of
  2π (d − 1) / (days in that year);
* ``runway`` → ``runway=<end>``, one-hot per runway end: column ``runway`` if present, else from
  the wind by :func:`runway_state` (the ICAO rule) over each local day;
* a user column → numeric: the value (standardised with the training mean and s.d. when
  ``standardize``); text or categorical: one-hot ``name=value`` over the training categories.

Conventions. Every value is SI inside; the wind vector is the direction the air moves toward
(as :class:`hier_intent.simulator.operations.WindModel` and the TrajAir reader store it), and a
METAR's "from" direction is converted at the edge (:func:`wind_from_metar`). Times come from
:func:`utc_times`: a timezone-aware ``t``, or float ``t`` with ``reports.attrs["t0_utc"]`` (the
UTC instant of t = 0; the OpenSky reader sets it to the POSIX epoch). TrajAir has no absolute
time (its ``t`` is seconds within a recording): a time group on it is a one-line ValueError.
Per flight (``per="flight"``), the context is that of the flight's first report (the context
known when the tracker first sees the aircraft). A category not seen by :meth:`ContextEncoder.fit`
encodes as all zeros, not as an error.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from .airports import Airport, into_wind, load_airport
from .units import DEG, KT, kt_to_mps, time_seconds

__all__ = [
    "CALM_WIND_MPS",
    "CONTEXT_FORMAT",
    "CONTEXT_GROUPS",
    "CONTEXT_VERSION",
    "ContextEncoder",
    "ContextFrame",
    "ContextGroup",
    "TAILWIND_LIMIT_MPS",
    "TIME_GROUPS",
    "context_features",
    "has_absolute_time",
    "local_times",
    "runway_state",
    "utc_times",
    "wind_from_metar",
]

#: ``format`` and ``version`` of :meth:`ContextEncoder.to_dict`.
CONTEXT_FORMAT = "hier-intent-context-encoder"
CONTEXT_VERSION = 1
#: |along-runway wind| below this (m/s) counts as calm (no runway decision).
CALM_WIND_MPS = 0.5
#: Tailwind component up to which the runway in use is kept: 5 kt (ICAO PANS-ATM, Doc 4444, 7.2.2).
TAILWIND_LIMIT_MPS = 5.0 * KT
_WEEKDAYS = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")
_PER = ("flight", "report")


@dataclass(frozen=True)
class ContextGroup:
    """A named feature group of :data:`CONTEXT_GROUPS`.

    Attributes
    ----------
    name : str
    features : tuple of str
        Feature names it produces (``runway`` and the one-hot options add names at fit time).
    columns : tuple of str
        Report columns it reads (``"t"``: absolute times through :func:`utc_times`).
    description : str
    """

    name: str
    features: tuple[str, ...]
    columns: tuple[str, ...]
    description: str


#: The named feature groups (module docstring). Names not in here are report columns.
CONTEXT_GROUPS: dict[str, ContextGroup] = {g.name: g for g in (
    ContextGroup("wind", ("wind_east_ms", "wind_north_ms"), ("wind_east_mps", "wind_north_mps"),
                 "surface wind, m/s, the vector the air moves toward (east, north)"),
    ContextGroup("time_of_day", ("tod_sin", "tod_cos"), ("t",),
                 "local wall-clock time h on the unit circle: sin, cos of 2π h / 24"),
    ContextGroup("day_of_week", ("weekend",), ("t",),
                 "1 on local Saturday and Sunday (optionally one-hot dow=Mon … dow=Sun)"),
    ContextGroup("season", ("season_sin", "season_cos"), ("t",),
                 "local day of year d on the unit circle: sin, cos of 2π (d − 1) / days in the year"),
    ContextGroup("runway", (), ("runway",),
                 "one-hot runway end in use (column runway, else from the wind by the ICAO rule)"),
)}
#: The groups that need absolute times.
TIME_GROUPS = ("time_of_day", "day_of_week", "season")


# --------------------------------------------------------------------------- edges: wind, time

def wind_from_metar(direction_deg, speed_kt):
    """METAR surface wind → the (east, north) vector the air moves toward, m/s.

    Parameters
    ----------
    direction_deg : array_like, deg true
        The direction the wind blows *from* (METAR ``dddff``: 270 = a west wind).
    speed_kt : array_like, kt

    Returns
    -------
    (east, north) : arrays, m/s
        A 270° wind of 10 kt gives (+5.14, 0): the air moves east.
    """
    to = np.asarray(direction_deg, float) * DEG + np.pi
    v = kt_to_mps(np.asarray(speed_kt, float))
    return v * np.sin(to), v * np.cos(to)


def has_absolute_time(reports: pd.DataFrame) -> bool:
    """Whether :func:`utc_times` can give the reports' UTC times (module docstring)."""
    t = reports["t"]
    if pd.api.types.is_datetime64_any_dtype(t):
        return getattr(t.dt, "tz", None) is not None
    return reports.attrs.get("t0_utc") is not None


def utc_times(reports: pd.DataFrame, where: str = "context") -> pd.Series:
    """The reports' absolute times as timezone-aware UTC timestamps (index of ``reports``).

    Parameters
    ----------
    reports : DataFrame
        ``t`` timezone-aware; or float seconds with ``reports.attrs["t0_utc"]`` (ISO 8601, the
        UTC instant of t = 0; the OpenSky reader sets ``"1970-01-01T00:00:00Z"``).
    where : str
        Named in the error message.

    Raises
    ------
    ValueError
        One line: timestamps without a time zone, or a source with no absolute time (TrajAir).
    """
    t = reports["t"]
    if pd.api.types.is_datetime64_any_dtype(t):
        if t.dt.tz is None:
            raise ValueError(f"{where}: column t holds timestamps without a time zone; use UTC timestamps")
        return t.dt.tz_convert("UTC")
    t0 = reports.attrs.get("t0_utc")
    if t0 is None:
        raise ValueError(f"{where}: the source has no absolute time (t is seconds from an arbitrary origin, "
                         "as in TrajAir); time-of-day, day-of-week and season need UTC timestamps in t")
    start = pd.Timestamp(t0)
    start = start.tz_localize("UTC") if start.tzinfo is None else start.tz_convert("UTC")
    return pd.Series(start + pd.to_timedelta(time_seconds(t), unit="s"), index=reports.index)


def local_times(reports: pd.DataFrame, timezone: str, where: str = "context") -> pd.Series:
    """:func:`utc_times` in the IANA time zone ``timezone`` (daylight saving by ``zoneinfo``)."""
    return utc_times(reports, where).dt.tz_convert(timezone)


# --------------------------------------------------------------------------- runway from wind

def runway_state(w_along, day, t, first: str, second: str, calm_runway: str,
                 calm_mps: float = CALM_WIND_MPS, tailwind_limit_mps: float = TAILWIND_LIMIT_MPS) -> np.ndarray:
    """Runway end in use at each wind observation, by the ICAO rule over each day's history.

    Within a day, in time order, with w the along-runway wind (m/s, + toward the second end's
    threshold, i.e. the air moves from the first end's side):

    * the day's first |w| > ``calm_mps`` chooses the end into the wind (w < 0 → ``first``,
      w > 0 → ``second``);
    * after that the end in use is kept until its tailwind exceeds ``tailwind_limit_mps``
      (w > limit on ``first`` → ``second``; w < −limit on ``second`` → ``first``): ICAO PANS-ATM
      (Doc 4444) 7.2.2, a runway stays selectable up to a 5-kt tailwind;
    * before the day's first non-calm wind: ``calm_runway``.

    Vectorised: state = the day's last decision at the limit, else its first decision at the
    calm threshold, else ``calm_runway``. NaN wind makes no decision.

    Parameters
    ----------
    w_along : (n,) float, m/s
    day : (n,) array of hashables
        Day of each observation (the history restarts each day).
    t : (n,) float, s
        Time of each observation (order within a day; ties keep the input order).
    first, second : str
        Names of the runway's two ends (``first``: landing toward ``second``'s threshold).
    calm_runway : str
    calm_mps, tailwind_limit_mps : float, m/s

    Returns
    -------
    (n,) object array of end names, aligned with the input.
    """
    if not (0.0 <= calm_mps <= tailwind_limit_mps):
        raise ValueError(f"need 0 ≤ calm_mps ≤ tailwind_limit_mps, got {calm_mps}, {tailwind_limit_mps}")
    w_along = np.asarray(w_along, float)
    df = pd.DataFrame({"day": np.asarray(day), "t": np.asarray(t, float), "w": w_along,
                       "row": np.arange(len(w_along))}).sort_values(["day", "t", "row"], kind="stable")
    ww = df["w"].to_numpy()
    d = df["day"].to_numpy()

    def sign(th):
        return np.where(ww > th, 1.0, np.where(ww < -th, -1.0, np.nan))

    calm_dec = pd.Series(sign(calm_mps), index=df.index)
    seen = calm_dec.notna().groupby(d).cumsum().to_numpy() > 0  # the day's first non-calm wind has come
    first_dec = np.where(seen, calm_dec.groupby(d).transform("first").to_numpy(), np.nan)
    switch = pd.Series(sign(tailwind_limit_mps), index=df.index).groupby(d).ffill().to_numpy()
    st = np.where(np.isnan(switch), first_dec, switch)
    out = np.empty(len(w_along), dtype=object)
    out[df["row"].to_numpy()] = np.where(st < 0, first, np.where(st > 0, second, calm_runway))
    return out


# --------------------------------------------------------------------------- the frame

@dataclass(frozen=True)
class ContextFrame:
    """Context features of flights or reports: the design matrix of :mod:`hier_intent.priors`.

    Attributes
    ----------
    X : (N, F) float array
        One row per flight (its first report's context) or per report.
    feature_names : tuple of str
        The F column names, in order.
    index : pandas Index
        Flight ids (``per="flight"``, in order of first appearance) or the reports' index
        (``per="report"``).
    groups : dict
        Group or column name → the tuple of its feature names.
    """

    X: np.ndarray
    feature_names: tuple[str, ...]
    index: pd.Index
    groups: dict = field(default_factory=dict)

    def to_frame(self) -> pd.DataFrame:
        """The features as a DataFrame (columns ``feature_names``, index ``index``)."""
        return pd.DataFrame(self.X, columns=list(self.feature_names), index=self.index)

    def columns_of(self, group: str) -> np.ndarray:
        """The (N, k) block of ``X`` of one group."""
        pos = [self.feature_names.index(f) for f in self.groups[group]]
        return self.X[:, pos]


# --------------------------------------------------------------------------- the encoder

def _names(names) -> tuple[str, ...]:
    if isinstance(names, str):
        names = [n for n in names.split(",")]
    out = tuple(str(n).strip() for n in names if str(n).strip())
    if "none" in out:
        out = tuple(n for n in out if n != "none")
    if len(set(out)) != len(out):
        raise ValueError(f"context names repeat: {list(out)}")
    return out


def _first_rows(reports: pd.DataFrame) -> tuple[np.ndarray, pd.Index]:
    """Row positions of each flight's first report (by time) and the flight ids (first appearance)."""
    codes, uniques = pd.factorize(reports["flight_id"].astype(str), sort=False)
    order = np.lexsort((time_seconds(reports["t"]), codes))
    c = codes[order]
    start = np.r_[True, c[1:] != c[:-1]]
    return order[start], pd.Index(uniques, name="flight_id")


def _is_categorical(s: pd.Series) -> bool:
    return not (pd.api.types.is_numeric_dtype(s) or pd.api.types.is_bool_dtype(s))


class ContextEncoder:
    """Context features from reports (module docstring), scikit-learn estimator style.

    ``__init__`` stores the settings; :meth:`fit` learns the category vocabularies, the
    standardisation and the airport's time zone and runway ends (attributes ending in ``_``);
    :meth:`transform` encodes any reports of the same airport.

    Parameters
    ----------
    names : str or sequence of str
        Group names (:data:`CONTEXT_GROUPS`) and report columns, in feature order; a str is
        comma-separated (``"wind,time_of_day"``); ``"none"`` is dropped.
    standardize : bool
        Numeric user columns become (x − mean) / s.d. with the training mean and s.d.
    weekday_onehot : bool
        ``day_of_week`` also gives ``dow=Mon`` … ``dow=Sun``.
    """

    def __init__(self, names, *, standardize: bool = False, weekday_onehot: bool = False):
        self.names = names
        self.standardize = standardize
        self.weekday_onehot = weekday_onehot

    def get_params(self, deep: bool = True) -> dict:
        """The constructor's settings (scikit-learn contract)."""
        return {"names": self.names, "standardize": self.standardize, "weekday_onehot": self.weekday_onehot}

    def set_params(self, **params) -> "ContextEncoder":
        """Change constructor settings (scikit-learn contract); refit afterwards."""
        for k, v in params.items():
            if k not in self.get_params():
                raise ValueError(f"ContextEncoder has no parameter {k!r}")
            setattr(self, k, v)
        return self

    # ---- fit
    def fit(self, reports: pd.DataFrame, airport, per: str = "flight") -> "ContextEncoder":
        """Learn what the features need from training reports.

        Parameters
        ----------
        reports : DataFrame
            Canonical reports table with the columns the groups read (module docstring).
        airport : Airport or str
            Its time zone (local time) and runway ends (the ``runway`` group).
        per : {"flight", "report"}
            Rows the statistics are taken over (the flights' first reports, or every report).

        Returns
        -------
        self

        Raises
        ------
        ValueError
            A missing column (named with its group), a time group without absolute times.
        """
        ap = load_airport(airport) if isinstance(airport, str) else airport
        self.names_ = _names(self.names)
        self.airport_ = ap.name
        self.timezone_ = ap.timezone
        self.runway_ends_ = tuple((e.name, float(e.direction[0]), float(e.direction[1])) for e in ap.runway_ends)
        self.columns_ = {}
        rows = self._rows(reports, per)
        if "runway" in self.names_:
            rw = self._runway_values(reports, calm_runway=ap.runway_ends[0].name)
            counts = pd.Series(rw[rows]).value_counts()
            self.calm_runway_ = str(counts.index[0]) if len(counts) else ap.runway_ends[0].name
        else:
            self.calm_runway_ = ap.runway_ends[0].name
        for n in self.names_:
            if n not in CONTEXT_GROUPS:
                self.columns_[n] = self._fit_column(reports, n, rows)
        self.groups_ = {n: self._group_features(n) for n in self.names_}
        self.feature_names_ = tuple(f for n in self.names_ for f in self.groups_[n])
        return self

    def _fit_column(self, reports: pd.DataFrame, name: str, rows: np.ndarray) -> dict:
        if name not in reports.columns:
            raise ValueError(f"context column {name!r} is not in the reports (named groups: {sorted(CONTEXT_GROUPS)})")
        s = reports[name].iloc[rows]
        if _is_categorical(reports[name]):
            cats = sorted({str(v) for v in s.dropna()})
            return {"kind": "categorical", "categories": cats}
        x = s.to_numpy(float)
        x = x[np.isfinite(x)]
        mean = float(x.mean()) if x.size else 0.0
        sd = float(x.std()) if x.size > 1 else 0.0
        return {"kind": "numeric", "mean": mean, "sd": sd if sd > 0 else 1.0}

    def _group_features(self, name: str) -> tuple[str, ...]:
        if name == "runway":
            return tuple(f"runway={e[0]}" for e in self.runway_ends_)
        if name == "day_of_week" and self.weekday_onehot:
            return ("weekend",) + tuple(f"dow={d}" for d in _WEEKDAYS)
        if name in CONTEXT_GROUPS:
            return CONTEXT_GROUPS[name].features
        spec = self.columns_[name]
        if spec["kind"] == "categorical":
            return tuple(f"{name}={c}" for c in spec["categories"])
        return (name,)

    def fit_transform(self, reports: pd.DataFrame, airport, per: str = "flight") -> ContextFrame:
        """:meth:`fit` then :meth:`transform` on the same reports."""
        return self.fit(reports, airport, per=per).transform(reports, per=per)

    # ---- transform
    def transform(self, reports: pd.DataFrame, per: str = "flight") -> ContextFrame:
        """Encode reports into a :class:`ContextFrame`.

        Parameters
        ----------
        reports : DataFrame
        per : {"flight", "report"}
            One row per flight (the context at its first report) or per report.

        Raises
        ------
        ValueError
            Not fitted; a missing column (named with its group); a time group on a source with no
            absolute time; NaN in a numeric column.
        """
        if not hasattr(self, "feature_names_"):
            raise ValueError("ContextEncoder is not fitted: call fit(reports, airport) first")
        rows, index = self._rows(reports, per, with_index=True)
        sub = reports.iloc[rows]
        blocks = [self._encode(n, reports, sub, rows) for n in self.names_]
        X = np.column_stack(blocks) if blocks else np.zeros((len(rows), 0))
        return ContextFrame(X=np.asarray(X, float), feature_names=self.feature_names_, index=index,
                            groups={n: self.groups_[n] for n in self.names_})

    def _rows(self, reports: pd.DataFrame, per: str, with_index: bool = False):
        """Row positions encoded for ``per`` (and, with ``with_index``, the frame's index)."""
        if per not in _PER:
            raise ValueError(f"per must be 'flight' or 'report', got {per!r}")
        for c in ("flight_id", "t"):
            if c not in reports.columns:
                raise ValueError(f"context: the reports lack column {c!r}")
        rows, index = _first_rows(reports) if per == "flight" else (np.arange(len(reports)), reports.index)
        return (rows, index) if with_index else rows

    def _encode(self, name: str, reports: pd.DataFrame, sub: pd.DataFrame, rows: np.ndarray) -> np.ndarray:
        if name == "wind":
            return np.column_stack(_wind_columns(sub))
        if name in TIME_GROUPS:
            return self._time_block(name, sub)
        if name == "runway":
            rw = self._runway_values(reports, self.calm_runway_)[rows]
            return _one_hot(rw, [e[0] for e in self.runway_ends_])
        return self._column_block(name, sub)

    def _time_block(self, name: str, sub: pd.DataFrame) -> np.ndarray:
        loc = local_times(sub, self.timezone_, where=f"context group {name!r}")
        if name == "time_of_day":
            h = (loc.dt.hour + loc.dt.minute / 60.0 + (loc.dt.second + loc.dt.microsecond * 1e-6) / 3600.0).to_numpy(float)
            a = 2.0 * np.pi * h / 24.0
            return np.column_stack([np.sin(a), np.cos(a)])
        if name == "season":
            n_days = np.where(loc.dt.is_leap_year.to_numpy(bool), 366.0, 365.0)
            a = 2.0 * np.pi * (loc.dt.day_of_year.to_numpy(float) - 1.0) / n_days
            return np.column_stack([np.sin(a), np.cos(a)])
        dow = loc.dt.day_of_week.to_numpy(int)  # Monday = 0
        cols = [(dow >= 5).astype(float)]
        if self.weekday_onehot:
            cols += [(dow == k).astype(float) for k in range(7)]
        return np.column_stack(cols)

    def _runway_values(self, reports: pd.DataFrame, calm_runway: str) -> np.ndarray:
        """Runway end in use per report: the ``runway`` column, else the ICAO rule on the wind."""
        if "runway" in reports.columns:
            return reports["runway"].astype(str).to_numpy(object)
        try:
            we, wn = _wind_columns(reports)
        except ValueError:
            raise ValueError("context group 'runway' needs column 'runway' or the wind columns "
                             "'wind_east_mps', 'wind_north_mps', which the reports lack") from None
        ends = self.runway_ends_
        t = time_seconds(reports["t"])
        if has_absolute_time(reports):
            day = local_times(reports, self.timezone_).dt.tz_localize(None).to_numpy().astype("datetime64[D]")
        else:  # no dates: each flight is its own day (no history shared between flights)
            day = reports["flight_id"].astype(str).to_numpy(object)
        if len(ends) == 2:
            w = we * ends[0][1] + wn * ends[0][2]
            return runway_state(w, day, t, ends[0][0], ends[1][0], calm_runway)
        k = into_wind([e[1:] for e in ends], np.column_stack([we, wn]))
        return np.array([e[0] for e in ends], dtype=object)[k]

    def _column_block(self, name: str, sub: pd.DataFrame) -> np.ndarray:
        if name not in sub.columns:
            raise ValueError(f"context column {name!r} is not in the reports")
        spec = self.columns_[name]
        if spec["kind"] == "categorical":
            v = sub[name].astype(str).where(sub[name].notna(), None).to_numpy(object)
            return _one_hot(v, spec["categories"])
        x = sub[name].to_numpy(float)
        if not np.isfinite(x).all():
            raise ValueError(f"context column {name!r} has {int((~np.isfinite(x)).sum())} missing or "
                             "non-finite values: fill or drop them first")
        if self.standardize:
            x = (x - spec["mean"]) / spec["sd"]
        return x[:, None]

    # ---- persistence
    def to_dict(self) -> dict:
        """JSON-able, versioned record (``format``, ``version``, the settings and what fit learned)."""
        if not hasattr(self, "feature_names_"):
            raise ValueError("ContextEncoder is not fitted: nothing to save")
        return {"format": CONTEXT_FORMAT, "version": CONTEXT_VERSION, "names": list(self.names_),
                "standardize": bool(self.standardize), "weekday_onehot": bool(self.weekday_onehot),
                "airport": self.airport_, "timezone": self.timezone_,
                "runway_ends": [list(e) for e in self.runway_ends_], "calm_runway": self.calm_runway_,
                "columns": {k: dict(v) for k, v in self.columns_.items()},
                "feature_names": list(self.feature_names_),
                "groups": {k: list(v) for k, v in self.groups_.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ContextEncoder":
        """A fitted encoder from :meth:`to_dict`'s record; ValueError on another format or version."""
        if not isinstance(d, dict) or d.get("format") != CONTEXT_FORMAT:
            raise ValueError(f"not a context-encoder record (format {d.get('format') if isinstance(d, dict) else d!r})")
        if d.get("version") != CONTEXT_VERSION:
            raise ValueError(f"context-encoder record version {d.get('version')!r}; this package reads {CONTEXT_VERSION}")
        enc = cls(list(d["names"]), standardize=bool(d["standardize"]), weekday_onehot=bool(d["weekday_onehot"]))
        enc.names_ = tuple(d["names"])
        enc.airport_, enc.timezone_ = str(d["airport"]), str(d["timezone"])
        enc.runway_ends_ = tuple((str(e[0]), float(e[1]), float(e[2])) for e in d["runway_ends"])
        enc.calm_runway_ = str(d["calm_runway"])
        enc.columns_ = {k: dict(v) for k, v in d["columns"].items()}
        enc.groups_ = {k: tuple(v) for k, v in d["groups"].items()}
        enc.feature_names_ = tuple(d["feature_names"])
        return enc


def _wind_columns(reports: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(east, north) wind, m/s toward: ``wind_east_mps``/``wind_north_mps`` (or ``_ms``), else the
    METAR pair ``wind_dir_deg``/``wind_speed_kt``; one-line ValueError naming the group."""
    for e, n in (("wind_east_mps", "wind_north_mps"), ("wind_east_ms", "wind_north_ms")):
        if e in reports.columns and n in reports.columns:
            return reports[e].to_numpy(float), reports[n].to_numpy(float)
    if "wind_dir_deg" in reports.columns and "wind_speed_kt" in reports.columns:
        return wind_from_metar(reports["wind_dir_deg"].to_numpy(float), reports["wind_speed_kt"].to_numpy(float))
    raise ValueError("context group 'wind' needs columns 'wind_east_mps' and 'wind_north_mps' (or the METAR "
                     "pair 'wind_dir_deg', 'wind_speed_kt'), which the reports lack")


def _one_hot(values, categories) -> np.ndarray:
    """(n, len(categories)) 0/1; a value not among ``categories`` (or missing) is all zeros."""
    codes = pd.Index(list(categories), dtype=object).get_indexer(pd.Index(np.asarray(values, dtype=object)))
    out = np.zeros((len(codes), len(categories)))
    hit = codes >= 0
    out[np.flatnonzero(hit), codes[hit]] = 1.0
    return out


def context_features(reports: pd.DataFrame, airport: Airport | str, names: str | Sequence[str], per: str = "flight",
                     **settings: bool) -> ContextFrame:
    """``ContextEncoder(names, **settings).fit(reports, airport, per).transform(reports, per)``.

    Parameters
    ----------
    reports : DataFrame
        Canonical reports with the columns the groups read (module docstring).
    airport : Airport or str
        Time zone and runway ends.
    names : str or sequence of str
        Groups and columns (:class:`ContextEncoder`).
    per : {"flight", "report"}
    **settings : bool
        ``standardize``, ``weekday_onehot`` (:class:`ContextEncoder`).

    Returns
    -------
    ContextFrame
        X of shape (N, F): N flights (or reports), F features.
    """
    return ContextEncoder(names, **settings).fit_transform(reports, airport, per=per)
