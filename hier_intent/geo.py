"""Predictions people can map: latitude, longitude, altitude (ft MSL) and UTC time beside ENU.

The library predicts in the airport's ENU frame (m, altitude above the field; docs/interfaces.md
"Data"). This module turns the rows of
:func:`hier_intent.inference.tracker.predict_reports` (or of one tracker update,
:func:`hier_intent.inference.tracker.prediction_rows`) into

* columns ``lat``, ``lon`` (deg, WGS-84), ``alt_ft`` (ft above mean sea level: the height above
  the field plus the field elevation) and ``time_utc`` (ISO 8601) beside ``east_m``,
  ``north_m``, ``alt_m`` (:func:`add_geo_columns`);
* one record per (aircraft, report time) — the JSON object that ``hier-intent watch`` writes per
  line (docs/live.md): ``icao24``, ``time``, ``lat``, ``lon``, ``alt_ft``, ``behavior``,
  ``p_complying``, ``goal``, ``paths`` (each ``probability`` and ``points`` of ``lookahead_s``,
  ``lat``, ``lon``, ``alt_ft``) (:func:`prediction_records`);
* JSON lines and GeoJSON files of those records (:func:`write_jsonl`, :func:`write_geojson`).

Every conversion goes through :mod:`hier_intent.units` (``airport.frame``: WGS-84 ↔ ENU by
pymap3d, feet, UTC time). Times ``t`` are read as POSIX seconds (a table with timezone-aware
timestamps is converted first); data on another clock (TrajAir frame numbers) gets times near
1970.

``p_complying``: the thesis's behavior classifier (alg. 3, docs/thesis.md §6) is a test of
Q1(ŝ(1)) against p_thresh, not a posterior, so ``p_complying`` is its decision as 1.0 / 0.0; the
record also gives the statistic (``q1_best``) and the threshold (``p_thresh``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Union

import numpy as np
import pandas as pd

from .airports import Airport, load_airport
from .jsonio import dumps, write_text_atomic
from .units import ft_to_m, m_to_ft, time_seconds, utc_iso

try:  # the fast JSON writer of watch's lines (optional: the ``live`` extra)
    import orjson as _orjson
except ImportError:  # pragma: no cover - the standard library then
    _orjson = None

__all__ = ["geodetic_points", "add_geo_columns", "prediction_records", "record_line", "write_jsonl",
           "write_geojson", "geojson_collection"]

PathArg = Union[str, "os.PathLike[str]"]

#: Columns of a prediction table that :func:`prediction_records` reads.
RECORD_COLUMNS = ("flight_id", "t", "path", "lookahead_s", "east_m", "north_m", "alt_m", "path_probability",
                  "behavior", "p_thresh", "q1_best", "path_states", "path_continuation", "source")


def _airport(airport: Airport | str) -> Airport:
    return load_airport(airport) if isinstance(airport, str) else airport


def geodetic_points(airport: Airport | str, east, north, alt_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ENU positions about the airport → (lat deg, lon deg, altitude ft MSL).

    Parameters
    ----------
    airport : Airport or str
    east, north : (N,) m
    alt_m : (N,) m above the field

    Returns
    -------
    lat, lon : (N,) deg (WGS-84)
    alt_ft : (N,) ft above mean sea level (``alt_m`` + field elevation)
    """
    ap = _airport(airport)
    lat, lon, _ = ap.frame.to_geodetic(np.asarray(east, float), np.asarray(north, float))
    return lat, lon, m_to_ft(np.asarray(alt_m, float) + ap.elevation_m)


def add_geo_columns(predictions: pd.DataFrame, airport: Airport | str) -> pd.DataFrame:
    """A copy of a prediction (or reports) table with ``lat``, ``lon``, ``alt_ft`` and ``time_utc``.

    Parameters
    ----------
    predictions : DataFrame
        Columns ``t`` (POSIX s or UTC timestamps), ``east_m``, ``north_m``, ``alt_m``.
    airport : Airport or str

    Returns
    -------
    DataFrame
    """
    out = predictions.copy()
    lat, lon, alt_ft = geodetic_points(airport, out["east_m"], out["north_m"], out["alt_m"])
    out["lat"], out["lon"], out["alt_ft"] = lat, lon, alt_ft
    out["time_utc"] = utc_iso(time_seconds(out["t"])) if len(out) else []
    return out


def _goal_of(states: str, continuation: str, goal_names: frozenset) -> str | None:
    """The goal state a path ends in (its last state, searched or continued), else None."""
    last = (continuation or states or "").rsplit(">", 1)[-1]
    return last if last in goal_names else None


def _float(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def _group_bounds(fid: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row order grouping (flight, t), stable in path then look-ahead order, and the group starts."""
    order = np.lexsort((np.arange(len(t)), t, pd.factorize(fid)[0]))
    f, tt = fid[order], t[order]
    start = np.r_[True, (f[1:] != f[:-1]) | (tt[1:] != tt[:-1])] if len(order) else np.zeros(0, bool)
    return order, np.flatnonzero(start)


def prediction_records(rows: Mapping[str, Any] | pd.DataFrame, airport: Airport | str, *,
                       goal_names: Iterable[str] = (), positions: Mapping | None = None,
                       enu_points: bool = False) -> list[dict]:
    """One record per (aircraft, report time) of prediction rows (the ``watch`` JSON object).

    Parameters
    ----------
    rows : DataFrame or dict of arrays
        :func:`~hier_intent.inference.tracker.predict_reports` rows (columns
        :data:`RECORD_COLUMNS`), or the columns of one update
        (:func:`~hier_intent.inference.tracker.prediction_rows`). ``t`` in POSIX s. Within one
        (aircraft, time) the rows come path by path, each path's in look-ahead order (as both
        functions write them).
    airport : Airport or str
    goal_names : iterable of str
        The model's goal-state names: ``goal`` is the goal state the most probable path ends in.
    positions : mapping, optional
        ``{(flight_id, t): (east_m, north_m, alt_m)}``, the reported position the record's
        ``lat``, ``lon``, ``alt_ft`` give; without it (or a missing key) they are the prediction
        at the shortest look-ahead of the most probable path.
    enu_points : bool
        Give every point ``east_m``, ``north_m``, ``alt_m`` too (the record always has them for
        its position).

    Returns
    -------
    list of dict
        Keys ``icao24`` (the flight id up to a ``#``: the address), ``flight_id``, ``time``
        (UTC ISO 8601), ``t`` (POSIX s), ``lat``, ``lon``, ``alt_ft``, ``east_m``, ``north_m``,
        ``alt_m``, ``behavior`` (``"complying"`` / ``"non-complying"``), ``p_complying``
        (1.0 / 0.0, module docstring), ``q1_best``, ``p_thresh``, ``goal`` (str or None),
        ``source`` (``"intent"`` / ``"mode_only"``) and ``paths``: list (most probable first) of
        ``{"probability": p, "points": [{"lookahead_s", "lat", "lon", "alt_ft"}, …]}``
        (with ``enu_points`` also ``east_m``, ``north_m``, ``alt_m``).
    """
    col = {c: np.asarray(rows[c]) for c in RECORD_COLUMNS}
    if not len(col["t"]):
        return []
    t = col["t"].astype(float)
    order, starts = _group_bounds(col["flight_id"].astype(object), t)
    heads = order[starts]
    here = _reported(positions, col["flight_id"][heads].tolist(), t[heads].tolist())
    have = [i for i, p in enumerate(here) if p is not None]
    e = np.concatenate([col["east_m"][order], [here[i][0] for i in have]])
    n = np.concatenate([col["north_m"][order], [here[i][1] for i in have]])
    a = np.concatenate([col["alt_m"][order], [here[i][2] for i in have]])
    lat, lon, alt_ft = geodetic_points(airport, e, n, a)
    K = len(order)
    la = col["lookahead_s"][order]
    pts = _point_dicts(la, lat[:K], lon[:K], alt_ft[:K], e[:K], n[:K], a[:K], enu_points)
    reported = _point_dicts(la[:0], lat[K:], lon[K:], alt_ft[K:], e[K:], n[K:], a[K:], True)
    for k, i in enumerate(have):
        here[i] = reported[k]
    times = utc_iso(t[heads])
    bounds = np.r_[starts, K]
    goals = frozenset(goal_names)
    path_sorted = col["path"][order]
    return [_record(col, order, bounds[g], bounds[g + 1], path_sorted, pts, times[g], here[g], goals)
            for g in range(len(starts))]


def _reported(positions: Mapping | None, fids: list, ts: list) -> list:
    """The reported (east, north, alt) of each group (None where unknown)."""
    if positions is None:
        return [None] * len(fids)
    return [positions.get((f, t)) for f, t in zip(fids, ts)]


def _point_dicts(la, lat, lon, alt_ft, e, n, a, enu: bool) -> list[dict]:
    """Point dicts (plain floats; NaN altitude → None), one per row (with ENU: also the rows
    of ``e, n, a`` beyond ``la``, look-ahead 0)."""
    fin = lambda v: [x if x == x else None for x in v.tolist()]  # noqa: E731
    la_l = np.concatenate([la, np.zeros(len(lat) - len(la))]).tolist()
    if not enu:
        return [{"lookahead_s": q, "lat": y, "lon": x, "alt_ft": z}
                for q, y, x, z in zip(la_l, lat.tolist(), lon.tolist(), fin(alt_ft))]
    return [{"lookahead_s": q, "lat": y, "lon": x, "alt_ft": z, "east_m": ee, "north_m": nn, "alt_m": aa}
            for q, y, x, z, ee, nn, aa in zip(la_l, lat.tolist(), lon.tolist(), fin(alt_ft), e.tolist(),
                                              n.tolist(), fin(a))]


def _first_point(col: dict, row: int, pt: dict) -> dict:
    """The first point of the most probable path, with its ENU position."""
    return {**pt, "east_m": float(col["east_m"][row]), "north_m": float(col["north_m"][row]),
            "alt_m": _float(col["alt_m"][row])}


def _record(col: dict, order: np.ndarray, lo: int, hi: int, path_sorted: np.ndarray, pts: list, time: str,
            here: dict | None, goals: frozenset) -> dict:
    """The record of one (aircraft, time): sorted rows lo:hi, path by path in look-ahead order."""
    pid = path_sorted[lo:hi]
    cut = np.flatnonzero(np.r_[True, pid[1:] != pid[:-1]]) + lo
    ends = np.r_[cut[1:], hi]
    prob = col["path_probability"]
    paths = [{"probability": float(prob[order[c]]), "points": pts[c:d]} for c, d in zip(cut.tolist(), ends.tolist())]
    first = order[lo]
    if here is None:
        here = _first_point(col, order[lo], pts[lo])
    fid = str(col["flight_id"][first])
    complying = col["behavior"][first] == "complying"
    return {"icao24": fid.split("#", 1)[0], "flight_id": fid, "time": time, "t": float(col["t"][first]),
            "lat": here["lat"], "lon": here["lon"], "alt_ft": here["alt_ft"],
            "east_m": here["east_m"], "north_m": here["north_m"], "alt_m": here["alt_m"],
            "behavior": str(col["behavior"][first]), "p_complying": 1.0 if complying else 0.0,
            "q1_best": _float(col["q1_best"][first]), "p_thresh": _float(col["p_thresh"][first]),
            "goal": _goal_of(str(col["path_states"][first]), str(col["path_continuation"][first]), goals),
            "source": str(col["source"][first]), "paths": paths}


def record_line(record: Mapping) -> str:
    """One record (plain types, as :func:`prediction_records` builds them) as one line of strict
    JSON, without the newline (the records carry None for a missing number). Written by orjson
    when it is installed (the ``live`` extra; about 13× faster, the same JSON values, e.g.
    ``1e-6`` for ``1e-06``), else by the standard library (``ValueError`` on a NaN, which orjson
    writes as null)."""
    if _orjson is not None:
        return _orjson.dumps(record, option=_orjson.OPT_SERIALIZE_NUMPY).decode()
    return json.dumps(record, allow_nan=False, separators=(",", ":"))


def write_jsonl(records: Sequence[Mapping], path: PathArg) -> None:
    """Write records as JSON lines, atomically (:func:`hier_intent.jsonio.write_text_atomic`)."""
    write_text_atomic(path, "".join(record_line(r) + "\n" for r in records))


def _msl_m(alt_ft: float | None) -> float | None:
    return None if alt_ft is None else float(ft_to_m(alt_ft))


def geojson_collection(records: Sequence[Mapping]) -> dict:
    """A GeoJSON FeatureCollection of records: per record a ``Point`` (the aircraft, its
    properties the record without ``paths``) and one ``LineString`` per path (properties
    ``icao24``, ``time``, ``path``, ``probability``, ``lookahead_s``). Coordinates are
    ``[lon, lat, alt_m MSL]`` (RFC 7946 order; elevation in metres)."""
    feats = []
    for r in records:
        props = {k: v for k, v in r.items() if k != "paths"}
        z = _msl_m(r["alt_ft"])
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [r["lon"], r["lat"], z]},
                      "properties": props})
        for k, p in enumerate(r["paths"]):
            coords = [[q["lon"], q["lat"], _msl_m(q["alt_ft"])] for q in p["points"]]
            feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
                          "properties": {"icao24": r["icao24"], "time": r["time"], "path": k,
                                         "probability": p["probability"],
                                         "lookahead_s": [q["lookahead_s"] for q in p["points"]]}})
    return {"type": "FeatureCollection", "features": feats}


def write_geojson(records: Sequence[Mapping], path: PathArg) -> None:
    """Write :func:`geojson_collection` of records, atomically."""
    write_text_atomic(path, dumps(geojson_collection(records)) + "\n")
