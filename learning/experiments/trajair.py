"""Real ADS-B data at Butler (KBTP) from TrajAir: ``hier-intent trajair`` (issue 7, ``docs/trajair.md``).

``hier-intent trajair --data DIR --out OUT [--stride S] [--n-jobs N] [--seed S]`` learns a
navigation model on ``DIR/train`` and evaluates it on ``DIR/test`` of any TrajAir-format split
(nothing here depends on file names or counts), writing ``OUT/report.md``, ``OUT/metrics.json``
and ``OUT/figures/*.png``. Pipeline (the same code as simulation):

1. :func:`hier_intent.io.read_trajair` (ENU, altitude above the field from aircraft on the
   ground) → :func:`hier_intent.inference.extraction.estimator_config_for` (position-only, white noise,
   σ fitted from second differences of the 1-s positions; :func:`noise_by_axis` gives the same
   estimate per axis) → :class:`hier_intent.learning.navigation_learner.NavigationModelLearner` (MCPs →
   k-means → Baum–Welch).
2. :func:`runway_in_use` (runway flown, from take-off / landing rolls) and
   :func:`runway_from_wind` (:func:`runway_state_from_wind`: into the day's first non-calm wind,
   kept up to a 5-kt tailwind; calm before that → the most common runway of the training split)
   → ``runway_from_wind_accuracy``.
3. :func:`protocol_windows` + :func:`trajairnet_protocol`: observe 11 s, predict 120 s at 10 s,
   3-D km, ADE over 12 points, FDE at 120 s, best of 5 paths — headline: the 5 most probable
   distinct paths of a predictive mixture over intent, FAA-pattern, mode-only and manoeuvre
   candidates (:mod:`hier_intent.learning.experiments.trajair_predict`; weights and the resolution fitted on the training
   windows by :func:`fit_protocol_weights`); also 5 chosen for coverage from that mixture and the
   tracker's own 5 most probable intent paths — beside constant velocity on the same windows.
4. RMS vs look-ahead (:func:`hier_intent.learning.experiments.evaluation.run_prediction`, truth = the test reports).
5. :func:`track_labels` (pattern / arrival / departure / transit / ground) and classifier rates
   (:func:`hier_intent.learning.experiments.evaluation.classifier_metrics`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hier_intent.units import KT

__all__ = ["register", "read_split", "noise_by_axis", "runway_axis", "runway_in_use", "runway_from_wind",
           "runway_wind_accuracy", "runway_state_from_wind", "track_labels", "protocol_windows", "trajairnet_protocol",
           "constant_velocity", "run_trajair", "PROTOCOL_OBS_S", "PROTOCOL_LOOKAHEAD_S"]

#: TrajAirNet protocol: observed seconds (11 reports at 1 s: t0 − 10 … t0).
PROTOCOL_OBS_S = 10.0
#: TrajAirNet protocol: predicted points (s after the last observation).
PROTOCOL_LOOKAHEAD_S = tuple(float(v) for v in np.arange(10.0, 121.0, 10.0))
#: Best of K paths.
PROTOCOL_K = 5
#: p_min of the tracker run that fills the candidate pool (more, less probable intent paths to
#: choose from; the most-probable set keeps the thesis's 0.05).
POOL_P_MIN = 0.01
#: Training windows for the path-set weights start every this many seconds.
FIT_STRIDE_S = 20
#: Streaming variant: predictions written every N-th report of a flight (windows whose last
#: observation falls there are scored).
STREAMING_EVERY = 10
#: |along-runway wind| below this (m/s) counts as calm.
CALM_WIND_MPS = 0.5
#: Tailwind component up to which the runway in use is kept: 5 kt (ICAO PANS-ATM, Doc 4444, 7.2.2).
TAILWIND_LIMIT_MPS = 5.0 * KT
#: Runway-roll test: height above the field (m), ground speed along the runway (m/s), half-width (m).
ROLL_MAX_ALT_M, ROLL_MIN_SPEED_MPS, ROLL_HALF_WIDTH_M = 30.0, 15.0, 60.0
#: Labels: "low" = below this height (m) within LOW_RADIUS_M of the runway; airborne = above AIRBORNE_M.
LOW_ALT_M, LOW_RADIUS_M, AIRBORNE_M = 30.0, 600.0, 100.0
#: Labels: taxiing on the field (m/s).
GROUND_SPEED_MPS = 15.0


# ====================================================================== data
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


def _by_flight(reports: pd.DataFrame):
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
    r, fl, starts, ends = _by_flight(reports)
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
    r, fl, _, _ = _by_flight(reports)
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
    df = pd.DataFrame({"day": _day_of_reports(reports), "t": reports["t"].to_numpy(float), "w": w,
                       "row": np.arange(len(reports))}).sort_values(["day", "t", "row"], kind="stable")
    ww = df["w"].to_numpy()
    sign = lambda th: np.where(ww > th, 1.0, np.where(ww < -th, -1.0, np.nan))  # noqa: E731  NaN wind → no decision
    day = df["day"].to_numpy()
    calm_dec = pd.Series(sign(calm_mps), index=df.index)
    seen = calm_dec.notna().groupby(day).cumsum().to_numpy() > 0  # the day's first non-calm wind has come
    first = np.where(seen, calm_dec.groupby(day).transform("first").to_numpy(), np.nan)
    switch = pd.Series(sign(tailwind_limit_mps), index=df.index).groupby(day).ffill().to_numpy()
    st = np.where(np.isnan(switch), first, switch)
    out = np.empty(len(reports), dtype=object)
    out[df["row"].to_numpy()] = np.where(st < 0, a, np.where(st > 0, b, calm_runway))
    return out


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


# ====================================================================== labels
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
    r, fl, starts, ends = _by_flight(reports)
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


# ====================================================================== protocol
def protocol_windows(reports: pd.DataFrame, stride: int = 1, obs_s: float = PROTOCOL_OBS_S,
                     pred_s: float = PROTOCOL_LOOKAHEAD_S[-1]) -> pd.DataFrame:
    """Windows of aircraft present (a report every second) for the whole obs_s + pred_s + 1 s.

    Parameters
    ----------
    reports : DataFrame
    stride : int
        Start every ``stride``-th second (1 = the protocol's 1-s sliding).

    Returns
    -------
    DataFrame
        ``flight_id``, ``start`` (row index into the flight-sorted table), ``t0`` (time of the
        last observation), one row per window; ``attrs["table"]`` the sorted reports.
    """
    if int(stride) < 1:
        raise ValueError(f"stride must be ≥ 1, got {stride}")
    r, fl, starts, ends = _by_flight(reports)
    n_obs, n_all = int(round(obs_s)) + 1, int(round(obs_s + pred_s)) + 1
    t = r["t"].to_numpy(float)
    one = np.r_[(np.diff(t) == 1.0) & (fl[1:] == fl[:-1]), False]
    # run length of consecutive 1-s steps from each row
    run = np.zeros(len(r) + 1, np.int64)
    for i in range(len(r) - 1, -1, -1):  # one pass over rows (not a hot path)
        run[i] = run[i + 1] + 1 if one[i] else 0
    ok = np.flatnonzero(run[:-1] >= n_all - 1)
    out = []
    for f, s, e in zip(fl[starts], starts, ends):
        c = ok[(ok >= s) & (ok < e)]
        c = c[(c - s) % int(stride) == 0]
        out.append(pd.DataFrame({"flight_id": f, "start": c, "t0": t[c + n_obs - 1]}))
    w = pd.concat(out, ignore_index=True) if out else pd.DataFrame(columns=["flight_id", "start", "t0"])
    w.attrs["table"] = r
    w.attrs["n_obs"], w.attrs["n_all"] = n_obs, n_all
    return w


def constant_velocity(obs: np.ndarray, lookahead_s) -> np.ndarray:
    """Constant-velocity baseline: (N, n_obs, 3) observed positions (1 s) → (N, Q, 3) predicted,
    velocity = (last − first)/(n_obs − 1) s."""
    v = (obs[:, -1] - obs[:, 0]) / (obs.shape[1] - 1)
    return obs[:, -1, None, :] + np.asarray(lookahead_s, float)[None, :, None] * v[:, None, :]


def _window_arrays(windows):
    r = windows.attrs["table"]
    n_obs, n_all = windows.attrs["n_obs"], windows.attrs["n_all"]
    P = r[["east_m", "north_m", "alt_m"]].to_numpy(float)
    st = windows["start"].to_numpy(np.int64)
    obs = P[st[:, None] + np.arange(n_obs)[None, :]]
    fut = P[st[:, None] + n_obs - 1 + np.asarray(PROTOCOL_LOOKAHEAD_S, int)[None, :]]
    return r, obs, fut


def _best_of_k(paths: pd.DataFrame, fut: np.ndarray, k: int):
    """minADE_k / minFDE_k (m) per window from path predictions (``window``, ``path_probability``,
    ``lookahead_s``, positions)."""
    Q = len(PROTOCOL_LOOKAHEAD_S)
    paths = paths.sort_values(["window", "path_probability", "path", "lookahead_s"],
                              ascending=[True, False, True, True], kind="stable")
    pos = paths[["east_m", "north_m", "alt_m"]].to_numpy(float).reshape(-1, Q, 3)
    win = paths["window"].to_numpy()[::Q]
    rank = pd.Series(win).groupby(win).cumcount().to_numpy()
    keep = rank < k
    pos, win = pos[keep], win[keep]
    err = np.linalg.norm(pos - fut[win], axis=-1)  # (n_paths, Q)
    ade = pd.Series(err.mean(axis=1)).groupby(win).min()
    fde = pd.Series(err[:, -1]).groupby(win).min()
    n_paths = pd.Series(np.ones(len(win))).groupby(win).sum()
    return ade, fde, n_paths


def _strict_chunk(task) -> pd.DataFrame:
    """One chunk of :func:`_strict_predictions` (a process-pool task)."""
    from hier_intent.inference.tracker import predict_reports

    model, sub, n_obs, config, p_min, p_cl_min, tau_cl = task
    pr = predict_reports(model, sub, estimator_config=config, p_min=p_min, lookahead_s=np.asarray(PROTOCOL_LOOKAHEAD_S),
                         every=n_obs - 1, p_cl_min=p_cl_min, tau_cl=tau_cl)
    pr = pr.loc[pr["report_index"] == n_obs - 1, ["flight_id", "path", "lookahead_s", "east_m", "north_m",
                                                  "alt_m", "path_probability", "source"]]
    pr["window"] = pr["flight_id"].str[1:].astype(np.int64)
    return pr.drop(columns="flight_id")


def _strict_predictions(model, r: pd.DataFrame, st: np.ndarray, n_obs: int, config, *, p_min: float,
                        p_cl_min: float, tau_cl: float, chunk: int = 5000, n_jobs: int = 1) -> pd.DataFrame:
    """Tracker rows at the last observation of each window, a *fresh* tracker per window fed
    only its ``n_obs`` observed reports (the protocol's input); ``window`` = row of ``st``.
    Chunks of ``chunk`` windows are independent: ``n_jobs`` > 1 runs them in a process pool
    (same result)."""
    import multiprocessing
    import warnings
    from concurrent.futures import ProcessPoolExecutor

    cols = [c for c in ("t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps") if c in r.columns]
    tasks = []
    for c0 in range(0, len(st), int(chunk)):
        ids = np.arange(c0, min(c0 + int(chunk), len(st)))
        rows = (st[ids, None] + np.arange(n_obs)[None, :]).ravel()
        sub = r.iloc[rows][cols].copy()
        sub["flight_id"] = np.repeat([f"w{i:08d}" for i in ids], n_obs)
        tasks.append((model, sub, n_obs, config, p_min, p_cl_min, tau_cl))
    if int(n_jobs) <= 1 or len(tasks) <= 1:
        parts = [_strict_chunk(t) for t in tasks]
    else:
        ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
        with warnings.catch_warnings():  # fork: the workers run numpy only (Python ≥ 3.12 warns on threaded parents)
            warnings.filterwarnings("ignore", message=r".*fork\(\) may lead to deadlocks", category=DeprecationWarning)
            with ProcessPoolExecutor(max_workers=min(int(n_jobs), len(tasks)), mp_context=ctx) as ex:
                parts = list(ex.map(_strict_chunk, tasks))
    return pd.concat(parts, ignore_index=True)


def protocol_pool(model, faa_model, reports: pd.DataFrame, config, *, stride: int = 1,
                  pool_p_min: float = POOL_P_MIN, p_cl_min: float = 1e-4, tau_cl: float = 10.0, n_jobs: int = 1):
    """Protocol windows of a split and their candidate pool (:mod:`hier_intent.learning.experiments.trajair_predict`).

    Returns
    -------
    windows, obs (N, 11, 3), fut (N, 12, 3), pool (CandidatePool) — or ``None`` for all when the
    split has no window.
    """
    from .trajair_predict import pool_from_predictions

    w = protocol_windows(reports, stride=stride)
    if len(w) == 0:
        return None, None, None, None
    r, obs, fut = _window_arrays(w)
    st, n_obs = w["start"].to_numpy(np.int64), w.attrs["n_obs"]
    kw = dict(p_min=pool_p_min, p_cl_min=p_cl_min, tau_cl=tau_cl, n_jobs=n_jobs)
    learned = _strict_predictions(model, r, st, n_obs, config, **kw)
    faa = _strict_predictions(faa_model, r, st, n_obs, config, **kw) if faa_model is not None else None
    return w, obs, fut, pool_from_predictions(obs, PROTOCOL_LOOKAHEAD_S, learned, faa)


def fit_protocol_weights(model, faa_model, train: pd.DataFrame, config, *, stride: int = 20,
                         pool_p_min: float = POOL_P_MIN, p_cl_min: float = 1e-4, tau_cl: float = 10.0,
                         n_jobs: int = 1):
    """Source weights and σ of the predictive mixture, fitted by EM on protocol windows of the
    **training** split (every ``stride``-th second; :func:`hier_intent.learning.experiments.trajair_predict.fit_regime_weights`),
    and the resolution d of the most probable distinct paths, chosen on the same training windows
    by cross-fitting over flights (:func:`hier_intent.learning.experiments.trajair_predict.choose_resolution`).
    ValueError when the split has no 131-s window."""
    from hier_intent.airports import load_airport

    from .trajair_predict import choose_resolution, fit_regime_weights, flight_regime

    w, obs, fut, pool = protocol_pool(model, faa_model, train, config, stride=stride, pool_p_min=pool_p_min,
                                    p_cl_min=p_cl_min, tau_cl=tau_cl, n_jobs=n_jobs)
    if w is None:
        raise ValueError("the training split has no 131-s protocol window to fit the path-set weights on")
    regime = flight_regime(obs, load_airport(model.airport).pattern_altitude_m)
    rw = fit_regime_weights(pool, fut, regime)
    rw.resolution_m, rw.resolution_choice = choose_resolution(pool, fut, regime, w["flight_id"].astype(str).to_numpy(),
                                                              PROTOCOL_K)
    return rw


def _breakdown(key: np.ndarray, **err) -> dict:
    """Mean of each error array (m → km) and the count per value of ``key``."""
    df = pd.DataFrame({"key": key, **err})
    g = df.groupby("key")
    out = (g.mean() / 1000.0).round(4)
    out["n_windows"] = g.size()
    return {str(k): v for k, v in out.to_dict(orient="index").items()}


def trajairnet_protocol(model, test: pd.DataFrame, config, *, stride: int = 1, p_min: float = 0.05,
                        p_cl_min: float = 1e-4, tau_cl: float = 10.0, k: int = PROTOCOL_K,
                        chunk: int = 5000, faa_model=None, source_weights=None, pool_p_min: float = POOL_P_MIN,
                        labels: pd.DataFrame | None = None, streaming: bool = True,
                        n_jobs: int = 1, headline: str = "most_probable_distinct") -> tuple[dict, dict]:
    """The TrajAirNet protocol on a test split (module docstring, item 3).

    Strict input: a fresh tracker per window sees only the 11 observed reports. Path sets of K
    paths scored on the same windows:

    * ``most_probable`` — the learned model's tracker alone: its ``k`` most probable intent paths
      (path probability, ``p_min``); an aircraft without a path contributes its mode-only prediction;
    * with ``source_weights`` (fitted on the training split, :func:`fit_protocol_weights`), the
      predictive mixture over the pool of intent (``pool_p_min``), FAA-pattern (``faa_model``),
      mode-only and manoeuvre candidates (:mod:`hier_intent.learning.experiments.trajair_predict`):
      ``most_probable_distinct`` — the protocol read literally, the ``k`` most probable distinct
      paths of that mixture at the resolution ``source_weights.resolution_m`` chosen on the
      training windows (``at_resolution_0``: the ``k`` candidates of largest weight); and
      ``coverage`` — ``k`` paths chosen by weighted K-medoids (a named alternative, not the
      protocol's "most probable").

    The headline ``minADE5_km`` / ``minFDE5_km`` (INTERFACES.md: best of the 5 most probable) are
    the ``most_probable_distinct`` set's (``headline="coverage"``: the coverage set's; ``path_set``
    says which), without ``source_weights`` the ``most_probable`` set's; ``coverage_minADE5_km`` /
    ``coverage_minFDE5_km`` always carry the coverage figures when computed. ``streaming``: the
    tracker run over the whole test flight, its most-probable paths at the windows' last
    observations (more input than the protocol allows).

    Returns
    -------
    metrics : dict
        ``trajair_protocol`` (INTERFACES keys + breakdowns by look-ahead, derived label, source,
        path-set spread).
    raw : dict
        ``windows``, ``obs``, ``fut``, ``cv``, ``paths`` (scored paths of ≤ 60 sample windows, for figures).
    """
    from hier_intent.inference.tracker import predict_reports

    from hier_intent.airports import load_airport

    from .trajair_predict import (REGIMES, SOURCES, best_of_paths, best_of_selected, flight_regime,
                                  pool_from_predictions, select_coverage, select_most_probable)

    if headline not in ("most_probable_distinct", "coverage"):
        raise ValueError(f"headline must be 'most_probable_distinct' or 'coverage', got {headline!r}")

    la = np.asarray(PROTOCOL_LOOKAHEAD_S)
    w = protocol_windows(test, stride=stride)
    if len(w) == 0:  # reported, not an error: a short test split has no protocol window
        nan = float("nan")
        return {"trajair_protocol": {"minADE5_km": nan, "minFDE5_km": nan, "constant_velocity_ADE_km": nan,
                                     "constant_velocity_FDE_km": nan, "n_windows": 0, "window_stride_s": int(stride),
                                     "k": int(k)}}, {}
    r, obs, fut = _window_arrays(w)
    n_obs, N = w.attrs["n_obs"], len(w)
    cv = constant_velocity(obs, la)
    cv_err = np.linalg.norm(cv - fut, axis=-1)
    st = w["start"].to_numpy(np.int64)
    sample = np.unique(np.linspace(0, N - 1, min(60, N)).astype(int))
    kw = dict(p_cl_min=p_cl_min, tau_cl=tau_cl, chunk=chunk, n_jobs=n_jobs)
    # most probable K (the tracker's ranking)
    pr = _strict_predictions(model, r, st, n_obs, config, p_min=p_min, **kw)
    ade_mp, fde_mp, npth = (x.reindex(range(N)).to_numpy() for x in _best_of_k(pr, fut, k))
    src = pr.groupby("window")["source"].first().reindex(range(N)).to_numpy()
    spread = _final_spread(pr, k).reindex(range(N)).to_numpy()
    most_probable = {"minADE5_km": float(np.nanmean(ade_mp) / 1000.0), "minFDE5_km": float(np.nanmean(fde_mp) / 1000.0),
                     "mean_paths_used": float(np.nanmean(npth)),
                     "share_windows_with_intent_paths": float(np.mean(src == "intent")), "p_min": float(p_min)}
    res = {"constant_velocity_ADE_km": float(cv_err.mean() / 1000.0),
           "constant_velocity_FDE_km": float(cv_err[:, -1].mean() / 1000.0),
           "n_windows": int(N), "window_stride_s": int(stride), "k": int(k),
           "windows_with_missing_prediction": int(np.isnan(ade_mp).sum()),
           "most_probable": most_probable,
           "input": "strict: a fresh tracker per window sees only the 11 observed reports"}
    per_la = {"lookahead_s": la.tolist(), "constant_velocity": (cv_err.mean(axis=0) / 1000.0).tolist()}
    err_mp = _err_of_best(pr, fut, k, N)
    per_la["most_probable_best_ade_path"] = (np.nanmean(err_mp, axis=0) / 1000.0).tolist()
    keys = {"tracker_output": np.where(src == "intent", "intent_paths", "mode_only_fallback"),
            "most_probable_final_spread": pd.cut(spread, [-1.0, 1.0, 200.0, 1000.0, np.inf],
                                                 labels=["<1 m (one path)", "1-200 m", "200-1000 m", ">1 km"]
                                                 ).astype(str)}
    if labels is not None and "operation" in labels:
        keys["operation"] = labels["operation"].reindex(w["flight_id"].astype(str)).fillna("unlabelled").to_numpy()
    errs = {"most_probable_ade": ade_mp, "most_probable_fde": fde_mp, "cv_ade": cv_err.mean(1), "cv_fde": cv_err[:, -1]}
    raw_paths = pr[pr["window"].isin(sample)].assign(source_set="most_probable")
    if source_weights is not None:
        learned = _strict_predictions(model, r, st, n_obs, config, p_min=pool_p_min, **kw)
        faa = _strict_predictions(faa_model, r, st, n_obs, config, p_min=pool_p_min, **kw) \
            if faa_model is not None else None
        pool = pool_from_predictions(obs, la, learned, faa)
        regime = flight_regime(obs, load_airport(model.airport).pattern_altitude_m)
        wts = pool.mixture_weights(source_weights.pi_for(regime) if hasattr(source_weights, "pi_for")
                                   else source_weights.pi)
        rows_n = np.arange(N)[:, None]
        sw_dict = source_weights.to_dict()
        # the protocol read literally: the k most probable distinct paths of the predictive mixture
        d_res = float(getattr(source_weights, "resolution_m", 0.0))
        dp = select_most_probable(pool, wts, k, d_res)
        ok = dp.index >= 0
        ade_d, fde_d = best_of_paths(dp.paths, ok, fut)
        dp0 = select_most_probable(pool, wts, k, 0.0)
        ade_0, fde_0 = best_of_paths(dp0.paths, dp0.index >= 0, fut)
        # the coverage choice (named option): weighted K-medoids
        sel = select_coverage(pool, wts, k)
        ade_c, fde_c = best_of_selected(pool, sel, fut)
        errs.update(distinct_ade=ade_d, distinct_fde=fde_d, coverage_ade=ade_c, coverage_fde=fde_c)
        for name, P, okk in (("most_probable_distinct", dp.paths, ok),
                             ("coverage", pool.paths[rows_n, np.maximum(sel, 0)], sel >= 0)):
            e = np.where(okk[:, :, None], np.linalg.norm(P - fut[:, None], axis=-1), np.inf)  # (N, k, Q)
            per_la[f"{name}_best_ade_path"] = (e[np.arange(N), np.argmin(e.mean(-1), axis=1)].mean(0)
                                               / 1000.0).tolist()

        def shares(idx):
            src_ = pool.source[rows_n, np.maximum(idx, 0)][idx >= 0]
            return {s_: float(v) for s_, v in pd.Series(np.array(SOURCES)[src_]).value_counts(normalize=True).items()}

        common = {"pool_p_min": float(pool_p_min), "faa_candidates": faa_model is not None,
                  "mean_candidates": float(pool.valid.sum(1).mean())}
        res["most_probable_distinct"] = {
            "minADE5_km": float(ade_d.mean() / 1000.0), "minFDE5_km": float(fde_d.mean() / 1000.0),
            "resolution_m": d_res, "representative": "mode (the most probable merged candidate)",
            "mean_probability_of_the_k_paths": float(dp.probability.sum(1).mean()),
            "mean_candidates_merged": float(dp.n_merged[ok].mean()),
            "selected_source_share": shares(dp.index),
            "at_resolution_0": {"minADE5_km": float(ade_0.mean() / 1000.0),
                                "minFDE5_km": float(fde_0.mean() / 1000.0),
                                "mean_probability_of_the_k_paths": float(dp0.probability.sum(1).mean())},
            **common, "source_weights": sw_dict}
        res["coverage"] = {"minADE5_km": float(ade_c.mean() / 1000.0), "minFDE5_km": float(fde_c.mean() / 1000.0),
                           "selected_source_share": shares(sel), **common, "source_weights": sw_dict}
        res["coverage_minADE5_km"], res["coverage_minFDE5_km"] = res["coverage"]["minADE5_km"], \
            res["coverage"]["minFDE5_km"]
        keys["regime"] = np.array(REGIMES)[regime]
        res["path_set"] = "coverage" if headline == "coverage" else "most_probable_distinct"
        res["minADE5_km"], res["minFDE5_km"] = res[res["path_set"]]["minADE5_km"], res[res["path_set"]]["minFDE5_km"]
        if headline == "coverage":
            scored, sprob = pool.paths[rows_n, np.maximum(sel, 0)], wts[rows_n, np.maximum(sel, 0)]
            sidx = sel
        else:
            scored, sprob, sidx = dp.paths, dp.probability, dp.index
        rows = []
        for i in sample:
            for j, c in enumerate(sidx[i]):
                if c >= 0:
                    rows.append(pd.DataFrame({"window": i, "path": j, "lookahead_s": la,
                                              "east_m": scored[i, j, :, 0], "north_m": scored[i, j, :, 1],
                                              "alt_m": scored[i, j, :, 2], "path_probability": sprob[i, j],
                                              "source": SOURCES[pool.source[i, c]]}))
        raw_paths = pd.concat(rows, ignore_index=True).assign(source_set=res["path_set"])
    else:
        res["minADE5_km"], res["minFDE5_km"] = most_probable["minADE5_km"], most_probable["minFDE5_km"]
        res["path_set"] = "most_probable"
    res["ratio_cv_to_model"] = {"ADE": res["constant_velocity_ADE_km"] / res["minADE5_km"],
                                "FDE_120s": res["constant_velocity_FDE_km"] / res["minFDE5_km"]}
    res["per_lookahead_km"] = per_la
    res["mean_paths_used"] = most_probable["mean_paths_used"]
    res["share_windows_with_intent_paths"] = most_probable["share_windows_with_intent_paths"]
    res["breakdown_km"] = {name: _breakdown(key, **errs) for name, key in keys.items()}
    if streaming:
        pr2 = predict_reports(model, r, estimator_config=config, p_min=p_min, lookahead_s=la, every=STREAMING_EVERY,
                              p_cl_min=p_cl_min, tau_cl=tau_cl)
        key = pd.MultiIndex.from_arrays([w["flight_id"].astype(str), w["t0"].to_numpy(float)])
        pr2 = pr2.set_index(["flight_id", "t"])
        pr2 = pr2[pr2.index.isin(key)].reset_index()
        if len(pr2):
            wid = pd.Series(np.arange(N), index=key)
            pr2["window"] = wid.reindex(pd.MultiIndex.from_arrays([pr2["flight_id"], pr2["t"]])).to_numpy(np.int64)
            a2, f2, _ = _best_of_k(pr2, fut, k)
            res["streaming"] = {"minADE5_km": float(a2.mean() / 1000.0), "minFDE5_km": float(f2.mean() / 1000.0),
                                "n_windows": int(len(a2)), "path_set": "most_probable",
                                "input": "the tracker streamed over the whole test flight (history before the window)"}
    return {"trajair_protocol": res}, {"windows": w, "obs": obs, "fut": fut, "cv": cv, "paths": raw_paths}


def _sorted_paths(paths: pd.DataFrame, k: int):
    Q = len(PROTOCOL_LOOKAHEAD_S)
    p = paths.sort_values(["window", "path_probability", "path", "lookahead_s"],
                          ascending=[True, False, True, True], kind="stable")
    pos = p[["east_m", "north_m", "alt_m"]].to_numpy(float).reshape(-1, Q, 3)
    win = p["window"].to_numpy()[::Q]
    keep = pd.Series(win).groupby(win).cumcount().to_numpy() < k
    return pos[keep], win[keep]


def _final_spread(paths: pd.DataFrame, k: int) -> pd.Series:
    """Per window: RMS horizontal distance (m) of the K paths' +120-s points from their centroid."""
    pos, win = _sorted_paths(paths, k)
    df = pd.DataFrame({"w": win, "e": pos[:, -1, 0], "n": pos[:, -1, 1]})
    g = df.groupby("w")
    c = g[["e", "n"]].transform("mean")
    return pd.Series((df["e"] - c["e"]) ** 2 + (df["n"] - c["n"]) ** 2).groupby(win).mean() ** 0.5


def _err_of_best(paths: pd.DataFrame, fut: np.ndarray, k: int, n: int) -> np.ndarray:
    """(n, Q) error (m) per look-ahead of each window's min-ADE path among the K most probable (NaN: none)."""
    pos, win = _sorted_paths(paths, k)
    e = np.linalg.norm(pos - fut[win], axis=-1)
    best = pd.Series(e.mean(1)).groupby(win).idxmin()
    out = np.full((n, e.shape[1]), np.nan)
    out[best.index.to_numpy()] = e[best.to_numpy()]
    return out


# ====================================================================== the command
def _figures(out: Path, model, airport, train, metrics, raw_protocol) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hier_intent.plotting import draw_airport, plot_navigation_model

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    names = []
    plot_navigation_model(model, airport, fig_dir / "navigation_model.png", tracks=train,
                          title="Navigation states learned from TrajAir 7days1/train (KBTP)")
    names.append("navigation_model.png")
    pm = metrics.get("prediction")
    if pm:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        la = np.asarray(pm["lookahead_s"])
        for k, lab in (("state_only", "state only"), ("mode_only", "mode only"),
                       ("learned_pmin_0.05", "learned, p_min 0.05"), ("learned_most_likely", "learned, most likely"),
                       ("unlearned", "FAA pattern (unlearned)")):
            v = pm["rms_error_m"].get(k)
            if v is not None:
                ax.plot(la, np.array(v, float) / 1000.0, label=lab)
        ax.set_xlabel("look-ahead (s)")
        ax.set_ylabel("RMS 3-D error (km)")
        ax.set_title("TrajAir test: RMS error vs look-ahead")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(fig_dir / "error_vs_lookahead.png", dpi=110)
        plt.close(fig)
        names.append("error_vs_lookahead.png")
    if raw_protocol:
        w, obs, fut, cv, pr = (raw_protocol[k] for k in ("windows", "obs", "fut", "cv", "paths"))
        have = np.sort(pr["window"].unique())
        pick = list(have[np.linspace(0, len(have) - 1, min(6, len(have))).astype(int)]) if len(have) else []
        colour = {"intent": "tab:blue", "faa": "tab:purple", "mode_only": "tab:orange"}
        fig, axes = plt.subplots(2, 3, figsize=(13, 8))
        for ax, i in zip(axes.ravel(), pick):
            draw_airport(ax, airport, 1000.0, patterns=False)
            g = pr[pr["window"] == i].sort_values(["path_probability", "path", "lookahead_s"],
                                                  ascending=[False, True, True])
            for j, (p, h) in enumerate(g.groupby("path", sort=False)):
                if j >= PROTOCOL_K:
                    break
                h = h.sort_values("lookahead_s")
                sname = str(h["source"].iloc[0])
                group = {"intent": "intent", "faa": "FAA pattern", "mode_only": "mode-only"}.get(sname, "manoeuvre")
                ax.plot(np.r_[obs[i, -1, 0], h["east_m"]] / 1000, np.r_[obs[i, -1, 1], h["north_m"]] / 1000, "-",
                        color=colour.get(sname, "tab:gray"),
                        alpha=0.4 + 0.6 * min(1.0, float(h["path_probability"].iloc[0])),
                        label=f"predicted: {group}")
            ax.plot(obs[i, :, 0] / 1000, obs[i, :, 1] / 1000, "k-", lw=2, label="observed 11 s")
            ax.plot(np.r_[obs[i, -1, 0], fut[i, :, 0]] / 1000, np.r_[obs[i, -1, 1], fut[i, :, 1]] / 1000, "g.-",
                    label="flown")
            ax.plot(np.r_[obs[i, -1, 0], cv[i, :, 0]] / 1000, np.r_[obs[i, -1, 1], cv[i, :, 1]] / 1000, "r--",
                    label="constant velocity")
            ax.set_aspect("equal")
            ax.set_xlabel("east (km)", fontsize=8)
            ax.set_ylabel("north (km)", fontsize=8)
            ax.set_title(f"window {i}", fontsize=9)
        for ax in axes.ravel()[len(pick):]:
            ax.axis("off")
        for ax in axes.ravel()[:len(pick)]:
            hd, lb = ax.get_legend_handles_labels()
            u = dict(zip(lb, hd))
            ax.legend(u.values(), u.keys(), fontsize=6)
        fig.suptitle(f"TrajAir test windows: the {PROTOCOL_K} scored paths ({pr['source_set'].iloc[0]} set; "
                     "blue intent, "
                     "purple FAA pattern, orange mode-only, grey manoeuvres) vs what was flown")
        fig.tight_layout()
        fig.savefig(fig_dir / "predicted_paths.png", dpi=110)
        plt.close(fig)
        names.append("predicted_paths.png")
    tp = metrics.get("trajair_protocol", {})
    pl = tp.get("per_lookahead_km")
    if pl:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for k, lab in (("constant_velocity", "constant velocity"),
                       ("most_probable_best_ade_path",
                        f"{PROTOCOL_K} most probable intent paths, tracker (min-ADE path)"),
                       ("most_probable_distinct_best_ade_path",
                        f"{PROTOCOL_K} most probable distinct paths, mixture (min-ADE path)"),
                       ("coverage_best_ade_path", f"{PROTOCOL_K} paths chosen for coverage (min-ADE path)")):
            if k in pl:
                ax.plot(pl["lookahead_s"], pl[k], "o-", label=lab)
        ax.set_xlabel("look-ahead (s)")
        ax.set_ylabel("mean 3-D error (km)")
        ax.set_title("TrajAirNet protocol on the test windows")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(fig_dir / "protocol_error_vs_lookahead.png", dpi=110)
        plt.close(fig)
        names.append("protocol_error_vs_lookahead.png")
    return names


def _fmt(v, d=3):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"


def targets(m: dict) -> list[dict]:
    """The issue's targets (issue 7, "Must show") against the measured metrics: one dict per
    target, ``name``, ``value``, ``target``, ``met`` (bool, or None when not measurable)."""
    tp = m.get("trajair_protocol", {})
    rms = m.get("prediction", {}).get("rms_error_m", {})
    la = np.asarray(m.get("prediction", {}).get("lookahead_s", []), float)
    fin = lambda v: v is not None and np.isfinite(v)  # noqa: E731
    ade, fde = tp.get("minADE5_km"), tp.get("minFDE5_km")
    cvf = tp.get("constant_velocity_FDE_km")
    ratio = cvf / fde if fin(cvf) and fin(fde) and fde > 0 else None
    out = [{"name": "minADE5 (km)", "value": ade, "target": "≤ 0.70 (TrajAirNet, 7days1)",
            "met": bool(ade <= 0.70) if fin(ade) else None},
           {"name": "constant velocity FDE / minFDE5 at 120 s", "value": ratio, "target": "≥ 2",
            "met": bool(ratio >= 2.0) if ratio is not None else None}]
    if "learned_pmin_0.05" in rms and "state_only" in rms and la.size:
        sel = la > 60.0
        lr, so = np.asarray(rms["learned_pmin_0.05"], float)[sel], np.asarray(rms["state_only"], float)[sel]
        ok = np.isfinite(lr) & np.isfinite(so)
        out.append({"name": "RMS: learned (p_min 0.05) < state-only at every look-ahead > 60 s",
                    "value": float(np.mean(lr[ok] < so[ok])) if ok.any() else None, "target": "share 1.0",
                    "met": bool(np.all(lr[ok] < so[ok])) if ok.any() else None})
    if "learned_pmin_0.05" in rms and "unlearned" in rms and la.size:
        sel = la > 60.0
        lr, un = np.asarray(rms["learned_pmin_0.05"], float)[sel], np.asarray(rms["unlearned"], float)[sel]
        ok = np.isfinite(lr) & np.isfinite(un)
        out.append({"name": "RMS: learned (p_min 0.05) < FAA pattern (unlearned) at every look-ahead > 60 s",
                    "value": float(np.mean(lr[ok] < un[ok])) if ok.any() else None,
                    "target": "share 1.0 (not an issue target)",
                    "met": bool(np.all(lr[ok] < un[ok])) if ok.any() else None})
    rw = m.get("runway_from_wind_accuracy")
    out.append({"name": "runway_from_wind_accuracy", "value": rw, "target": "≥ 0.9",
                "met": bool(rw >= 0.9) if fin(rw) else None})
    return out


def _report(out: Path, data, m: dict, figs: list[str], seconds: float) -> None:
    tp = m.get("trajair_protocol", {})
    pm = m.get("prediction", {})
    cl = m.get("classifier", {})
    rt = m["runway"]["test"]
    word = {True: "**met**", False: "**MISSED**", None: "not measurable here"}
    lines = [
        "# hier-intent on TrajAir (KBTP)", "",
        f"Data: `{data}` (learn on `train/`, evaluate on `test/`). Run time {seconds:.0f} s.", "",
        "Data credit: TrajAir dataset, AirLab, Carnegie Mellon University — J. Patrikar, B. Moon, J. Oh, "
        "S. Scherer, \"Predicting Like A Pilot: Dataset and Method to Predict Socially-Aware Aircraft "
        "Trajectories in Non-Towered Terminal Airspace\", ICRA 2022. Licence CC BY 4.0, DOI 10.1184/R1/14866251.", "",
        "## Targets (issue 7)", "", "| target | measured | required | |", "|---|---|---|---|"]
    for t in targets(m):
        lines.append(f"| {t['name']} | {_fmt(t['value'])} | {t['target']} | {word[t['met']]} |")
    ccl = cl.get("tpr_at_fpr_0.05")
    lines += ["", f"Classifier (not a numeric target): TPR at FPR ≤ 0.05 = {_fmt(ccl)} — poor separation of "
              "transits from pattern traffic (see below).", "",
              "## Measurement noise (fitted to the resampled positions)", "",
              f"σ from second differences of 1-s positions (var Δ²x = 6σ², top 1% trimmed): "
              f"east {_fmt(m['noise']['east_m'], 2)} m, north {_fmt(m['noise']['north_m'], 2)} m, "
              f"altitude {_fmt(m['noise']['alt_m'], 2)} m; estimator σ_p = "
              f"{_fmt(m['noise']['estimator_sd_h_m'], 2)} m, "
              f"σ_z = {_fmt(m['noise']['estimator_sd_v_m'], 2)} m.", "",
              "## Navigation model", "",
              f"{m['navigation_model']['n_states']} states, branching factor "
              f"{_fmt(m['navigation_model']['branching_factor'], 2)}, from {m['data']['train_flights']} "
              "train flights.", "",
              "## Runway in use from the wind", "",
              f"`runway_from_wind_accuracy` = {_fmt(m['runway_from_wind_accuracy'])} on {rt['n_flights']} test "
              f"flights with a take-off/landing roll. Rule: into the day's first non-calm wind, then kept until the "
              f"tailwind exceeds {_fmt(rt.get('tailwind_limit_mps'), 2)} m/s (5 kt, ICAO Doc 4444 7.2.2); calm "
              f"before that → {rt['calm_runway']}. Windy flights {_fmt(rt['accuracy_windy'])}, calm ({rt['n_calm']}) "
              f"{_fmt(rt['accuracy_calm'])}, light wind ≤ 5 kt ({rt.get('n_light_wind')}) "
              f"{_fmt(rt.get('accuracy_light_wind'))}, stronger ({rt.get('n_strong_wind')}) "
              f"{_fmt(rt.get('accuracy_strong_wind'))}. Without persistence (each flight's own wind, calm → "
              f"{rt['calm_runway']}): {_fmt(rt.get('accuracy_no_persistence'))}. Train split "
              f"{_fmt(m['runway']['train']['accuracy'])}. Sensitivity to the tailwind limit (m/s → test / train "
              "accuracy; not used to choose it): " + ", ".join(
                  f"{k}: {_fmt(v)} / {_fmt(m['runway']['train'].get('accuracy_by_tailwind_limit', {}).get(k))}"
                  for k, v in rt.get("accuracy_by_tailwind_limit", {}).items()) + ".", "",
              "## TrajAirNet protocol (observe 11 s, predict 120 s at 10 s, 3-D km, best of 5)", "",
              "| path set | minADE5 (km) | minFDE5 (km) |", "|---|---|---|"]
    head = {"most_probable_distinct": "", "coverage": ""}
    if tp.get("path_set") in head:
        head[tp["path_set"]] = " (**headline**)"
    if "most_probable_distinct" in tp:
        dd = tp["most_probable_distinct"]
        lines.append(f"| 5 most probable distinct paths of the predictive mixture (resolution "
                     f"{dd['resolution_m']:g} m){head['most_probable_distinct']} | {_fmt(dd['minADE5_km'])} | "
                     f"{_fmt(dd['minFDE5_km'])} |")
        z0 = dd["at_resolution_0"]
        lines.append(f"| 5 most probable candidates of the mixture (no merging, d = 0) | {_fmt(z0['minADE5_km'])} | "
                     f"{_fmt(z0['minFDE5_km'])} |")
    if "coverage" in tp:
        c = tp["coverage"]
        lines.append(f"| 5 paths chosen for coverage from the mixture (weighted K-medoids; not \"most probable\")"
                     f"{head['coverage']} | {_fmt(c['minADE5_km'])} | {_fmt(c['minFDE5_km'])} |")
    if "most_probable" in tp:
        mp = tp["most_probable"]
        lines.append(f"| 5 most probable intent paths of the learned model's tracker alone (p_min {mp['p_min']:g}) | "
                     f"{_fmt(mp['minADE5_km'])} | {_fmt(mp['minFDE5_km'])} |")
    if "streaming" in tp:
        s_ = tp["streaming"]
        lines.append(f"| most probable, tracker streamed over the whole flight (not the protocol's input; "
                     f"{s_['n_windows']} windows) | {_fmt(s_['minADE5_km'])} | {_fmt(s_['minFDE5_km'])} |")
    lines += [f"| constant velocity | {_fmt(tp.get('constant_velocity_ADE_km'))} | "
              f"{_fmt(tp.get('constant_velocity_FDE_km'))} |", "",
              f"{tp.get('n_windows', 0)} windows (start every {tp.get('window_stride_s', 1)} s). "
              "TrajAirNet's published 7days1 minADE5 ≈ 0.70 km.", ""]
    if "coverage" in tp:
        c = tp["coverage"]
        sw = c["source_weights"]
        lines += [f"Candidate pool: {c['mean_candidates']:.1f} paths per window on average (intent p_min "
                  f"{c['pool_p_min']:g}, FAA pattern, mode-only, manoeuvres); source weights π fitted by EM on "
                  f"{sw['n_windows']} training windows: " + ", ".join(f"{k} {v:.3f}" for k, v in sw["pi"].items()) +
                  ". Share of the coverage set's paths by source: " +
                  ", ".join(f"{k} {v:.2f}" for k, v in c["selected_source_share"].items()) + ".", ""]
    if "most_probable_distinct" in tp:
        dd = tp["most_probable_distinct"]
        ch_ = dd["source_weights"].get("resolution_choice_minADE_km", {})
        lines += [f"Most probable distinct paths: candidates closer than d (mean 3-D separation over the 12 points) "
                  f"are one path whose probability is their summed mixture weight; the 5 of largest probability are "
                  f"scored (each the most probable candidate it merges). d = {dd['resolution_m']:g} m, chosen on the "
                  "training windows (2-fold cross-fitting over flights; minADE5 km by d: " +
                  ", ".join(f"{k} m {v:.3f}" for k, v in ch_.items()) + "). The 5 paths hold "
                  f"{dd['mean_probability_of_the_k_paths']:.2f} of the mixture's probability on average "
                  f"({dd['at_resolution_0']['mean_probability_of_the_k_paths']:.2f} without merging), "
                  f"{dd['mean_candidates_merged']:.1f} candidates each. Share by source: " +
                  ", ".join(f"{k} {v:.2f}" for k, v in dd["selected_source_share"].items()) + ".", ""]
    pl = tp.get("per_lookahead_km")
    if pl:
        keys = [k for k in ("constant_velocity", "most_probable_best_ade_path", "most_probable_distinct_best_ade_path",
                            "coverage_best_ade_path") if k in pl]
        lines += ["Mean 3-D error (km) by look-ahead (the min-ADE path of each set):", "",
                  "| look-ahead (s) | " + " | ".join(f"{v:g}" for v in pl["lookahead_s"]) + " |",
                  "|---|" + "---|" * len(pl["lookahead_s"])]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(_fmt(v) for v in pl[k]) + " |")
        lines.append("")
    for name, tab in tp.get("breakdown_km", {}).items():
        cols = list(next(iter(tab.values())).keys()) if tab else []
        lines += [f"Breakdown by {name} (km):", "", "| " + name + " | " + " | ".join(cols) + " |",
                  "|---|" + "---|" * len(cols)]
        for key, row in tab.items():
            lines.append(f"| {key} | " + " | ".join(str(int(row[c_])) if c_ == "n_windows" else _fmt(row[c_])
                                                     for c_ in cols) + " |")
        lines.append("")
    rc = m.get("runway_conditioned")
    if rc:
        t2 = rc["trajair_protocol"]
        lines += ["### With vs without the runway-configuration prior (wind → model per configuration)", "",
                  f"Train flights per configuration {rc['train_flights']}, test {rc['test_flights']}; each test "
                  "flight uses the navigation model (and FAA-pattern candidates) of the runway its wind predicts.", "",
                  "| | minADE5 (km) | minFDE5 (km) | coverage: minADE5 | minFDE5 | tracker's most probable 5: "
                  "minADE5 | minFDE5 | windows |",
                  "|---|---|---|---|---|---|---|---|",
                  f"| without (one model) | {_fmt(tp.get('minADE5_km'))} | {_fmt(tp.get('minFDE5_km'))} | "
                  f"{_fmt(tp.get('coverage_minADE5_km'))} | {_fmt(tp.get('coverage_minFDE5_km'))} | "
                  f"{_fmt(tp.get('most_probable', {}).get('minADE5_km'))} | "
                  f"{_fmt(tp.get('most_probable', {}).get('minFDE5_km'))} | {tp.get('n_windows')} |",
                  f"| with (per configuration) | {_fmt(t2['minADE5_km'])} | {_fmt(t2['minFDE5_km'])} | "
                  f"{_fmt(t2.get('coverage_minADE5_km'))} | {_fmt(t2.get('coverage_minFDE5_km'))} | "
                  f"{_fmt(t2.get('most_probable_minADE5_km'))} | {_fmt(t2.get('most_probable_minFDE5_km'))} | "
                  f"{t2['n_windows']} |", f"Headline path set: {tp.get('path_set')}.", ""]
    if pm:
        la = pm["lookahead_s"]
        sel = [i for i, v in enumerate(la) if v in (0, 30, 60, 120, 180, 240, 300)]
        lines += ["## RMS 3-D error vs look-ahead (m), complying test reports classified complying", "",
                  "| look-ahead (s) | " + " | ".join(str(int(la[i])) for i in sel) + " |",
                  "|---|" + "---|" * len(sel)]
        for k in ("state_only", "mode_only", "learned_pmin_0.05", "learned_most_likely", "unlearned"):
            v = pm["rms_error_m"].get(k)
            if v is not None:
                lines.append(f"| {k} | " + " | ".join(_fmt(v[i], 0) for i in sel) + " |")
        if rc and rc["prediction"]["lookahead_s"] == la:
            for k in ("learned_pmin_0.05", "learned_most_likely"):
                v = rc["prediction"]["rms_error_m"].get(k)
                lines.append(f"| {k}, runway-conditioned | " + " | ".join(_fmt(v[i], 0) for i in sel) + " |")
        lines += ["", f"Scored: {pm['n_scored']} reports of {pm['n_flights']} flights (every {pm['stride']}-th "
                  "report; long look-aheads on the longer flights only). `unlearned` = the FAA-pattern model.", ""]
    if cl:
        ch = cl["chosen"]
        lines += ["## Classifier against the derived labels", "",
                  f"Labels: {m['labels']['test']}. Positive = pattern/arrival/departure, negative = transit; "
                  "ground-only tracks excluded.", "",
                  f"TPR at FPR ≤ 0.05 (τ_cl = 0): {_fmt(cl['tpr_at_fpr_0.05'])}; chosen p_cl_min "
                  f"{ch['p_cl_min']:g}, τ_cl {ch['tau_cl_s']:g} s: TPR {_fmt(ch['tpr'])}, FPR {_fmt(ch['fpr'])} "
                  f"({ch['rule']}); at p_cl_min 1e-4, τ 0: TPR {_fmt(cl['at_p_cl_min_1e-4_tau_0']['tpr'])}, "
                  f"FPR {_fmt(cl['at_p_cl_min_1e-4_tau_0']['fpr'])}.", ""]
    lines += ["## Figures", ""] + [f"![{f}](figures/{f})" for f in figs] + [""]
    (out / "report.md").write_text("\n".join(lines))


def runway_configuration(reports: pd.DataFrame, airport, calm_runway: str, use_rolls: bool) -> pd.Series:
    """Per flight: the runway configuration in use — the runway it rolled on where it has a roll
    and ``use_rolls`` (training: the configuration actually flown), else :func:`runway_from_wind`
    (the wind prior; at test time only this is used, so nothing of the future leaks in)."""
    conf = runway_from_wind(reports, airport, calm_runway)
    if use_rolls:
        used = runway_in_use(reports, airport)
        conf.loc[used.index] = used
    return conf


def _combine_protocol(parts: list[dict]) -> dict:
    """Window-weighted means of the protocol figures of disjoint window sets."""
    n = np.array([p["n_windows"] for p in parts], float)
    out = {"n_windows": int(n.sum())}
    def get(p, k):
        return p.get(k.split(".")[0], {}).get(k.split(".")[1], np.nan) if "." in k else p.get(k, np.nan)

    for k in ("minADE5_km", "minFDE5_km", "constant_velocity_ADE_km", "constant_velocity_FDE_km",
              "most_probable.minADE5_km", "most_probable.minFDE5_km", "coverage.minADE5_km", "coverage.minFDE5_km"):
        v = np.array([get(p, k) if p["n_windows"] else 0.0 for p in parts], float)
        out[k.replace(".", "_")] = float((v * n).sum() / n.sum()) if n.sum() else float("nan")
    out["path_set"] = sorted({p.get("path_set", "most_probable") for p in parts if p["n_windows"]})
    return out


def _conditioned(train, test, airport, calm, cfg, settings, labels, ch, stride, seed, n_clusters, jobs, progress,
                 log, t_start, fit_stride=FIT_STRIDE_S, headline="most_probable_distinct") -> dict:
    """Navigation models learned per runway configuration; test flights use the model of the
    configuration predicted from their wind (issue 7, item 5), and the FAA-pattern candidates of
    that runway only; path-set weights fitted on the configuration's training windows."""
    from hier_intent.faa_pattern import faa_pattern_model

    from .evaluation import PredictionSums, prediction_metrics, run_prediction
    from ..navigation_learner import NavigationModelLearner

    conf_tr = runway_configuration(train, airport, calm, use_rolls=True)
    conf_te = runway_configuration(test, airport, calm, use_rolls=False)
    out = {"train_flights": {k: int(v) for k, v in conf_tr.value_counts().items()},
           "test_flights": {k: int(v) for k, v in conf_te.value_counts().items()}, "models": {}}
    sums = PredictionSums.empty(settings)
    parts = []
    for rw in sorted(conf_te.unique()):
        ids_tr = conf_tr.index[conf_tr == rw]
        ids_te = conf_te.index[conf_te == rw]
        tr = train[train["flight_id"].isin(ids_tr)]
        te = test[test["flight_id"].isin(ids_te)]
        learner = NavigationModelLearner(airport, rng=seed, n_clusters=n_clusters, n_jobs=jobs, progress=progress)
        try:
            learner.fit(tr, description=f"TrajAir train, runway configuration {rw}")
        except ValueError as e:  # too few flights of this configuration: recorded, its windows not scored
            out["models"][rw] = {"skipped": str(e), "train_flights": int(len(ids_tr)), "test_flights": int(len(ids_te))}
            log(f"conditioned model {rw} skipped: {e}")
            continue
        mdl = learner.model_
        out["models"][rw] = {"n_states": int(learner.metrics()["n_states"]), "train_flights": int(len(ids_tr))}
        te_s = te[te["flight_id"].isin(labels.index[labels["operation"] != "ground"])]
        if len(te_s):
            truth = te_s[["flight_id", "t", "east_m", "north_m", "alt_m"]]
            sums.add(run_prediction(mdl, te_s, truth, labels, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                                    unlearned=faa_pattern_model("KBTP"), settings=settings, config=cfg,
                                    n_jobs=jobs, progress=progress))
        faa = faa_pattern_model(airport, runway=rw)
        sw = _fit_weights(mdl, faa, tr, cfg, fit_stride, ch, log, jobs)
        tp, _ = trajairnet_protocol(mdl, te, cfg, stride=stride, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                                    faa_model=faa, source_weights=sw, streaming=False, n_jobs=jobs, headline=headline)
        parts.append(tp["trajair_protocol"])
        out["models"][rw]["protocol"] = {k: v for k, v in tp["trajair_protocol"].items() if k != "per_lookahead_km"}
        log(f"conditioned model {rw}: {out['models'][rw]['n_states']} states, "
            f"{tp['trajair_protocol']['n_windows']} windows ({time.perf_counter() - t_start:.0f} s)")
    out["trajair_protocol"] = _combine_protocol(parts)
    out["prediction"] = prediction_metrics(sums, settings)
    return out


def _fit_weights(model, faa, train, cfg, fit_stride, ch, log, n_jobs=1):
    """Path-set weights on the training windows; None (most-probable set only) when the training
    split has no 131-s window (logged)."""
    try:
        return fit_protocol_weights(model, faa, train, cfg, stride=fit_stride, p_cl_min=ch["p_cl_min"],
                                    tau_cl=ch["tau_cl_s"], n_jobs=n_jobs)
    except ValueError as e:
        log(f"path-set weights not fitted ({e}): most-probable path set only")
        return None


def run_trajair(data, out, *, stride: int = 1, rms_stride: int = 10, n_jobs=None, seed: int = 0, n_clusters="thesis",
                conditioned: bool = True, fit_stride: int = FIT_STRIDE_S, progress: bool = False, log=print,
                headline: str = "most_probable_distinct") -> dict:
    """The whole ``hier-intent trajair`` run (module docstring); returns the metrics dict. ``headline``:
    the path set behind ``minADE5_km`` (:func:`trajairnet_protocol`)."""
    from hier_intent.airports import load_airport
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.inference.extraction import available_cores, estimator_config_for

    from .evaluation import (EvaluationSettings, classifier_metrics, prediction_metrics, record_classification,
                             run_prediction, informed_metrics)
    from ..navigation_learner import NavigationModelLearner

    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    airport = load_airport("KBTP")
    jobs = available_cores() if n_jobs is None else int(n_jobs)
    train, test = read_split(data, "train"), read_split(data, "test")
    log(f"read {train['flight_id'].nunique()} train / {test['flight_id'].nunique()} test flights")
    m: dict = {"data": {"directory": str(data), "train_flights": int(train["flight_id"].nunique()),
                        "test_flights": int(test["flight_id"].nunique()), "train_reports": int(len(train)),
                        "test_reports": int(len(test))}}
    # 1. noise and model
    cfg = estimator_config_for(train)
    nz = noise_by_axis(train)
    nz["estimator_sd_h_m"] = float(np.sqrt(np.mean(cfg.h_meas.white_var)))
    nz["estimator_sd_v_m"] = float(np.sqrt(cfg.v_meas.white_var_m2))
    nz["method"] = "second differences of 1-s positions, var = mean((Δ²x)²)/6, top 1% trimmed (train split)"
    m["noise"] = nz
    learner = NavigationModelLearner(airport, rng=seed, n_clusters=n_clusters, n_jobs=jobs, progress=progress)
    learner.fit(train, description=f"TrajAir {data}/train")
    model = learner.model_
    model.save(out / "model.json")
    m["navigation_model"] = learner.metrics()
    log(f"model: {m['navigation_model']['n_states']} states ({time.perf_counter() - t_start:.0f} s)")
    # 2. runway from wind
    used_train = runway_in_use(train, airport)
    calm = str(used_train.value_counts().idxmax()) if len(used_train) else airport.runway_ends[0].name
    m["runway"] = {"train": runway_wind_accuracy(train, airport, calm),
                   "test": runway_wind_accuracy(test, airport, calm)}
    m["runway_from_wind_accuracy"] = m["runway"]["test"]["accuracy"]
    log(f"runway from wind: {m['runway_from_wind_accuracy']:.3f}")
    # 5. labels and classifier
    labels = track_labels(test, airport)
    m["labels"] = {"test": {k: int(v) for k, v in labels["operation"].value_counts().items()},
                   "train": {k: int(v) for k, v in track_labels(train, airport)["operation"].value_counts().items()}}
    scored_ids = labels.index[labels["operation"] != "ground"]
    test_s = test[test["flight_id"].isin(scored_ids)]
    settings = EvaluationSettings(stride=rms_stride, prediction_p_min=(0.05, 0.2), search_p_min=(0.05,),
                                  duration_p_min=(0.05,))
    rec = record_classification(model, test_s, config=cfg, n_jobs=jobs, progress=progress)
    cl = classifier_metrics(rec, labels, settings)
    cl.pop("roc_full", None)
    m["classifier"] = cl
    log(f"classifier: TPR@FPR0.05 {cl['tpr_at_fpr_0.05']:.3f} ({time.perf_counter() - t_start:.0f} s)")
    # 4. RMS vs look-ahead
    ch = cl["chosen"]
    truth = test_s[["flight_id", "t", "east_m", "north_m", "alt_m"]]

    sums = run_prediction(model, test_s, truth, labels, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                          unlearned=faa_pattern_model("KBTP"), settings=settings, config=cfg, n_jobs=jobs,
                          progress=progress)
    m["prediction"] = prediction_metrics(sums, settings)
    m["informed"] = informed_metrics(sums)
    log(f"prediction done ({time.perf_counter() - t_start:.0f} s)")
    # 3. protocol
    faa = faa_pattern_model(airport)
    sw = _fit_weights(model, faa, train, cfg, fit_stride, ch, log, jobs)
    tp, raw = trajairnet_protocol(model, test, cfg, stride=stride, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                                  faa_model=faa, source_weights=sw, labels=labels, n_jobs=jobs, headline=headline)
    m.update(tp)
    tp0 = m["trajair_protocol"]
    log(f"protocol: {tp0['n_windows']} windows, minADE5 {tp0['minADE5_km']:.3f} km ({tp0['path_set']}; coverage "
        f"{tp0.get('coverage_minADE5_km', float('nan')):.3f}) ({time.perf_counter() - t_start:.0f} s)")
    # issue item 5: runway-configuration prior from the wind → one navigation model per configuration
    if conditioned:
        m["runway_conditioned"] = _conditioned(train, test, airport, calm, cfg, settings, labels, ch, stride, seed,
                                               n_clusters, jobs, progress, log, t_start, fit_stride, headline)
    # 6. outputs
    figs = _figures(out, model, airport, train, m, raw)
    m["targets"] = targets(m)
    m["run_time_s"] = time.perf_counter() - t_start
    (out / "metrics.json").write_text(json.dumps(m, indent=1, default=_json_default))
    _report(out, data, m, figs, m["run_time_s"])
    return m


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.bool_,)):
        return bool(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _cmd_trajair(args) -> str:
    from hier_intent.cli import CLIError

    from .commands import parse_k

    if args.stride < 1 or args.rms_stride < 1:
        raise CLIError("--stride and --rms-stride must be ≥ 1")
    n_clusters = parse_k(args.k)
    try:
        m = run_trajair(args.data, args.out, stride=args.stride, rms_stride=args.rms_stride, n_jobs=args.n_jobs,
                        seed=args.seed, n_clusters=n_clusters, conditioned=not args.unconditioned,
                        progress=not args.quiet, log=(lambda s: None) if args.quiet else print,
                        headline="coverage" if args.path_set == "coverage" else "most_probable_distinct")
    except (ValueError, FileNotFoundError) as e:
        raise CLIError(str(e)) from e
    tp = m["trajair_protocol"]
    if tp["n_windows"] == 0:
        return (f"TrajAir: no protocol window of 131 s in the test split; runway from wind "
                f"{m['runway_from_wind_accuracy']:.3f} → {Path(args.out) / 'report.md'}")
    cov = (f"; coverage set {tp['coverage_minADE5_km']:.3f} / {tp['coverage_minFDE5_km']:.3f}"
           if "coverage_minADE5_km" in tp else "")
    return (f"TrajAir: minADE5 {tp['minADE5_km']:.3f} km / minFDE5 {tp['minFDE5_km']:.3f} km ({tp['path_set']}{cov}; "
            f"constant velocity "
            f"{tp['constant_velocity_ADE_km']:.3f} / {tp['constant_velocity_FDE_km']:.3f}) on {tp['n_windows']} "
            f"windows; runway from wind {m['runway_from_wind_accuracy']:.3f} → {Path(args.out) / 'report.md'}")


def register(subparsers) -> None:
    """Add ``trajair`` to the ``hier-intent`` argument parser."""
    p = subparsers.add_parser("trajair", help="learn on DIR/train and evaluate on DIR/test of a TrajAir split")
    p.add_argument("--data", required=True, help="TrajAir split directory with train/ and test/")
    p.add_argument("--out", required=True, help="output directory (report.md, metrics.json, figures/)")
    p.add_argument("--stride", type=int, default=1, help="protocol windows start every S s (default 1: the protocol)")
    p.add_argument("--rms-stride", type=int, default=10, help="RMS vs look-ahead scored every N-th report (10)")
    p.add_argument("--n-jobs", type=int, default=None, help="worker processes (default every core)")
    p.add_argument("--seed", type=int, default=0, help="seed of k-means (default 0)")
    p.add_argument("--k", default="thesis", help="clusters per kind: thesis (11/7/6), auto or CT,CD,CH")
    p.add_argument("--unconditioned", action="store_true",
                   help="skip the per-runway-configuration models (the wind prior; issue 7 item 5)")
    p.add_argument("--path-set", choices=("most-probable", "coverage"), default="most-probable",
                   help="path set behind minADE5: the 5 most probable distinct paths of the predictive mixture "
                        "(default, the protocol) or the 5 chosen for coverage; both are always reported")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_trajair)
