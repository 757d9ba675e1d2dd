"""TrajAir data at Butler (KBTP): reading a split, the measurement noise, the runway in use and the
derived operation labels (``docs/trajair.md``).

* :func:`read_split` — the reports of ``DIR/train`` or ``DIR/test`` (:func:`hier_intent.io.read_trajair`);
* :func:`noise_by_axis` — σ per axis from second differences of the 1-s positions;
* :func:`runway_in_use` (take-off / landing rolls), :func:`runway_state_from_wind`,
  :func:`runway_from_wind` (into the day's first non-calm wind, kept up to a 5-kt tailwind),
  :func:`runway_wind_accuracy`, :func:`runway_configuration`;
* :func:`track_labels` — pattern / arrival / departure / transit / ground per flight.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from hier_intent.context import CALM_WIND_MPS, TAILWIND_LIMIT_MPS, runway_state

__all__ = ["read_split", "flights_sorted", "noise_by_axis", "runway_axis", "runway_in_use", "runway_state_from_wind",
           "runway_from_wind", "runway_wind_accuracy", "runway_configuration", "track_labels", "CALM_WIND_MPS",
           "TAILWIND_LIMIT_MPS"]

# CALM_WIND_MPS (calm below, m/s) and TAILWIND_LIMIT_MPS (5 kt, ICAO PANS-ATM 7.2.2) and the rule
# itself (hier_intent.context.runway_state) live in the model layer; the names stay importable here.
#: Runway-roll test: height above the field (m), ground speed along the runway (m/s), half-width (m).
ROLL_MAX_ALT_M, ROLL_MIN_SPEED_MPS, ROLL_HALF_WIDTH_M = 30.0, 15.0, 60.0
#: Labels: "low" = below this height (m) within LOW_RADIUS_M of the runway; airborne = above AIRBORNE_M.
LOW_ALT_M, LOW_RADIUS_M, AIRBORNE_M = 30.0, 600.0, 100.0
#: Labels: taxiing on the field (m/s).
GROUND_SPEED_MPS = 15.0


def read_split(data, split: str, airport: str = "KBTP") -> pd.DataFrame:
    """The reports of ``data/split`` (:func:`hier_intent.io.read_trajair`); ValueError if absent."""
    from hier_intent.io import read_trajair

    d = Path(data) / split
    if not d.is_dir():
        raise ValueError(f"{data}: no {split}/ directory (a TrajAir split has train/ and test/)")
    if not any(d.glob("*.txt")):
        raise ValueError(f"{d}: no TrajAir *.txt files")
    df = read_trajair(d, airport=airport, splits=())
    df["flight_id"] = split + ":" + df["flight_id"].astype(str)
    return df


def flights_sorted(reports: pd.DataFrame):
    """The reports sorted by (flight, time) and where each flight's rows lie.

    Returns
    -------
    table : DataFrame
        The sorted reports (index reset).
    flight : (n,) str array
        ``flight_id`` of each row.
    starts, ends : (F,) int arrays
        Row range ``[starts[i], ends[i])`` of the i-th flight.
    """
    r = reports.sort_values(["flight_id", "t"], kind="stable")
    fl = r["flight_id"].astype(str).to_numpy()
    starts = np.flatnonzero(np.r_[True, fl[1:] != fl[:-1]])
    ends = np.r_[starts[1:], len(r)]
    return r.reset_index(drop=True), fl, starts, ends


def noise_by_axis(reports: pd.DataFrame, trim: float = 99.0) -> dict:
    """Measurement-noise s.d. per axis from second differences of 1-s positions.

    For white noise v on a smooth path, var(Δ²x) = 6σ² (Δ²x_k = x_{k+1} − 2x_k + x_{k−1});
    σ = sqrt(mean((Δ²x)²)/6) over triples of consecutive 1-s reports, without the largest
    (100 − ``trim``)% (manoeuvres, glitches) — the rule of
    :func:`hier_intent.inference.extraction.estimator_config_for`, here per axis.

    Returns
    -------
    dict
        ``east_m``, ``north_m``, ``alt_m`` (σ, m), ``n`` (triples), ``zero_share`` (share of
        exactly-zero second differences: repeated resampled steps).
    """
    r, fl, starts, ends = flights_sorted(reports)
    out = {"n": 0}
    t = r["t"].to_numpy(float)
    same = fl[2:] == fl[:-2]
    one = (np.diff(t)[1:] == 1.0) & (np.diff(t)[:-1] == 1.0) & same
    for c in ("east_m", "north_m", "alt_m"):
        v = r[c].to_numpy(float)
        d2 = (v[2:] - 2 * v[1:-1] + v[:-2])[one]
        d2 = np.abs(d2[np.isfinite(d2)])
        if d2.size < 10:
            raise ValueError("fewer than 10 triples of consecutive 1-s reports: cannot fit the noise")
        out["n"] = int(d2.size)
        out[f"{c}_zero_share"] = float(np.mean(d2 == 0.0))
        d2 = d2[d2 <= np.percentile(d2, trim)]
        out[c] = float(np.sqrt(np.mean(d2 * d2) / 6.0))
    return out


def runway_axis(airport):
    """(origin (2,), unit vector û from the 08 (first) to the 26 (second) threshold, length m)."""
    e0, e1 = airport.runway_ends[0], airport.runway_ends[1]
    d = np.asarray(e1.threshold, float) - np.asarray(e0.threshold, float)
    L = float(np.hypot(*d))
    return np.asarray(e0.threshold, float), d / L, L


def _along_cross(reports, airport):
    o, u, L = runway_axis(airport)
    de = reports["east_m"].to_numpy(float) - o[0]
    dn = reports["north_m"].to_numpy(float) - o[1]
    return de * u[0] + dn * u[1], -de * u[1] + dn * u[0], L


def _speeds(r, fl, along, cross):
    """Along-runway and ground speed (m/s) by central differences within each flight."""
    t = r["t"].to_numpy(float)
    n = len(r)
    va = np.full(n, np.nan)
    vg = np.full(n, np.nan)
    if n >= 3:
        ok = (fl[2:] == fl[:-2]) & (t[2:] - t[:-2] > 0)
        dt = np.where(ok, t[2:] - t[:-2], np.nan)
        a = (along[2:] - along[:-2]) / dt
        c = (cross[2:] - cross[:-2]) / dt
        va[1:-1] = a
        vg[1:-1] = np.hypot(a, c)
    return va, vg


def runway_in_use(reports: pd.DataFrame, airport, min_samples: int = 5) -> pd.Series:
    """The runway each flight rolled on (take-off or landing), from its own reports.

    A roll sample: within the runway rectangle (±``ROLL_HALF_WIDTH_M`` across, the runway
    length along), below ``ROLL_MAX_ALT_M`` above the field, |along-runway speed| ≥
    ``ROLL_MIN_SPEED_MPS``. Moving from the first toward the second threshold (+x) is the first
    end's runway (08 at KBTP). A flight's runway is the majority over ≥ ``min_samples`` samples.

    Returns
    -------
    Series
        flight_id → runway-end name, for the flights with a roll.
    """
    r, fl, _, _ = flights_sorted(reports)
    along, cross, L = _along_cross(r, airport)
    va, _ = _speeds(r, fl, along, cross)
    alt = r["alt_m"].to_numpy(float)
    roll = ((along >= 0) & (along <= L) & (np.abs(cross) <= ROLL_HALF_WIDTH_M) & (alt <= ROLL_MAX_ALT_M)
            & (np.abs(va) >= ROLL_MIN_SPEED_MPS))
    df = pd.DataFrame({"f": fl[roll], "pos": va[roll] > 0})
    if df.empty:
        return pd.Series(dtype=object)
    g = df.groupby("f")["pos"].agg(["mean", "size"])
    g = g[g["size"] >= min_samples]
    names = (airport.runway_ends[0].name, airport.runway_ends[1].name)
    return pd.Series(np.where(g["mean"] >= 0.5, names[0], names[1]), index=g.index, dtype=object)


def _wind_along(reports, airport) -> pd.Series:
    """Per flight: median along-runway wind component (m/s, + toward the second threshold)."""
    _, u, _ = runway_axis(airport)
    w = reports["wind_east_mps"].to_numpy(float) * u[0] + reports["wind_north_mps"].to_numpy(float) * u[1]
    return pd.Series(w).groupby(reports["flight_id"].astype(str).to_numpy()).median()


def _day_of_reports(reports: pd.DataFrame) -> np.ndarray:
    """Recording day of each report (:func:`hier_intent.io.trajair_day_index` from ``scene``);
    without a ``scene`` column every flight is its own day (no history shared between flights)."""
    from hier_intent.io import trajair_day_index

    if "scene" in reports.columns:
        day_of = trajair_day_index(reports["scene"].to_numpy(), reports["t"].to_numpy(float))
        return reports["scene"].map(day_of).to_numpy()
    return pd.factorize(reports["flight_id"].astype(str))[0]


def runway_state_from_wind(reports: pd.DataFrame, airport, calm_runway: str, calm_mps: float = CALM_WIND_MPS,
                           tailwind_limit_mps: float = TAILWIND_LIMIT_MPS) -> np.ndarray:
    """Runway configuration in use at each report, from the wind columns' own history (per day).

    The along-runway component w(t) (m/s, + toward the second threshold = air from the first
    end's side) of every report of the day, in time order (all aircraft: it is the field's METAR):

    * the day's first |w| > ``calm_mps`` chooses the runway into the wind (w < 0 → first end,
      08 at KBTP; w > 0 → second end, 26);
    * after that the runway in use is kept until the tailwind on it exceeds
      ``tailwind_limit_mps`` (w > limit on the first end → second end, w < −limit on the second
      → first) — ICAO PANS-ATM (Doc 4444) 7.2.2: a runway stays selectable with a tailwind
      component up to 5 kt; calm and variable light winds do not change the runway;
    * before the day's first non-calm wind: ``calm_runway`` (the training split's most common).

    Equivalent to that automaton, vectorised: state = the last decision at the limit, else the
    day's first decision at the calm threshold, else ``calm_runway``.

    Returns
    -------
    (n_reports,) object array of runway-end names, aligned with ``reports`` rows.
    """
    if not (0.0 <= calm_mps <= tailwind_limit_mps):
        raise ValueError(f"need 0 ≤ calm_mps ≤ tailwind_limit_mps, got {calm_mps}, {tailwind_limit_mps}")
    _, u, _ = runway_axis(airport)
    w = reports["wind_east_mps"].to_numpy(float) * u[0] + reports["wind_north_mps"].to_numpy(float) * u[1]
    a, b = airport.runway_ends[0].name, airport.runway_ends[1].name
    return runway_state(w, _day_of_reports(reports), reports["t"].to_numpy(float), a, b, calm_runway,
                        calm_mps, tailwind_limit_mps)


def runway_from_wind(reports: pd.DataFrame, airport, calm_runway: str, calm_mps: float = CALM_WIND_MPS,
                     persistence: bool = True, tailwind_limit_mps: float = TAILWIND_LIMIT_MPS) -> pd.Series:
    """Runway configuration per flight predicted from the METAR wind columns (the runway prior).

    With ``persistence`` (default): the majority over the flight's reports of
    :func:`runway_state_from_wind` (into the wind when it first blows, kept up to a 5-kt tailwind;
    the day's history of every aircraft's wind columns). Without: land into the wind of the
    flight's own median along-runway component, |w| ≤ ``calm_mps`` → ``calm_runway``.
    """
    fid = reports["flight_id"].astype(str).to_numpy()
    a, b = airport.runway_ends[0].name, airport.runway_ends[1].name
    if persistence:
        st = runway_state_from_wind(reports, airport, calm_runway, calm_mps, tailwind_limit_mps)
        share_b = pd.Series(st == b).groupby(fid).mean()
        return pd.Series(np.where(share_b > 0.5, b, a), index=share_b.index, dtype=object)
    v = _wind_along(reports, airport)
    x = v.to_numpy()
    return pd.Series(np.where(x < -calm_mps, a, np.where(x > calm_mps, b, calm_runway)), index=v.index, dtype=object)


def runway_wind_accuracy(reports: pd.DataFrame, airport, calm_runway: str,
                         tailwind_limits_mps=(0.5, 1.0, 1.5, 2.0, 3.0, 3.5)) -> dict:
    """Accuracy of :func:`runway_from_wind` against :func:`runway_in_use` (flights with a roll):
    ``accuracy`` (persistence up to the 5-kt tailwind limit), ``accuracy_no_persistence`` (each
    flight's own wind, calm → ``calm_runway``), windy / calm shares, and
    ``accuracy_by_tailwind_limit`` (sensitivity to the limit; reported, not used to choose it)."""
    used = runway_in_use(reports, airport)
    if not len(used):
        nan = float("nan")
        return {"accuracy": nan, "accuracy_no_persistence": nan, "n_flights": 0, "n_calm": 0, "accuracy_windy": nan,
                "accuracy_calm": nan, "runway_counts": {}, "calm_runway": calm_runway}
    truth = used.to_numpy()
    pred = runway_from_wind(reports, airport, calm_runway).reindex(used.index)
    pred0 = runway_from_wind(reports, airport, calm_runway, persistence=False).reindex(used.index)
    ok = pred.to_numpy() == truth
    ok0 = pred0.to_numpy() == truth
    w = _wind_along(reports, airport).reindex(used.index).to_numpy()
    calm = np.abs(w) <= CALM_WIND_MPS
    acc = lambda x: float(x.mean()) if len(x) else float("nan")  # noqa: E731
    sens = {f"{lim:g}": acc(runway_from_wind(reports, airport, calm_runway, tailwind_limit_mps=lim)
                            .reindex(used.index).to_numpy() == truth) for lim in tailwind_limits_mps}
    light_tail = (w > CALM_WIND_MPS) & (w <= TAILWIND_LIMIT_MPS) | (w < -CALM_WIND_MPS) & (w >= -TAILWIND_LIMIT_MPS)
    return {"accuracy": acc(ok), "accuracy_no_persistence": acc(ok0), "n_flights": int(len(ok)),
            "n_calm": int(calm.sum()), "accuracy_windy": acc(ok[~calm]), "accuracy_calm": acc(ok[calm]),
            "n_light_wind": int(light_tail.sum()), "accuracy_light_wind": acc(ok[light_tail]),
            "n_strong_wind": int((np.abs(w) > TAILWIND_LIMIT_MPS).sum()),
            "accuracy_strong_wind": acc(ok[np.abs(w) > TAILWIND_LIMIT_MPS]),
            "tailwind_limit_mps": TAILWIND_LIMIT_MPS, "accuracy_by_tailwind_limit": sens,
            "runway_counts": {k: int(v) for k, v in used.value_counts().items()}, "calm_runway": calm_runway}


def runway_configuration(reports: pd.DataFrame, airport, calm_runway: str, use_rolls: bool) -> pd.Series:
    """Per flight: the runway configuration in use — the runway it rolled on where it has a roll
    and ``use_rolls`` (training: the configuration actually flown), else :func:`runway_from_wind`
    (the wind prior; at test time only this is used, so nothing of the future leaks in)."""
    conf = runway_from_wind(reports, airport, calm_runway)
    if use_rolls:
        used = runway_in_use(reports, airport)
        conf.loc[used.index] = used
    return conf


def track_labels(reports: pd.DataFrame, airport) -> pd.DataFrame:
    """Per-flight operation derived from the track (documented rule, ``docs/trajair.md``).

    "low": below ``LOW_ALT_M`` above the field within ``LOW_RADIUS_M`` of the runway segment;
    "airborne": above ``AIRBORNE_M``. Low episodes are runs of low reports (gaps ≤ 60 s merged).

    * ``ground``: never airborne (taxi, run-up) — excluded from classifier scoring;
    * ``pattern``: a low episode with airborne reports both before and after it (touch-and-go,
      low approach), or a flight that starts low, flies and ends low (closed circuit);
    * ``arrival``: airborne, then a final low episode ending the flight (full stop);
    * ``departure``: starts low, then airborne, never low again;
    * ``transit``: airborne, never low near the runway.

    Returns
    -------
    DataFrame indexed by flight_id: ``operation``, ``positive`` (pattern / arrival / departure:
    airport operations = complying), ``full_stop`` (arrival or closed circuit with a final
    landing on a known runway), ``goal`` (runway end of the final landing or None), ``runway``.
    """
    r, fl, starts, ends = flights_sorted(reports)
    along, cross, L = _along_cross(r, airport)
    dx = np.where(along < 0, -along, np.where(along > L, along - L, 0.0))
    dist = np.hypot(dx, cross)
    alt = r["alt_m"].to_numpy(float)
    t = r["t"].to_numpy(float)
    low = (alt <= LOW_ALT_M) & (dist <= LOW_RADIUS_M)
    air = alt >= AIRBORNE_M
    rw = runway_in_use(r, airport, min_samples=3)
    va, _ = _speeds(r, fl, along, cross)
    names = (airport.runway_ends[0].name, airport.runway_ends[1].name)
    rows = []
    for f, s, e in zip(fl[starts], starts, ends):
        lo, ai, tt = low[s:e], air[s:e], t[s:e]
        if not ai.any():
            op = "ground"
            eps = []
        else:
            idx = np.flatnonzero(lo)
            eps = []
            if idx.size:
                br = np.flatnonzero(np.diff(tt[idx]) > 60.0)
                for a, b in zip(np.r_[0, br + 1], np.r_[br, idx.size - 1]):
                    eps.append((idx[a], idx[b]))
            first_air, last_air = np.flatnonzero(ai)[[0, -1]]
            tg = any(a > first_air and b < last_air for a, b in eps)
            starts_low = bool(eps) and eps[0][0] < first_air
            ends_low = bool(eps) and eps[-1][1] > last_air
            if tg or (starts_low and ends_low):
                op = "pattern"
            elif ends_low:
                op = "arrival"
            elif starts_low:
                op = "departure"
            else:
                op = "transit"
        goal = None
        if op in ("arrival", "pattern") and eps and eps[-1][1] > np.flatnonzero(ai)[-1]:
            a, b = eps[-1]
            v = va[s + a:s + b + 1]
            v = v[np.isfinite(v) & (np.abs(v) >= ROLL_MIN_SPEED_MPS)]
            if v.size:
                goal = names[0] if np.median(v) > 0 else names[1]
        rows.append({"flight_id": f, "operation": op, "positive": op in ("pattern", "arrival", "departure"),
                     "full_stop": goal is not None, "goal": goal, "runway": rw.get(f)})
    return pd.DataFrame(rows).set_index("flight_id")
