"""Data I/O: the canonical reports table, simulated data sets, OpenSky tables and TrajAir.

Canonical reports table (docs/interfaces.md "Data"), one row per ADS-B report, SI units, ENU about
the airport reference point:

=========== ============================================================================
column      meaning
=========== ============================================================================
flight_id   str
t           float seconds, or a timezone-aware UTC timestamp (the readers turn it into float
            POSIX seconds with ``attrs["t0_utc"]``, :func:`posix_time_table`)
east_m      m, reported east position
north_m     m, reported north position
alt_m       m above the field, reported (quantized) barometric altitude
v_east_mps  m/s, reported ground velocity east (NaN for position-only sources)
v_north_mps m/s, reported ground velocity north (NaN for position-only sources)
=========== ============================================================================

Absolute time: a timezone-aware ``t`` (the daily traffic's files, parquet files that have one;
read back as float POSIX seconds), or float ``t`` with ``attrs["t0_utc"]`` (the UTC instant of
t = 0: what the readers give for both); TrajAir has none. Other columns (e.g. ``wind_east_mps``, ``wind_north_mps``) are kept as extras. Parquet files
carry the airport name (and other small metadata) under the schema-metadata key
``hier_intent``; :func:`read_reports` puts it in ``df.attrs``.

Every reader validates what it reads (:func:`validate_reports`): each problem either raises
:class:`DataValidationError` or is repaired in a documented way and recorded in the
:class:`ValidationReport` stored in ``df.attrs["validation"]``. Nothing is dropped silently.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path
from typing import Any, Union

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .airports import Airport, airport_names, load_airport
from .measurement import REPORT_COLUMNS
from .jsonio import dumps, write_text_atomic
from .outputs import atomic_path
from .units import FT, KT, deg_to_rad, fpm_to_mps, ft_to_m, kt_to_mps, time_seconds, velocity_from_heading

__all__ = [
    "REPORT_COLUMNS",
    "DataValidationError",
    "ValidationIssue",
    "ValidationReport",
    "validate_reports",
    "empty_diagnosis",
    "far_flights",
    "check_truth_matches",
    "DEFAULT_RADIUS_M",
    "Track",
    "tracks_from_reports",
    "write_reports",
    "read_reports",
    "write_dataset",
    "read_dataset",
    "read_any",
    "read_opensky",
    "T0_POSIX",
    "posix_time_table",
    "reports_from_geodetic",
    "geodetic_report_columns",
    "check_units",
    "read_trajair",
    "trajair_day_index",
    "DEFAULT_MAX_GAP_S",
    "DEFAULT_MAX_SPEED_MPS",
    "PathArg",
]

#: A path argument: ``str`` or ``os.PathLike``.
PathArg = Union[str, "os.PathLike[str]"]

logger = logging.getLogger(__name__)

#: ``attrs["t0_utc"]`` of a table whose float ``t`` is POSIX seconds (what the readers give for
#: OpenSky data and for UTC timestamps): the UTC instant of t = 0 (:func:`hier_intent.context.utc_times`).
T0_POSIX = "1970-01-01T00:00:00Z"

#: Split a track where reports stop for longer than this (s).
DEFAULT_MAX_GAP_S = 30.0
#: Physical speed limit for general aviation in the terminal area: 250 kt (m/s).
DEFAULT_MAX_SPEED_MPS = 250.0 * KT
#: Lowest plausible altitude above the field (m): 1,000 ft below covers an uncorrected
#: pressure altitude at QNH up to ~30.9 inHg.
DEFAULT_ALT_MIN_M = -ft_to_m(1000.0).item()
#: Highest altitude above the field accepted when no airport is given (m, 60,000 ft).
DEFAULT_ALT_MAX_M = ft_to_m(60000.0).item()
#: Flights farther than this from the airport reference point are not the airport's traffic (m):
#: ``learn`` refuses them, ``predict`` reports them (:func:`far_flights`).
DEFAULT_RADIUS_M = 50_000.0

_META_KEY = b"hier_intent"
_REPORTS_FORMAT = "hier-intent-reports"
_NUMERIC = ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")
_SPLIT_SEP = "#"


class DataValidationError(ValueError):
    """Input data that cannot be used (or, with ``on_invalid="raise"``, needs a repair)."""


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ValidationIssue:
    """One kind of problem found by :func:`validate_reports` and what was done about it.

    Attributes
    ----------
    check : str
        ``nan_value``, ``partial_velocity``, ``non_monotonic``, ``duplicate_time``,
        ``speed_limit``, ``altitude_limit``, ``position_spike``, ``position_jump``, ``gap``,
        ``short_flight`` or ``flight_id_type``.
    action : str
        ``dropped_rows``, ``velocity_set_nan``, ``sorted``, ``split`` or ``converted``.
    n_rows : int
        Rows affected (for ``split``: the number of new segments).
    flight_ids : tuple of str
        Flights affected (at most 20 listed).
    n_flights : int
        Number of flights affected.
    detail : str
    """

    check: str
    action: str
    n_rows: int
    flight_ids: tuple[str, ...]
    n_flights: int
    detail: str = ""

    def __str__(self) -> str:
        ids = ", ".join(self.flight_ids[:3]) + (" …" if self.n_flights > 3 else "")
        return (f"{self.check}: {self.action} ({self.n_rows} rows, {self.n_flights} flights: {ids})"
                + (f" — {self.detail}" if self.detail else ""))


@dataclass
class ValidationReport:
    """What :func:`validate_reports` found and repaired.

    Attributes
    ----------
    n_rows_in, n_rows_out : int
    n_flights_in, n_flights_out : int
    issues : list of ValidationIssue
    """

    n_rows_in: int = 0
    n_rows_out: int = 0
    n_flights_in: int = 0
    n_flights_out: int = 0
    issues: list[ValidationIssue] = field(default_factory=list)
    #: Why every row was dropped (set only when rows came in and none came out).
    diagnosis: str = ""

    @property
    def n_dropped(self) -> int:
        """Rows dropped, all reasons together (``n_rows_in − n_rows_out``)."""
        return self.n_rows_in - self.n_rows_out

    def counts(self) -> dict[str, dict[str, int]]:
        """``{"dropped": {check: rows}, "repaired": {check: rows}}``: rows dropped and rows repaired
        (velocity cleared, sorted, split, converted) per check, in the order found."""
        out: dict[str, dict[str, int]] = {"dropped": {}, "repaired": {}}
        for i in self.issues:
            kind = "dropped" if i.action == "dropped_rows" else "repaired"
            out[kind][i.check] = out[kind].get(i.check, 0) + i.n_rows
        return out

    def one_line(self) -> str:
        """One line for a command's output: rows in / out and the counts per reason."""
        c = self.counts()
        parts = [f"{self.n_rows_in:,} rows in, {self.n_rows_out:,} kept"]
        for kind in ("dropped", "repaired"):
            if c[kind]:
                parts.append(f"{kind} " + ", ".join(f"{k} {v:,}" for k, v in c[kind].items()))
        return "; ".join(parts) + (f"; {self.diagnosis}" if self.diagnosis else "")

    @property
    def ok(self) -> bool:
        """True when the data needed no repair."""
        return not self.issues

    def rows(self, check: str) -> int:
        """Total rows affected by issues of kind ``check``."""
        return sum(i.n_rows for i in self.issues if i.check == check)

    def has(self, check: str) -> bool:
        """Whether an issue of kind ``check`` was found."""
        return any(i.check == check for i in self.issues)

    def summary(self) -> str:
        """A few human-readable lines."""
        head = (f"{self.n_rows_in} rows / {self.n_flights_in} flights in → "
                f"{self.n_rows_out} rows / {self.n_flights_out} flights out")
        return "\n".join([head] + [f"  {i}" for i in self.issues])

    def to_dict(self) -> dict:
        """JSON-serialisable form."""
        return {"n_rows_in": self.n_rows_in, "n_rows_out": self.n_rows_out,
                "n_flights_in": self.n_flights_in, "n_flights_out": self.n_flights_out,
                "diagnosis": self.diagnosis,
                "issues": [{"check": i.check, "action": i.action, "n_rows": i.n_rows,
                            "n_flights": i.n_flights, "flight_ids": list(i.flight_ids),
                            "detail": i.detail} for i in self.issues]}


class _Recorder:
    def __init__(self, on_invalid: str, report: ValidationReport):
        self.on_invalid = on_invalid
        self.report = report

    def __call__(self, check, action, n_rows, flights, detail=""):
        flights = pd.unique(np.asarray(flights, dtype=object))
        issue = ValidationIssue(check, action, int(n_rows), tuple(str(f) for f in flights[:20]),
                                int(len(flights)), detail)
        if self.on_invalid == "raise":
            raise DataValidationError(f"invalid reports: {issue}")
        self.report.issues.append(issue)


def _time_seconds(t: pd.Series) -> np.ndarray:
    """:func:`hier_intent.units.time_seconds`, its errors as :class:`DataValidationError`."""
    try:
        return time_seconds(t)
    except ValueError as exc:
        raise DataValidationError(str(exc)) from None


def _segment_starts(codes: np.ndarray) -> np.ndarray:
    """Boolean mask of rows that start a new run of equal codes."""
    start = np.ones(len(codes), dtype=bool)
    start[1:] = codes[1:] != codes[:-1]
    return start


@dataclass
class _Rows:
    """The table being validated (sorted by flight), its times (s) and flight codes kept row-aligned."""

    df: pd.DataFrame
    t: np.ndarray
    codes: np.ndarray
    uniques: Any

    def keep(self, mask: np.ndarray) -> None:
        """Keep the rows where ``mask`` is true (index reset)."""
        self.df = self.df.loc[mask].reset_index(drop=True)
        self.t = self.t[mask]
        self.codes = self.codes[mask]

    def flights(self, mask: np.ndarray) -> pd.Series:
        return self.df.loc[mask, "flight_id"]


def _check_columns(df: pd.DataFrame) -> None:
    """Raise :class:`DataValidationError` unless ``df`` is a DataFrame with numeric report columns."""
    if not isinstance(df, pd.DataFrame):
        raise DataValidationError(f"reports must be a pandas DataFrame, got {type(df).__name__}")
    missing = [c for c in REPORT_COLUMNS if c not in df.columns]
    if missing:
        raise DataValidationError(f"reports table lacks columns {missing}; required {list(REPORT_COLUMNS)}")
    for c in _NUMERIC:
        if not pd.api.types.is_numeric_dtype(df[c]) or pd.api.types.is_bool_dtype(df[c]):
            raise DataValidationError(f"column {c} must be numeric, got dtype {df[c].dtype}")


def _altitude_limits(airport: Airport | str | None, alt_min_m: float | None,
                     alt_max_m: float | None) -> tuple[float, float]:
    """Altitude limits (m above the field): the given ones, else −1,000 ft and the ceiling (60,000 ft)."""
    if isinstance(airport, str):
        airport = load_airport(airport)
    lo = DEFAULT_ALT_MIN_M if alt_min_m is None else alt_min_m
    if alt_max_m is None:
        alt_max_m = airport.airspace_ceiling_m if airport is not None else DEFAULT_ALT_MAX_M
    return lo, alt_max_m


def _string_flight_ids(out: pd.DataFrame, rec: _Recorder) -> np.ndarray:
    """Convert non-string flight ids to str (in place); returns the NaN-id mask."""
    fid = out["flight_id"]
    nan_id = fid.isna().to_numpy()
    if (~nan_id).any() and pd.api.types.infer_dtype(fid[~nan_id], skipna=True) != "string":
        rec("flight_id_type", "converted", int((~nan_id).sum()), [], f"dtype {fid.dtype} → str")
        out["flight_id"] = fid.where(nan_id, fid.astype(str))
    return nan_id


def _drop_non_finite(out: pd.DataFrame, t_sec: np.ndarray, nan_id: np.ndarray,
                     rec: _Recorder) -> tuple[pd.DataFrame, np.ndarray]:
    """Drop rows with a NaN / inf flight id, time or position (``nan_value``)."""
    bad = nan_id | ~np.isfinite(t_sec)
    parts = []
    for c in ("east_m", "north_m", "alt_m"):
        b = ~np.isfinite(out[c].to_numpy(float))
        if b.any():
            parts.append(f"{c}: {int(b.sum())}")
        bad |= b
    if nan_id.any():
        parts.append(f"flight_id: {int(nan_id.sum())}")
    if (~np.isfinite(t_sec)).any():
        parts.append(f"t: {int((~np.isfinite(t_sec)).sum())}")
    if bad.any():
        rec("nan_value", "dropped_rows", int(bad.sum()), out.loc[bad, "flight_id"].fillna("<NaN>"),
            "non-finite " + ", ".join(parts))
        out, t_sec = out.loc[~bad].reset_index(drop=True), t_sec[~bad]
    return out, t_sec


def _clear_partial_velocity(out: pd.DataFrame, rec: _Recorder) -> None:
    """Set both velocity components NaN where only one is given (``partial_velocity``)."""
    ve, vn = out["v_east_mps"].to_numpy(float), out["v_north_mps"].to_numpy(float)
    part = np.isfinite(ve) != np.isfinite(vn)
    if part.any():
        rec("partial_velocity", "velocity_set_nan", int(part.sum()), out.loc[part, "flight_id"],
            "one velocity component missing")
        out.loc[part, ["v_east_mps", "v_north_mps"]] = np.nan


def _sort_flights(out: pd.DataFrame, t_sec: np.ndarray, rec: _Recorder) -> _Rows:
    """Flights by first appearance, time ascending (stable) within a flight (``non_monotonic``)."""
    codes, uniques = pd.factorize(out["flight_id"], sort=False)
    by_code = np.argsort(codes, kind="stable")  # file order within each flight
    c_s, t_s = codes[by_code], t_sec[by_code]
    back = (c_s[1:] == c_s[:-1]) & (t_s[1:] < t_s[:-1])
    if back.any():
        fl_bad = np.unique(c_s[1:][back])
        n_rows = int(np.isin(codes, fl_bad).sum())
        rec("non_monotonic", "sorted", n_rows, uniques[fl_bad],
            f"{int(back.sum())} backward time steps within flights")
    order = np.lexsort((t_sec, codes))
    if not np.array_equal(order, np.arange(len(order))):
        out, t_sec, codes = out.iloc[order].reset_index(drop=True), t_sec[order], codes[order]
    return _Rows(out, t_sec, codes, uniques)


def _drop_duplicate_times(rows: _Rows, rec: _Recorder) -> None:
    """Keep the first report at each time of a flight (``duplicate_time``; contiguous after the sort)."""
    codes, t_sec = rows.codes, rows.t
    dup = np.zeros(len(rows.df), dtype=bool)
    dup[1:] = (codes[1:] == codes[:-1]) & (t_sec[1:] == t_sec[:-1])
    if dup.any():
        pos = rows.df[["east_m", "north_m", "alt_m"]].to_numpy(float)
        first = np.maximum.accumulate(np.where(~dup, np.arange(len(dup)), 0))  # run start
        conflicting = int(np.sum(np.any(np.abs(pos[dup] - pos[first[dup]]) > 1e-6, axis=1)))
        rec("duplicate_time", "dropped_rows", int(dup.sum()), rows.flights(dup),
            f"kept the first report at each time; {conflicting} dropped rows had a different position")
        rows.keep(~dup)


def _clear_fast_velocity(rows: _Rows, max_speed_mps: float, rec: _Recorder) -> None:
    """Set the velocity NaN where the reported ground speed exceeds ``max_speed_mps`` (``speed_limit``)."""
    out = rows.df
    spd = np.hypot(out["v_east_mps"].to_numpy(float), out["v_north_mps"].to_numpy(float))
    fast = np.isfinite(spd) & (spd > max_speed_mps)
    if fast.any():
        rec("speed_limit", "velocity_set_nan", int(fast.sum()), rows.flights(fast),
            f"reported ground speed > {max_speed_mps / KT:.0f} kt (max {spd[fast].max() / KT:.0f} kt)")
        out.loc[fast, ["v_east_mps", "v_north_mps"]] = np.nan


def _drop_altitude_outliers(rows: _Rows, alt_min_m: float, alt_max_m: float, rec: _Recorder) -> None:
    """Drop rows whose altitude is outside [alt_min_m, alt_max_m] (``altitude_limit``)."""
    alt = rows.df["alt_m"].to_numpy(float)
    off = (alt < alt_min_m) | (alt > alt_max_m)
    if off.any():
        rec("altitude_limit", "dropped_rows", int(off.sum()), rows.flights(off),
            f"altitude outside [{alt_min_m:.0f}, {alt_max_m:.0f}] m above the field")
        rows.keep(~off)


def _implied_fast(rows: _Rows, max_speed_mps: float, position_slack_m: float) -> np.ndarray:
    """f (K + 1,): f[i] — the step from row i − 1 to row i of one flight is faster than the limit (+ slack)."""
    e, n = rows.df["east_m"].to_numpy(float), rows.df["north_m"].to_numpy(float)
    c = rows.codes
    f = np.zeros(len(e) + 1, dtype=bool)
    if len(e) > 1:
        d = np.hypot(np.diff(e), np.diff(n))
        dt = np.diff(rows.t)
        f[1:-1] = (c[1:] == c[:-1]) & (d > max_speed_mps * dt + position_slack_m)
    return f


def _drop_spikes(rows: _Rows, max_speed_mps: float, position_slack_m: float, rec: _Recorder) -> np.ndarray:
    """Drop isolated position spikes (too fast in *and* out, ``position_spike``).

    Returns the mask of the remaining rows that start a new segment (a position jump: the step
    into them is too fast).
    """
    f = _implied_fast(rows, max_speed_mps, position_slack_m)
    spike = f[:-1] & f[1:]
    if spike.any():
        rec("position_spike", "dropped_rows", int(spike.sum()), rows.flights(spike),
            f"implied speed > {max_speed_mps / KT:.0f} kt into and out of the report")
        rows.keep(~spike)
        f = _implied_fast(rows, max_speed_mps, position_slack_m)
    return f[:-1]


def _split_flights(rows: _Rows, jump: np.ndarray, max_gap_s: float, max_speed_mps: float, rec: _Recorder) -> None:
    """Split flights at position jumps (``position_jump``) and gaps > ``max_gap_s`` (``gap``): ids ``<id>#k``."""
    codes, out = rows.codes, rows.df
    gap = np.zeros(len(out), dtype=bool)
    gap[1:] = (codes[1:] == codes[:-1]) & (np.diff(rows.t) > max_gap_s)
    if jump.any():
        rec("position_jump", "split", int(jump.sum()), rows.flights(jump),
            f"implied speed > {max_speed_mps / KT:.0f} kt between consecutive reports")
    if gap.any():
        rec("gap", "split", int(gap.sum()), rows.flights(gap), f"no report for more than {max_gap_s:g} s")
    cut = jump | gap
    if cut.any():
        seg = np.cumsum(cut) - np.maximum.accumulate(np.where(_segment_starts(codes), np.cumsum(cut), 0))
        ids = out["flight_id"].to_numpy(object)
        new = np.where(seg > 0, ids + _SPLIT_SEP + seg.astype(str), ids)
        clash = set(new[seg > 0]) & set(ids)
        if clash:
            raise DataValidationError(f"cannot split flights: new ids {sorted(clash)[:3]} already exist")
        out["flight_id"] = new
        rows.codes, rows.uniques = pd.factorize(out["flight_id"], sort=False)


def _drop_short_flights(rows: _Rows, min_reports: int, rec: _Recorder) -> None:
    """Drop flights with fewer than ``min_reports`` rows (``short_flight``)."""
    codes = rows.codes
    counts = np.bincount(codes, minlength=len(rows.uniques)) if len(codes) else np.zeros(0, int)
    short = counts[codes] < min_reports if len(codes) else np.zeros(0, bool)
    if short.any():
        rec("short_flight", "dropped_rows", int(short.sum()), rows.flights(short),
            f"fewer than {min_reports} reports")
        rows.keep(~short)


def empty_diagnosis(df: pd.DataFrame, report: ValidationReport, max_gap_s: float = DEFAULT_MAX_GAP_S) -> str:
    """Why :func:`validate_reports` kept no row of ``df``: the check that dropped most rows and, when
    the median step between a flight's reports is about a thousand times the gap limit's scale
    (≥ 100 s, the rows split into single reports), "timestamps look like milliseconds"."""
    dropped = report.counts()["dropped"]
    main = max(dropped, key=lambda k: dropped[k]) if dropped else "none"
    text = f"every row was dropped (most by {main})"
    try:
        t = time_seconds(df["t"])
        codes = pd.factorize(df["flight_id"].astype(str))[0]
        finite = np.isfinite(t)  # inf − inf has no step: only finite times are compared
        t, codes = t[finite], codes[finite]
        o = np.lexsort((t, codes))
        step = np.diff(t[o])[(np.diff(codes[o]) == 0)]
        step = step[step > 0]
    except (ValueError, TypeError):
        return text
    if len(step) and np.median(step) >= max(100.0, max_gap_s):
        med = float(np.median(step))
        hint = "milliseconds" if 100.0 <= med < 100_000.0 else "microseconds or nanoseconds"
        text += (f": timestamps look like {hint} (median step between a flight's reports {med:,.0f}, "
                 f"more than the {max_gap_s:g}-s gap limit); give t in seconds")
    return text


def validate_reports(df: pd.DataFrame, *, max_gap_s: float = DEFAULT_MAX_GAP_S,
                     max_speed_mps: float = DEFAULT_MAX_SPEED_MPS,
                     alt_min_m: float | None = None, alt_max_m: float | None = None,
                     airport: Airport | str | None = None, min_reports: int = 2,
                     position_slack_m: float = 100.0,
                     on_invalid: str = "repair") -> tuple[pd.DataFrame, ValidationReport]:
    """Check a reports table and repair what can be repaired, recording every repair.

    Checks, in order (``on_invalid="raise"`` turns every repair into a
    :class:`DataValidationError`):

    ============================ ==============================================================
    problem                      handling
    ============================ ==============================================================
    missing column / bad dtype   always raises
    non-string flight_id         converted to str (``flight_id_type``)
    NaN / inf in flight_id, t,   row dropped (``nan_value``)
    east_m, north_m, alt_m
    only one velocity component  both set to NaN (``partial_velocity``)
    times out of order           rows sorted within the flight (``non_monotonic``)
    duplicate time in a flight   later rows dropped (``duplicate_time``)
    reported speed > max_speed   velocity set to NaN (``speed_limit``)
    altitude outside limits      row dropped (``altitude_limit``)
    isolated position spike      row dropped when the implied speed into *and* out of it
                                 exceeds ``max_speed`` (+ slack) (``position_spike``)
    remaining position jump      flight split there (``position_jump``)
    gap > max_gap_s              flight split there (``gap``)
    flight < min_reports rows    flight dropped (``short_flight``)
    ============================ ==============================================================

    A split flight keeps its id for the first segment; later segments get ``"<id>#1"``,
    ``"<id>#2"``, …

    Parameters
    ----------
    df : DataFrame
        Reports table (:data:`REPORT_COLUMNS`, extra columns kept).
    max_gap_s : float, s
        Longest silence inside one track.
    max_speed_mps : float, m/s
        Physical ground-speed limit (default 250 kt).
    alt_min_m, alt_max_m : float, m above the field, optional
        Altitude limits; defaults −1,000 ft and, with ``airport``, the airspace ceiling
        (else 60,000 ft).
    airport : Airport or str, optional
    min_reports : int
        Flights with fewer reports after the repairs are dropped (recorded).
    position_slack_m : float, m
        Allowance for position noise in the implied-speed test: a step is too fast when
        distance > max_speed · Δt + slack (TrajAir's resampled positions jitter by tens of
        metres per second; a real glitch is hundreds of metres).
    on_invalid : {"repair", "raise"}

    Returns
    -------
    clean : DataFrame
        Sorted by flight (order of first appearance) and time, index reset; ``attrs`` copied.
    report : ValidationReport
    """
    if on_invalid not in ("repair", "raise"):
        raise ValueError(f"on_invalid must be 'repair' or 'raise', got {on_invalid!r}")
    _check_columns(df)
    alt_min_m, alt_max_m = _altitude_limits(airport, alt_min_m, alt_max_m)
    attrs = dict(df.attrs)
    report = ValidationReport(n_rows_in=len(df), n_flights_in=int(df["flight_id"].nunique()))
    rec = _Recorder(on_invalid, report)
    out = df.reset_index(drop=True).copy()
    out.attrs = {}
    nan_id = _string_flight_ids(out, rec)
    # any float is input: overflow of absurd values (1e308 m) gives ±inf / NaN, which the checks treat
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        out, t_sec = _drop_non_finite(out, _time_seconds(out["t"]), nan_id, rec)
        _clear_partial_velocity(out, rec)
        rows = _sort_flights(out, t_sec, rec)
        _drop_duplicate_times(rows, rec)
        _clear_fast_velocity(rows, max_speed_mps, rec)
        _drop_altitude_outliers(rows, alt_min_m, alt_max_m, rec)
        jump = _drop_spikes(rows, max_speed_mps, position_slack_m, rec)
        _split_flights(rows, jump, max_gap_s, max_speed_mps, rec)
        _drop_short_flights(rows, min_reports, rec)
    out = rows.df
    if len(out) == 0 and len(df):
        report.diagnosis = empty_diagnosis(df, report, max_gap_s)
    report.n_rows_out = len(out)
    report.n_flights_out = int(out["flight_id"].nunique())
    out.attrs = attrs
    out.attrs["validation"] = report
    logger.debug("validate_reports: %s", report.summary())
    return out, report


def far_flights(reports: pd.DataFrame, radius_m: float = DEFAULT_RADIUS_M) -> tuple[list[str], float]:
    """Flights with a report farther than ``radius_m`` (horizontal, m) from the airport reference
    point (the ENU origin), and the largest such distance (m; 0 when there are none).

    A flight 10,000 km away is not traffic of the airport: a wrong airport, wrong units or a
    corrupted position column.
    """
    d = np.hypot(reports["east_m"].to_numpy(float), reports["north_m"].to_numpy(float))
    far = d > radius_m
    if not far.any():
        return [], 0.0
    ids = pd.unique(reports.loc[far, "flight_id"].astype(str))
    return [str(f) for f in ids], float(np.max(d[far]))


def check_truth_matches(reports: pd.DataFrame, truth: pd.DataFrame, source: str = "truth") -> None:
    """Raise :class:`DataValidationError` unless every report's (flight, time) has a truth row.

    Flight ids split by :func:`validate_reports` (``"<id>#k"``) are matched by their original id.
    A truth table from another simulation (other flights or other times) would otherwise be
    scored as kilometre-size "errors".
    """
    if "flight_id" not in truth.columns or "t" not in truth.columns:
        raise DataValidationError(f"{source}: truth table lacks flight_id / t")
    fid = reports["flight_id"].astype(str).str.split(_SPLIT_SEP, n=1).str[0]
    key = pd.MultiIndex.from_arrays([fid.to_numpy(object), time_seconds(reports["t"])])
    tkey = pd.MultiIndex.from_arrays([truth["flight_id"].astype(str).to_numpy(object), time_seconds(truth["t"])])
    missing = ~key.isin(tkey)
    if missing.any():
        first = int(np.flatnonzero(missing)[0])
        n_fl = int(pd.unique(fid[missing]).size)
        raise DataValidationError(
            f"{source} does not match the reports: {int(missing.sum()):,} of {len(key):,} reports ({n_fl} flights) "
            f"have no truth row, e.g. flight {fid.iloc[first]!r} at t = {key[first][1]:g} s (truth from "
            f"another data set?)")


# --------------------------------------------------------------------------------------------
# Tracks
# --------------------------------------------------------------------------------------------

@dataclass
class Track:
    """The reports of one flight as arrays (SI units, ENU about the airport).

    Attributes
    ----------
    flight_id : str
    t : ndarray, shape (K,), s (POSIX seconds if the table held UTC timestamps)
    east, north : ndarray, shape (K,), m
    alt : ndarray, shape (K,), m above the field
    v_east, v_north : ndarray, shape (K,), m/s (NaN where the source has no velocity)
    extra : dict of str → ndarray, shape (K,)
        Other columns of the table (e.g. ``wind_east_mps``).
    """

    flight_id: str
    t: np.ndarray
    east: np.ndarray
    north: np.ndarray
    alt: np.ndarray
    v_east: np.ndarray
    v_north: np.ndarray
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def position(self) -> np.ndarray:
        """ENU positions, shape (K, 3), m."""
        return np.column_stack([self.east, self.north, self.alt])

    @property
    def velocity(self) -> np.ndarray:
        """Reported ground velocity, shape (K, 2), m/s (NaN where absent)."""
        return np.column_stack([self.v_east, self.v_north])

    @property
    def has_velocity(self) -> bool:
        """True when every report carries a velocity."""
        return bool(np.all(np.isfinite(self.v_east)) and np.all(np.isfinite(self.v_north)))

    @property
    def duration(self) -> float:
        """t[-1] − t[0], s."""
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0


def tracks_from_reports(df: pd.DataFrame) -> list[Track]:
    """Split a (validated) reports table into one :class:`Track` per flight.

    Flights come in order of first appearance; within a flight the rows must be in strictly
    increasing time (run :func:`validate_reports` first), else :class:`DataValidationError`.
    """
    missing = [c for c in REPORT_COLUMNS if c not in df.columns]
    if missing:
        raise DataValidationError(f"reports table lacks columns {missing}")
    if len(df) == 0:
        return []
    codes, uniques = pd.factorize(df["flight_id"], sort=False)
    order = np.argsort(codes, kind="stable")
    codes = codes[order]
    t = _time_seconds(df["t"])[order]
    same = codes[1:] == codes[:-1]
    if np.any(same & (np.diff(t) <= 0)):
        raise DataValidationError("report times are not strictly increasing within a flight; "
                                  "run validate_reports first")
    bounds = np.flatnonzero(_segment_starts(codes))[1:]
    cols = {c: df[c].to_numpy()[order] for c in df.columns if c not in ("flight_id", "t")}
    split = {c: np.split(v, bounds) for c, v in cols.items()}
    ts = np.split(t, bounds)
    extra_cols = [c for c in df.columns if c not in REPORT_COLUMNS]
    tracks = []
    for i, fid in enumerate(uniques):
        tracks.append(Track(
            flight_id=str(fid), t=ts[i],
            east=split["east_m"][i].astype(float), north=split["north_m"][i].astype(float),
            alt=split["alt_m"][i].astype(float),
            v_east=split["v_east_mps"][i].astype(float), v_north=split["v_north_mps"][i].astype(float),
            extra={c: split[c][i] for c in extra_cols}))
    return tracks


# --------------------------------------------------------------------------------------------
# Parquet reports and simulated data sets
# --------------------------------------------------------------------------------------------

def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if k == "validation":
            continue
        try:
            json.dumps(v)
        except TypeError:
            continue
        out[k] = v
    return out


def write_reports(df: pd.DataFrame, path: PathArg, airport: str | Airport | None = None) -> Path:
    """Write a reports table to parquet with the airport name in the schema metadata.

    Parameters
    ----------
    df : DataFrame
        Reports table (:data:`REPORT_COLUMNS` plus any extras).
    path : path-like
    airport : str, optional
        Airport name; default ``df.attrs["airport"]``. Required one way or the other.
    """
    missing = [c for c in REPORT_COLUMNS if c not in df.columns]
    if missing:
        raise DataValidationError(f"reports table lacks columns {missing}")
    airport = airport if airport is not None else df.attrs.get("airport")
    if not airport:
        raise ValueError("write_reports needs the airport name (argument or df.attrs['airport'])")
    if isinstance(airport, Airport):
        airport = airport.name
    meta = _jsonable(dict(df.attrs))
    meta.update({"format": _REPORTS_FORMAT, "version": 1, "airport": str(airport)})
    try:
        table = _arrow_table(df)
    except pa.ArrowException as exc:  # e.g. flight ids of mixed types
        raise DataValidationError(f"cannot store the reports table as parquet: {str(exc).splitlines()[0]}") from None
    schema_meta = dict(table.schema.metadata or {})
    schema_meta[_META_KEY] = json.dumps(meta).encode()
    path = Path(path)
    with atomic_path(path) as tmp:  # an interrupted write leaves the earlier file, never half of one
        pq.write_table(table.replace_schema_metadata(schema_meta), tmp)
    return path


def _arrow_table(df: pd.DataFrame) -> pa.Table:
    """The table's columns as Arrow, without ``df.attrs`` (the metadata we store is explicit, and a
    read table's ``attrs["validation"]`` is not JSON)."""
    frame = df.reset_index(drop=True)
    frame.attrs = {}
    return pa.Table.from_pandas(frame, preserve_index=False)


def _read_parquet_with_meta(path) -> tuple[pd.DataFrame, dict]:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such file: {path}")
    try:
        table = pq.read_table(path)
        raw = (table.schema.metadata or {}).get(_META_KEY)
        meta = json.loads(raw) if raw else {}
        df = table.to_pandas()
    except (pa.ArrowException, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataValidationError(f"{path}: not a readable parquet reports file ({str(exc).splitlines()[0]})") from None
    if not isinstance(meta, dict):
        raise DataValidationError(f"{path}: damaged hier_intent metadata (not a JSON object)")
    return df, meta


def posix_time_table(df: pd.DataFrame) -> pd.DataFrame:
    """A table whose ``t`` is timezone-aware, with ``t`` as float POSIX seconds and the epoch kept
    in ``attrs["t0_utc"]`` (:data:`T0_POSIX`); any other table is returned as it is (the same object).

    The readers (:func:`read_reports`, :func:`read_dataset`, :func:`read_any`) apply it, so every
    caller gets float seconds while :func:`hier_intent.context.utc_times` still has the absolute
    time. Timestamps without a time zone are left for :func:`validate_reports` to refuse.
    """
    if "t" not in df.columns or not pd.api.types.is_datetime64_any_dtype(df["t"]) or df["t"].dt.tz is None:
        return df
    out = df.copy()
    out["t"] = time_seconds(df["t"])
    out.attrs = {**df.attrs, "t0_utc": T0_POSIX}
    return out


def read_reports(path: PathArg, *, validate: bool = True, **validate_kwargs: Any) -> pd.DataFrame:
    """Read a reports parquet file; the airport name lands in ``df.attrs["airport"]``.

    A timezone-aware ``t`` (UTC timestamps) is read as float POSIX seconds with
    ``attrs["t0_utc"]`` (:func:`posix_time_table`).

    Parameters
    ----------
    path : path-like
    validate : bool
        Run :func:`validate_reports` (keyword arguments passed on); the report is in
        ``df.attrs["validation"]``.
    """
    df, meta = _read_parquet_with_meta(path)
    if meta.get("format", _REPORTS_FORMAT) != _REPORTS_FORMAT:
        raise DataValidationError(f"{path}: not a hier-intent reports file (format {meta.get('format')!r})")
    missing = [c for c in REPORT_COLUMNS if c not in df.columns]
    if missing:
        raise DataValidationError(f"{path}: reports file lacks columns {missing}")
    df.attrs.update({k: v for k, v in meta.items() if k not in ("format", "version")})
    df = posix_time_table(df)
    if validate:
        airport = meta.get("airport")
        kw = dict(validate_kwargs)
        if airport and "airport" not in kw and airport in airport_names():
            kw["airport"] = airport
        df, _ = validate_reports(df, **kw)
    return df


def write_dataset(directory: PathArg, reports: pd.DataFrame, truth: pd.DataFrame | None, meta: dict) -> Path:
    """Write a simulated data set: ``reports.parquet``, ``truth.parquet``, ``meta.json``.

    Every file is written atomically; to replace a whole data set (no stale file kept) write
    into :func:`hier_intent.outputs.atomic_directory`.

    Parameters
    ----------
    directory : path-like
        Created if needed.
    reports : DataFrame
        Reports table.
    truth : DataFrame or None
        Truth table (``hier_intent.simulator.trajectory.TRUTH_COLUMNS``); ``None`` writes none.
    meta : dict
        JSON-serialisable; must name the ``airport``.
    """
    d = Path(directory)
    airport = meta.get("airport") or reports.attrs.get("airport")
    if not airport:
        raise ValueError("write_dataset: meta must contain 'airport'")
    try:
        meta_text = dumps(meta, indent=2, sort_keys=True)
    except TypeError as exc:
        raise ValueError(f"write_dataset: meta is not JSON-serialisable ({exc})") from None
    d.mkdir(parents=True, exist_ok=True)
    write_reports(reports, d / "reports.parquet", airport=airport)
    if truth is not None:
        with atomic_path(d / "truth.parquet") as tmp:
            pq.write_table(_arrow_table(truth), tmp)
    write_text_atomic(d / "meta.json", meta_text + "\n")
    return d


def read_dataset(directory: PathArg, *, validate: bool = True,
                 **validate_kwargs: Any) -> tuple[pd.DataFrame, pd.DataFrame | None, dict]:
    """Read a directory written by :func:`write_dataset`.

    Returns
    -------
    reports : DataFrame
        Validated (``attrs["validation"]``) unless ``validate=False``.
    truth : DataFrame or None
        ``None`` when the directory has no ``truth.parquet``. In both, UTC timestamps are read as
        float POSIX seconds with ``attrs["t0_utc"]`` (:func:`posix_time_table`).
    meta : dict
    """
    d = Path(directory)
    if not (d / "reports.parquet").exists():
        raise FileNotFoundError(f"{d}: no reports.parquet (not a hier-intent data set)")
    try:
        meta = json.loads((d / "meta.json").read_text()) if (d / "meta.json").exists() else {}
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataValidationError(f"{d / 'meta.json'}: damaged data-set metadata ({exc})") from None
    if not isinstance(meta, dict):
        raise DataValidationError(f"{d / 'meta.json'}: damaged data-set metadata (not a JSON object)")
    reports = read_reports(d / "reports.parquet", validate=validate, **validate_kwargs)
    truth = None
    if (d / "truth.parquet").exists():
        try:
            truth = posix_time_table(pd.read_parquet(d / "truth.parquet"))
        except pa.ArrowException as exc:
            raise DataValidationError(f"{d / 'truth.parquet'}: not a readable parquet file ({exc})") from None
    if "airport" not in meta and "airport" in reports.attrs:
        meta["airport"] = reports.attrs["airport"]
    return reports, truth, meta


def read_any(path: PathArg, airport: str | None = None) -> tuple[pd.DataFrame, pd.DataFrame | None, str | None]:
    """Reports (and truth, if any) from a simulated directory, a reports parquet or a TrajAir directory.

    Parameters
    ----------
    path : str or Path
        A directory written by :func:`write_dataset`, a canonical reports ``.parquet`` file, or a
        TrajAir directory (files of 1-s ENU tracks, read by :func:`read_trajair`).
    airport : str, optional
        The airport's name; default: the one the data name (TrajAir: ``"KBTP"``).

    Returns
    -------
    reports : DataFrame
        The validated canonical reports table.
    truth : DataFrame or None
        Simulated truth (directories written by :func:`write_dataset` that have one).
    airport : str or None
        ``airport``, else the airport the data name, else None.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If ``path`` is none of the three forms.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such file or directory: {path}")
    if path.is_dir() and (path / "reports.parquet").exists():
        reports, truth, meta = read_dataset(path)
        return reports, truth, airport or meta.get("airport")
    if path.is_file() and path.suffix == ".parquet":
        reports = read_reports(path)
        return reports, None, airport or reports.attrs.get("airport")
    if path.is_dir():
        return read_trajair(path, airport=airport or "KBTP"), None, airport or "KBTP"
    raise ValueError(f"cannot read {path}: expected a simulated directory, a .parquet file or a TrajAir directory")


# --------------------------------------------------------------------------------------------
# OpenSky convention
# --------------------------------------------------------------------------------------------

#: The OpenSky / ``traffic`` convention (feet, knots, ft/min): required columns.
_OPENSKY_REQUIRED = ("icao24", "timestamp", "latitude", "longitude", "altitude", "groundspeed", "track")
#: OpenSky historical state vectors (``state_vectors_data4``, pyopensky ``Trino.history``; SI units).
_STATE_VECTOR_REQUIRED = ("time", "icao24", "lat", "lon", "velocity", "heading", "baroaltitude")
#: Units a reader may be told: ``"ft_kt"`` (ft, kt, ft/min) or ``"si"`` (m, m/s, m/s).
UNITS = ("ft_kt", "si")
#: Plausibility: reported ground speed / the speed implied by consecutive positions outside this
#: range means the speed column is not in the units given (m/s read as kt: 0.51; kt as m/s: 1.94).
SPEED_RATIO_RANGE = (0.7, 1.4)
#: Plausibility: a median airborne altitude this far below the field (ft) means the altitude
#: column is not in feet (metres read as feet are 3.3 times too low).
ALTITUDE_BELOW_FIELD_FT = 300.0


def _opensky_frame(source: Any) -> tuple[pd.DataFrame, str]:
    """The table of an OpenSky-like source and its column convention (``"opensky"`` / ``"state_vectors"``).

    ``traffic.core.Traffic`` / ``Flight`` objects are read through their ``.data`` table without
    importing ``traffic`` (any object of the ``traffic`` package that has one).
    """
    if type(source).__module__.split(".")[0] == "traffic" and isinstance(getattr(source, "data", None), pd.DataFrame):
        src = source.data
    elif isinstance(source, pd.DataFrame):
        src = source
    elif isinstance(source, (str, os.PathLike)):
        p = Path(source)
        if not p.exists():
            raise FileNotFoundError(f"no such file: {p}")
        src = pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)
    else:
        raise DataValidationError(f"read_opensky reads a DataFrame, a .parquet / .csv path or a traffic "
                                  f"Traffic / Flight, got {type(source).__name__}")
    if all(c in src.columns for c in _OPENSKY_REQUIRED):
        return src, "opensky"
    if all(c in src.columns for c in _STATE_VECTOR_REQUIRED):
        return src, "state_vectors"
    miss_os = [c for c in _OPENSKY_REQUIRED if c not in src.columns]
    miss_sv = [c for c in _STATE_VECTOR_REQUIRED if c not in src.columns]
    raise DataValidationError(f"OpenSky table lacks columns {miss_os} (traffic convention, required "
                              f"{list(_OPENSKY_REQUIRED)}) or {miss_sv} (state vectors, required "
                              f"{list(_STATE_VECTOR_REQUIRED)})")


def _posix_seconds(ts: pd.Series) -> np.ndarray:
    """Times as POSIX s: timezone-aware datetimes (pandas or Arrow), or numbers."""
    if isinstance(ts.dtype, pd.ArrowDtype):
        ts = pd.Series(ts.to_numpy(), index=ts.index) if not pd.api.types.is_datetime64_any_dtype(ts) \
            else ts.astype(f"datetime64[ns, {ts.dtype.pyarrow_dtype.tz or 'UTC'}]")
    if pd.api.types.is_datetime64_any_dtype(ts):
        return _time_seconds(ts)
    return pd.to_numeric(ts).to_numpy(float)


def _column(src: pd.DataFrame, name: str) -> np.ndarray:
    """A numeric column as float (missing values, Arrow nulls → NaN)."""
    return pd.to_numeric(src[name], errors="coerce").to_numpy(dtype=float, na_value=np.nan)


def check_units(t, east, north, alt_msl_m, speed_mps, airborne, airport: Airport, units: str,
                flag: str = "units") -> None:
    """Refuse columns that are not in the units a reader was told (:data:`SPEED_RATIO_RANGE`,
    :data:`ALTITUDE_BELOW_FIELD_FT`).

    Checks, on airborne reports of one aircraft after another (rows in any order; consecutive
    reports of one flight 0.5–30 s apart, moving > 10 m/s):

    * speed: the median of reported ground speed / the speed implied by the positions must lie
      in :data:`SPEED_RATIO_RANGE` (needs ≥ 5 such pairs);
    * altitude: the median altitude must not lie more than :data:`ALTITUDE_BELOW_FIELD_FT` below
      the field elevation.

    Parameters
    ----------
    t : (N,) s
    east, north : (N,) m (ENU about the airport), grouped by aircraft in time order
    alt_msl_m : (N,) m above mean sea level, as converted with ``units``
    speed_mps : (N,) m/s, as converted with ``units``
    airborne : (N,) bool
    airport : Airport
    units : str
        The units the conversion assumed (named in the message).
    flag : str
        The argument that sets the units (named in the message).

    Raises
    ------
    DataValidationError
    """
    other = "si" if units == "ft_kt" else "ft_kt"
    alt_ok = airborne & np.isfinite(alt_msl_m)
    if alt_ok.sum() >= 5:
        below = (airport.elevation_m - float(np.median(alt_msl_m[alt_ok]))) / FT
        if below > ALTITUDE_BELOW_FIELD_FT:
            raise DataValidationError(
                f"the altitudes read as {units} put the median airborne report {below:.0f} ft below the field "
                f"({airport.name}, {airport.elevation_m / FT:.0f} ft): the column looks like "
                f"{'metres' if units == 'ft_kt' else 'another unit'}; pass {flag}={other!r}")
    dt, d = np.diff(t), np.hypot(np.diff(east), np.diff(north))
    ok = (dt > 0.5) & (dt < 30.0) & airborne[1:] & airborne[:-1] & (d / np.where(dt > 0, dt, 1.0) > 10.0)
    ok &= np.isfinite(speed_mps[1:]) & np.isfinite(speed_mps[:-1])
    if ok.sum() >= 5:
        implied = d[ok] / dt[ok]
        ratio = float(np.median(0.5 * (speed_mps[1:][ok] + speed_mps[:-1][ok]) / implied))
        lo, hi = SPEED_RATIO_RANGE
        if not (lo <= ratio <= hi):
            looks = "m/s" if units == "ft_kt" and ratio < lo else "knots" if units == "si" and ratio > hi else \
                "another unit"
            raise DataValidationError(
                f"the ground speeds read as {units} are {ratio:.2f}× the speed implied by the positions: the "
                f"column looks like {looks}; pass {flag}={other!r}")


def reports_from_geodetic(flight_id, t, lat, lon, alt_msl_m, speed_mps, track_rad, airport: Airport,
                          extra: dict | None = None) -> pd.DataFrame:
    """A canonical reports table from geodetic reports (SI): ENU through ``airport.frame``, altitude
    above the field, velocity from ground speed and track (NaN where either is missing).

    Parameters
    ----------
    flight_id : (N,) str (None → NaN id, dropped by validation)
    t : (N,) s
    lat, lon : (N,) deg
    alt_msl_m : (N,) m above mean sea level (barometric)
    speed_mps : (N,) m/s ground speed
    track_rad : (N,) rad clockwise from true north
    airport : Airport
    extra : dict of str → (N,), optional
        Columns kept as they are.
    """
    out = pd.DataFrame(geodetic_report_columns(flight_id, t, lat, lon, alt_msl_m, speed_mps, track_rad, airport))
    for k, v in (extra or {}).items():
        out[k] = v
    return out


def geodetic_report_columns(flight_id, t, lat, lon, alt_msl_m, speed_mps, track_rad,
                            airport: Airport) -> dict[str, np.ndarray]:
    """The columns of :func:`reports_from_geodetic` as arrays (no DataFrame: the live path)."""
    e, n, _ = airport.frame.to_enu(np.asarray(lat, float), np.asarray(lon, float))
    ve, vn = velocity_from_heading(np.asarray(speed_mps, float), np.asarray(track_rad, float))
    return {"flight_id": np.asarray(flight_id, dtype=object), "t": np.asarray(t, float), "east_m": e, "north_m": n,
            "alt_m": np.asarray(alt_msl_m, float) - airport.elevation_m, "v_east_mps": ve, "v_north_mps": vn}


def _opensky_si(src: pd.DataFrame, convention: str, units: str, altitude: str) -> dict:
    """(t, lat, lon, alt MSL m, ground speed m/s, track rad, vertical rate m/s) of an OpenSky-like table."""
    names = (("timestamp", "latitude", "longitude", "altitude", "groundspeed", "track", "vertical_rate", "geoaltitude")
             if convention == "opensky" else
             ("time", "lat", "lon", "baroaltitude", "velocity", "heading", "vertrate", "geoaltitude"))
    ts, la, lo, alt, gs, trk, vr, geo = names
    if altitude == "geo":
        if geo not in src.columns:
            raise DataValidationError(f"altitude='geo' needs the column {geo!r}")
        alt = geo
    ft_kt = units == "ft_kt"
    vr_v = _column(src, vr) if vr in src.columns else None
    return {"t": _posix_seconds(src[ts]), "lat": _column(src, la), "lon": _column(src, lo),
            "alt": ft_to_m(_column(src, alt)) if ft_kt else _column(src, alt),
            "speed": kt_to_mps(_column(src, gs)) if ft_kt else _column(src, gs),
            "track": deg_to_rad(_column(src, trk)),
            "v_up": None if vr_v is None else (fpm_to_mps(vr_v) if ft_kt else vr_v)}


def read_opensky(path_or_df: Any, airport: Airport | str, *, units: str | None = None,
                 altitude: str = "baro", check: bool = True, validate: bool = True,
                 **validate_kwargs: Any) -> pd.DataFrame:
    """OpenSky state vectors, pyopensky frames, ``traffic`` objects or tables in their convention →
    canonical reports table.

    Two column conventions are recognised by name:

    * the OpenSky / ``traffic`` convention (``icao24``, ``timestamp`` (POSIX s or
      timezone-aware datetimes), ``latitude``, ``longitude`` (deg), ``altitude`` (barometric),
      ``groundspeed``, ``track`` (deg true), optional ``vertical_rate``, ``geoaltitude``,
      ``callsign``, ``onground``) in feet, knots and ft/min by default — what
      ``traffic.core.Traffic`` and ``Flight`` hold (their ``.data``; ``traffic`` is optional and
      not imported here);
    * OpenSky historical state vectors (``state_vectors_data4``, also what pyopensky's
      ``Trino.history`` returns: ``time``, ``icao24``, ``lat``, ``lon``, ``velocity`` m/s,
      ``heading`` deg, ``vertrate`` m/s, ``baroaltitude`` / ``geoaltitude`` m, ``onground``,
      optional ``lastposupdate``) in SI units by default. Rows whose position is older than
      the state's time by more than 5 s (``time − lastposupdate``: OpenSky repeats the last
      position every second) are dropped and counted in ``attrs["stale_positions"]``.

    Times: ``t`` is float POSIX seconds (what inference uses); the absolute epoch is kept as
    ``attrs["t0_utc"]`` = :data:`T0_POSIX` (the UTC instant of t = 0), which
    :func:`hier_intent.context.utc_times` reads and :func:`write_reports` stores.

    Positions go through ``airport.frame`` (WGS-84 → ENU), altitude to metres above the field,
    velocity from ground speed and track; ``vertical_rate`` is kept as ``v_up_mps``. ``flight_id``
    is the lower-case ``icao24`` address; :func:`validate_reports` splits it into flights at gaps.

    Parameters
    ----------
    path_or_df : DataFrame, path-like (.parquet, .csv), or traffic ``Traffic`` / ``Flight``
    airport : Airport or str
    units : {"ft_kt", "si"}, optional
        The units of the altitude, speed and vertical-rate columns; default by convention
        (``"ft_kt"`` for the OpenSky / traffic names, ``"si"`` for state vectors).
    altitude : {"baro", "geo"}
        Barometric (default; ``altitude`` / ``baroaltitude``) or geometric (``geoaltitude``).
    check : bool
        Refuse columns that look like other units (:func:`check_units`; the message names
        ``units=``).
    validate : bool
        Run :func:`validate_reports` (keyword arguments passed on).

    Raises
    ------
    DataValidationError
        Missing columns, an unknown ``units`` or ``altitude``, or columns that fail the units check.
    """
    ap = load_airport(airport) if isinstance(airport, str) else airport
    src, convention = _opensky_frame(path_or_df)
    units = units or ("ft_kt" if convention == "opensky" else "si")
    if units not in UNITS:
        raise DataValidationError(f"units must be one of {UNITS}, got {units!r}")
    if altitude not in ("baro", "geo"):
        raise DataValidationError(f"altitude must be 'baro' or 'geo', got {altitude!r}")
    n_stale = 0
    if convention == "state_vectors" and "lastposupdate" in src.columns:
        age = _posix_seconds(src["time"]) - _column(src, "lastposupdate")
        stale = age > 5.0
        n_stale = int(stale.sum())
        src = src.loc[~stale]
    v = _opensky_si(src, convention, units, altitude)
    icao = src["icao24"].astype(str).str.strip().str.lower().to_numpy(object)
    icao[src["icao24"].isna().to_numpy()] = None
    extra = {} if v["v_up"] is None else {"v_up_mps": v["v_up"]}
    for c in ("callsign", "onground"):
        if c in src.columns:
            extra[c] = src[c].to_numpy()
    out = reports_from_geodetic(icao, v["t"], v["lat"], v["lon"], v["alt"], v["speed"], v["track"], ap, extra)
    if check:
        _check_table_units(out, v["speed"], ap, units)
    out.attrs.update({"airport": ap.name, "source": "opensky" if convention == "opensky" else "opensky_state_vectors",
                      "units": units, "stale_positions": n_stale, "t0_utc": T0_POSIX})
    if validate:
        kw = {"airport": ap, **validate_kwargs}
        out, _ = validate_reports(out, **kw)
    return out


def _check_table_units(out: pd.DataFrame, speed: np.ndarray, ap: Airport, units: str) -> None:
    """:func:`check_units` on a reports table (rows grouped by aircraft, then time)."""
    order = np.lexsort((out["t"].to_numpy(float), pd.factorize(out["flight_id"])[0]))
    ground = out["onground"].fillna(False).to_numpy(bool) if "onground" in out.columns else np.zeros(len(out), bool)
    fid = out["flight_id"].to_numpy(object)[order]
    airborne = ~ground[order]
    same = np.r_[False, fid[1:] == fid[:-1]]
    airborne = airborne & (same | np.r_[same[1:], False])  # a row with a neighbour of its flight
    check_units(out["t"].to_numpy(float)[order], out["east_m"].to_numpy(float)[order],
                out["north_m"].to_numpy(float)[order], out["alt_m"].to_numpy(float)[order] + ap.elevation_m,
                speed[order], airborne, ap, units)


# --------------------------------------------------------------------------------------------
# TrajAir
# --------------------------------------------------------------------------------------------

_TRAJAIR_COLS = ("frame", "id", "x", "y", "z", "wind_x", "wind_y")
_TRAJAIR_NAME = re.compile(r"^(\d+)_")


def _runway_axes(ap: Airport):
    """Origin (08 threshold) and unit vectors of TrajAir's runway axes in ENU."""
    e08, e26 = ap.runway_end("08"), ap.runway_end("26")
    u = (e26.threshold - e08.threshold) / np.linalg.norm(e26.threshold - e08.threshold)
    left = np.array([-u[1], u[0]])  # +90° (counter-clockwise seen from above) of +x
    return e08.threshold, u, left


def trajair_day_index(scene: np.ndarray, frame: np.ndarray) -> dict[int, int]:
    """Recording day of each TrajAir scene (scenes are numbered in time order; the frame
    counter restarts each day, so a scene that starts before the previous one ended opens a
    new day).

    Returns
    -------
    dict scene → day index (0, 1, …)
    """
    s = pd.DataFrame({"scene": scene, "frame": frame}).groupby("scene")["frame"].agg(["min", "max"])
    day = np.r_[0, np.cumsum(s["min"].to_numpy()[1:] < s["max"].to_numpy()[:-1])]
    return dict(zip(s.index.to_numpy().tolist(), day.tolist()))


def _field_pressure_altitude(raw: pd.DataFrame, ap: Airport, window_s: float = 3600.0,
                             min_aircraft: int = 3) -> np.ndarray:
    """Pressure altitude (m) of the field at each TrajAir row, from aircraft on the ground.

    Ground samples: reported altitude > 0, within 500 m of the runway's rectangle
    (x in [−0.5, L + 0.5] km, |y| < 0.5 km), speed < 10 m/s and altitude spread ≤ 10 m over a
    centred 31-s window (standing or taxiing aircraft). Each (scene, aircraft) with ≥ 30 such
    samples gives one observation (its median, at its mean frame): single transponders read
    ±100 ft apart, so observations, not samples, are pooled. A scene's value is the median of
    the day's observations within ``window_s`` of the scene's mid-frame when there are at least
    ``min_aircraft`` of them, else the median of all the day's observations, else the field
    elevation (no ground reference).
    """
    g = raw.groupby("key", sort=False)
    dt = g["frame"].diff().to_numpy()
    step = np.hypot(g["x"].diff().to_numpy(), g["y"].diff().to_numpy()) * 1000.0
    key = raw["key"].to_numpy()
    sp = pd.Series(np.where(dt == 1.0, step, np.inf), index=raw.index)
    z = raw["z"].where(raw["z"] > 0)
    roll = dict(window=31, center=True, min_periods=31)
    sp_max = sp.groupby(key, sort=False).transform(lambda s: s.rolling(**roll).max()).to_numpy()
    z_hi = z.groupby(key, sort=False).transform(lambda s: s.rolling(**roll).max()).to_numpy()
    z_lo = z.groupby(key, sort=False).transform(lambda s: s.rolling(**roll).min()).to_numpy()
    length = np.linalg.norm(ap.runway_end("26").threshold - ap.runway_end("08").threshold) / 1000.0
    near = (raw["x"].between(-0.5, length + 0.5) & (raw["y"].abs() < 0.5)).to_numpy()
    ground = near & (sp_max < 10.0) & (z_hi - z_lo <= 10.0) & (raw["z"].to_numpy() > 0)
    obs = (raw.loc[ground].assign(zm=raw.loc[ground, "z"] * 1000.0)
           .groupby(["scene", "icao24"]).agg(day=("day", "first"), frame=("frame", "mean"),
                                              z=("zm", "median"), n=("zm", "size")))
    obs = obs[obs["n"] >= 30].reset_index()
    scenes = raw.groupby("scene").agg(day=("day", "first"), lo=("frame", "min"), hi=("frame", "max"))
    value = {}
    for sc, r in scenes.iterrows():  # one small lookup per scene (a few hundred)
        o = obs[obs["day"] == r["day"]]
        near_t = o[np.abs(o["frame"] - 0.5 * (r["lo"] + r["hi"])) <= window_s]
        if len(near_t) >= min_aircraft:
            value[sc] = float(near_t["z"].median())
        elif len(o):
            value[sc] = float(o["z"].median())
        else:
            value[sc] = ap.elevation_m
    return raw["scene"].map(value).to_numpy(float)


def _trajair_files(d: Path, splits: Sequence[str]) -> list[tuple[str, Path]]:
    """(split, file) of every ``*.txt`` under the ``splits`` sub-directories present, else directly in ``d``."""
    files: list[tuple[str, Path]] = []
    sub = [s for s in splits if (d / s).is_dir()]
    if sub:
        for s in sub:
            files += [(s, f) for f in sorted((d / s).glob("*.txt"))]
    else:
        files = [("", f) for f in sorted(d.glob("*.txt"))]
    if not files:
        raise DataValidationError(f"{d}: no TrajAir *.txt files (looked in {list(splits)} and the directory)")
    return files


def _trajair_bad_line(used: list[Path], texts: list[str], d: Path) -> str:
    """``FILE:LINE: reason`` of the first TrajAir line that is not seven finite numbers (the slow
    path, run only when the fast parse of all files failed; ``texts`` the stripped contents of
    the files ``used``)."""
    for f, txt in zip(used, texts):
        for i, line in enumerate(txt.split("\n"), start=1):
            fields = line.split()
            if len(fields) != len(_TRAJAIR_COLS):
                return (f"{f}:{i}: {len(fields)} columns, expected {len(_TRAJAIR_COLS)} "
                        f"({' '.join(_TRAJAIR_COLS)}): {line.strip()[:60]!r}")
            for name, v in zip(_TRAJAIR_COLS, fields):
                try:
                    ok = np.isfinite(float(v))
                except ValueError:
                    ok = False
                if not ok:
                    kind = "a header line" if i == 1 and not any(c.isdigit() for c in line) else f"column {name}"
                    return f"{f}:{i}: not a number in {kind}: {v[:30]!r} (TrajAir rows are {' '.join(_TRAJAIR_COLS)})"
    return f"{d}: could not parse the TrajAir rows"


def _trajair_rows(d: Path, files: list[tuple[str, Path]]) -> pd.DataFrame:
    """The rows of all files (columns ``_TRAJAIR_COLS``) with their ``scene`` (from the file name) and ``split``."""
    texts, nlines, scenes, split_of, used = [], [], [], [], []
    for s, f in files:
        m = _TRAJAIR_NAME.match(f.name)
        if not m:
            raise DataValidationError(f"{f}: TrajAir file names start with the scene number (SCENE_AGENT_...)")
        try:
            txt = f.read_text().strip()
        except UnicodeDecodeError as exc:
            raise DataValidationError(f"{f}: not a TrajAir text file (byte {exc.start} is not UTF-8)") from None
        if not txt:
            continue
        texts.append(txt)
        used.append(f)
        nlines.append(txt.count("\n") + 1)
        scenes.append(int(m.group(1)))
        split_of.append(s)
    if not texts:
        raise DataValidationError(f"{d}: every TrajAir file is empty")
    try:
        raw = pd.read_csv(StringIO("\n".join(texts)), sep=r"\s+", header=None, engine="c")
    except (ValueError, pd.errors.ParserError):
        raw = None
    numeric = raw is not None and all(pd.api.types.is_numeric_dtype(raw[c]) and not pd.api.types.is_bool_dtype(raw[c])
                                      for c in raw.columns)
    if (not numeric or raw.shape[1] != len(_TRAJAIR_COLS) or len(raw) != sum(nlines)
            or raw.isna().to_numpy().any()):
        raise DataValidationError(_trajair_bad_line(used, texts, d))
    raw.columns = list(_TRAJAIR_COLS)
    raw["scene"] = np.repeat(scenes, nlines)
    raw["split"] = np.repeat(np.array(split_of, dtype=object), nlines)
    return raw


def _trajair_keys(raw: pd.DataFrame, d: Path) -> pd.DataFrame:
    """Add ``day``, ``icao24`` (hex) and the track ``key`` "<scene>-<icao24>"; sort by scene, aircraft, frame."""
    day = trajair_day_index(raw["scene"].to_numpy(), raw["frame"].to_numpy())
    raw["day"] = raw["scene"].map(day)
    icao = raw["id"].to_numpy()
    if not np.all(np.isfinite(icao)) or np.any(icao != np.round(icao)) or np.any(icao < 0):
        raise DataValidationError(f"{d}: TrajAir id column must hold integer ICAO addresses")
    raw["icao24"] = [f"{int(v):06x}" for v in icao]
    raw["key"] = raw["scene"].astype(str) + "-" + raw["icao24"]
    return raw.sort_values(["scene", "icao24", "frame"], kind="stable").reset_index(drop=True)


def _trajair_reports(raw: pd.DataFrame, ap: Airport, altitude_datum: str) -> pd.DataFrame:
    """The canonical reports of sorted TrajAir rows: runway axes → ENU (rotation + translation of the
    08 threshold), altitude above the field (``altitude_datum``), no velocity; wind rotated too."""
    o, u, left = _runway_axes(ap)
    x, y = raw["x"].to_numpy(float) * 1000.0, raw["y"].to_numpy(float) * 1000.0
    east, north = o[0] + x * u[0] + y * left[0], o[1] + x * u[1] + y * left[1]
    wx, wy = raw["wind_x"].to_numpy(float), raw["wind_y"].to_numpy(float)
    z = raw["z"].to_numpy(float) * 1000.0
    z = np.where(z == 0.0, np.nan, z)  # surface reports carry altitude 0: "no altitude"
    if altitude_datum == "ground":
        field = _field_pressure_altitude(raw, ap)
    else:
        field = np.full(len(raw), ap.elevation_m)
    return pd.DataFrame({
        "flight_id": raw["key"].to_numpy(object),
        "t": raw["frame"].to_numpy(float),
        "east_m": east, "north_m": north, "alt_m": z - field,
        "v_east_mps": np.full(len(raw), np.nan), "v_north_mps": np.full(len(raw), np.nan),
        "wind_east_mps": wx * u[0] + wy * left[0], "wind_north_mps": wx * u[1] + wy * left[1],
        "pressure_alt_m": z, "field_pressure_alt_m": field,
        "scene": raw["scene"].to_numpy(), "icao24": raw["icao24"].to_numpy(object),
        "split": raw["split"].to_numpy(object),
    })


def read_trajair(directory: PathArg, airport: str | Airport = "KBTP", *, splits: Sequence[str] = ("train", "test"),
                 altitude_datum: str = "ground", validate: bool = True,
                 **validate_kwargs: Any) -> pd.DataFrame:
    """Read a TrajAir directory (e.g. ``7days1``) into the canonical reports table.

    TrajAir rows are ``frame id x y z wind_x wind_y`` (see ``docs/data.md``): x km along the
    runway from the 08 threshold toward the 26 threshold, y km to the left of +x, z km the
    reported barometric (pressure, 29.92 inHg) altitude, wind (m/s, the direction the air moves
    toward) in the same runway axes. Positions and wind are rotated to ENU about the airport
    reference point; velocities are NaN (TrajAir has none).

    Tracks: rows of one aircraft (ICAO address) within one scene (the scene number starts the
    file name; TrajAir starts a new scene when no aircraft is seen for > 1 s, and the frame
    counter restarts every day, so the same frames recur across scenes) are joined in frame
    order — consecutive 240-s segment files of an aircraft are contiguous. Flight ids are
    ``"<scene>-<icao24 hex>"``; :func:`validate_reports` then splits a track where frames stop
    for more than ``max_gap_s``.

    Altitude: ``z = 0`` means "no altitude" (surface reports) and becomes NaN (the rows are then
    dropped and recorded by validation). With ``altitude_datum="ground"`` (default) the height
    above the field is z minus the pressure altitude of the field for that scene, measured from
    aircraft standing or taxiing on the field (:func:`_field_pressure_altitude`; the
    scene's day when the scene has too few ground samples, else the field elevation). With
    ``"pressure"`` it is z minus the field elevation (uncorrected for QNH). The raw value is kept
    as ``pressure_alt_m`` and the subtracted field value as ``field_pressure_alt_m``.

    Parameters
    ----------
    directory : path-like
        A TrajAir split directory holding ``train/`` and/or ``test/`` with ``*.txt`` files, or a
        directory of ``*.txt`` files.
    airport : str or Airport
        Must have runway ends ``08`` and ``26`` (KBTP).
    splits : tuple of str
        Sub-directories to read when present; each row records its ``split``.
    altitude_datum : {"ground", "pressure"}
    validate : bool
        Run :func:`validate_reports` (keyword arguments passed on; default
        ``alt_min_m`` −60 m for the ground datum).

    Returns
    -------
    DataFrame
        Reports with extras ``wind_east_mps``, ``wind_north_mps``, ``pressure_alt_m``,
        ``field_pressure_alt_m``, ``scene``, ``icao24``, ``split``; ``attrs`` hold ``airport``,
        ``source`` and ``validation``. ``t`` is the frame counter in seconds, which restarts
        every recording day: TrajAir has no absolute time (no date, no clock time), so the
        time-of-day, day-of-week and season context (:mod:`hier_intent.context`) is not
        available for it; wind and runway are.
    """
    if altitude_datum not in ("ground", "pressure"):
        raise ValueError(f"altitude_datum must be 'ground' or 'pressure', got {altitude_datum!r}")
    ap = load_airport(airport) if isinstance(airport, str) else airport
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"no such TrajAir directory: {d}")
    raw = _trajair_keys(_trajair_rows(d, _trajair_files(d, splits)), d)
    out = _trajair_reports(raw, ap, altitude_datum)
    out.attrs.update({"airport": ap.name, "source": "trajair", "altitude_datum": altitude_datum})
    if validate:
        kw = {"airport": ap, **validate_kwargs}
        if altitude_datum == "ground":
            kw.setdefault("alt_min_m", -60.0)
        out, _ = validate_reports(out, **kw)
    return out
