"""Real ADS-B data at Butler (KBTP) from TrajAir: ``hier-intent trajair`` (issue 7, ``docs/trajair.md``).

``hier-intent trajair --data DIR --out OUT [--stride S] [--n-jobs N] [--seed S]`` learns a
navigation model on ``DIR/train`` and evaluates it on ``DIR/test`` of any TrajAir-format split
(nothing here depends on file names or counts), writing ``OUT/report.md``, ``OUT/metrics.json``
and ``OUT/figures/*.png``. Pipeline (the same code as simulation):

1. :func:`hier_intent.io.read_trajair` (ENU, altitude above the field from aircraft on the
   ground) → :func:`inference.extraction.estimator_config_for` (position-only, white noise,
   σ fitted from second differences of the 1-s positions; :func:`noise_by_axis` gives the same
   estimate per axis) → :class:`learning.navigation_learner.NavigationModelLearner` (MCPs →
   k-means → Baum–Welch).
2. :func:`runway_in_use` (runway flown, from take-off / landing rolls) and
   :func:`runway_from_wind` (08 when the along-runway wind component < −calm, 26 when > calm,
   else the most common runway of the training split) → ``runway_from_wind_accuracy``.
3. :func:`protocol_windows` + :func:`trajairnet_protocol`: observe 11 s, predict 120 s at 10 s,
   3-D km, ADE over 12 points, FDE at 120 s, best of the 5 most probable paths, beside constant
   velocity on the same windows.
4. RMS vs look-ahead (:func:`learning.evaluation.run_prediction`, truth = the test reports).
5. :func:`track_labels` (pattern / arrival / departure / transit / ground) and classifier rates
   (:func:`learning.evaluation.classifier_metrics`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["register", "read_split", "noise_by_axis", "runway_axis", "runway_in_use", "runway_from_wind",
           "runway_wind_accuracy", "track_labels", "protocol_windows", "trajairnet_protocol",
           "constant_velocity", "run_trajair", "PROTOCOL_OBS_S", "PROTOCOL_LOOKAHEAD_S"]

#: TrajAirNet protocol: observed seconds (11 reports at 1 s: t0 − 10 … t0).
PROTOCOL_OBS_S = 10.0
#: TrajAirNet protocol: predicted points (s after the last observation).
PROTOCOL_LOOKAHEAD_S = tuple(float(v) for v in np.arange(10.0, 121.0, 10.0))
#: Best of K most probable paths.
PROTOCOL_K = 5
#: Streaming variant: predictions written every N-th report of a flight (windows whose last
#: observation falls there are scored).
STREAMING_EVERY = 10
#: |along-runway wind| below this (m/s) counts as calm.
CALM_WIND_MPS = 0.5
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
    :func:`inference.extraction.estimator_config_for`, here per axis.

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


def runway_from_wind(reports: pd.DataFrame, airport, calm_runway: str, calm_mps: float = CALM_WIND_MPS,
                     persistence: bool = True) -> pd.Series:
    """Runway configuration predicted from the METAR wind columns (a prior on the runway in use).

    Land into the wind: along-runway component (median over the flight) < −``calm_mps`` (air
    moving from the second threshold toward the first) → first end (08), > ``calm_mps`` →
    second end (26). Calm flights: with ``persistence``, the configuration of the last non-calm
    wind reported earlier the same recording day (the wind columns of every aircraft of the
    table; :func:`hier_intent.io.trajair_day_index`) — the runway stays in use when the wind
    drops; otherwise (or with no such report) ``calm_runway`` (the training data's most common).
    """
    from hier_intent.io import trajair_day_index

    w = _wind_along(reports, airport)
    a, b = airport.runway_ends[0].name, airport.runway_ends[1].name
    w_eff = w.copy()
    if persistence and "scene" in reports.columns:
        _, u, _ = runway_axis(airport)
        day_of = trajair_day_index(reports["scene"].to_numpy(), reports["t"].to_numpy(float))
        day = reports["scene"].map(day_of).to_numpy()
        wa = reports["wind_east_mps"].to_numpy(float) * u[0] + reports["wind_north_mps"].to_numpy(float) * u[1]
        tt = reports["t"].to_numpy(float)
        fid = reports["flight_id"].astype(str).to_numpy()
        windy = np.abs(wa) > calm_mps
        ser = pd.DataFrame({"day": day[windy], "t": tt[windy], "w": wa[windy]}).sort_values(["day", "t"])
        f_day = pd.Series(day).groupby(fid).first()
        f_end = pd.Series(tt).groupby(fid).max()
        for f in w.index[np.abs(w.to_numpy()) <= calm_mps]:
            s_ = ser[(ser["day"] == f_day[f]) & (ser["t"] <= f_end[f])]
            if len(s_):
                w_eff[f] = s_["w"].iloc[-1]
    v = w_eff.to_numpy()
    return pd.Series(np.where(v < -calm_mps, a, np.where(v > calm_mps, b, calm_runway)), index=w.index, dtype=object)


def runway_wind_accuracy(reports: pd.DataFrame, airport, calm_runway: str) -> dict:
    """Accuracy of :func:`runway_from_wind` against :func:`runway_in_use` (flights with a roll):
    ``accuracy`` (with persistence), ``accuracy_calm_to_most_common`` (calm → ``calm_runway``)."""
    used = runway_in_use(reports, airport)
    pred = runway_from_wind(reports, airport, calm_runway).reindex(used.index)
    pred0 = runway_from_wind(reports, airport, calm_runway, persistence=False).reindex(used.index)
    ok = pred.to_numpy() == used.to_numpy()
    ok0 = pred0.to_numpy() == used.to_numpy()
    w = _wind_along(reports, airport).reindex(used.index).to_numpy()
    calm = np.abs(w) <= CALM_WIND_MPS
    acc = lambda x: float(x.mean()) if len(x) else float("nan")  # noqa: E731
    return {"accuracy": acc(ok), "accuracy_calm_to_most_common": acc(ok0), "n_flights": int(len(ok)),
            "n_calm": int(calm.sum()), "accuracy_windy": acc(ok[~calm]), "accuracy_calm": acc(ok[calm]),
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


def trajairnet_protocol(model, test: pd.DataFrame, config, *, stride: int = 1, p_min: float = 0.05,
                        p_cl_min: float = 1e-4, tau_cl: float = 10.0, k: int = PROTOCOL_K,
                        chunk: int = 5000) -> tuple[dict, dict]:
    """The TrajAirNet protocol on a test split (module docstring, item 3).

    Two runs of the tracker on the same windows: ``strict`` — a fresh tracker sees only the 11
    observed reports of each window (the protocol); ``streaming`` — the tracker runs over the
    whole test flight as it would online and its prediction at the window's last observation is
    scored (it has seen the track before the window, so this is *not* the protocol's input).
    Predicted paths: the ``k`` most probable (path probability) of the report; an aircraft without
    a path contributes its single mode-only prediction.

    Returns
    -------
    metrics : dict
        ``trajair_protocol`` (INTERFACES keys from the strict run + extras).
    raw : dict
        ``windows``, ``obs``, ``fut``, ``cv``, strict path predictions (for figures).
    """
    from inference.tracker import predict_reports

    la = np.asarray(PROTOCOL_LOOKAHEAD_S)
    w = protocol_windows(test, stride=stride)
    if len(w) == 0:  # reported, not an error: a short test split has no protocol window
        nan = float("nan")
        return {"trajair_protocol": {"minADE5_km": nan, "minFDE5_km": nan, "constant_velocity_ADE_km": nan,
                                     "constant_velocity_FDE_km": nan, "n_windows": 0, "window_stride_s": int(stride),
                                     "k": int(k)}}, {}
    r, obs, fut = _window_arrays(w)
    n_obs = w.attrs["n_obs"]
    cv = constant_velocity(obs, la)
    cv_err = np.linalg.norm(cv - fut, axis=-1)
    # strict: every window a separate 11-report "flight", in chunks of windows (bounded memory)
    st = w["start"].to_numpy(np.int64)
    cols = ["t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"]
    ade_parts, fde_parts, np_parts, src_parts, keep = [], [], [], [], []
    sample = set(np.linspace(0, len(w) - 1, min(60, len(w))).astype(int).tolist())
    for c0 in range(0, len(w), chunk):
        ids = np.arange(c0, min(c0 + chunk, len(w)))
        rows = (st[ids, None] + np.arange(n_obs)[None, :]).ravel()
        sub = r.iloc[rows][cols].copy()
        sub["flight_id"] = np.repeat([f"w{i:08d}" for i in ids], n_obs)
        pr = predict_reports(model, sub, estimator_config=config, p_min=p_min, lookahead_s=la, every=n_obs - 1,
                             p_cl_min=p_cl_min, tau_cl=tau_cl)
        pr = pr.loc[pr["report_index"] == n_obs - 1, ["flight_id", "path", "lookahead_s", "east_m", "north_m",
                                                      "alt_m", "path_probability", "source"]]
        pr["window"] = pr["flight_id"].str[1:].astype(np.int64)
        a, f_, n_ = _best_of_k(pr, fut, k)
        ade_parts.append(a)
        fde_parts.append(f_)
        np_parts.append(n_)
        src_parts.append(pr.groupby("window")["source"].first())
        keep.append(pr[pr["window"].isin(sample)])
    ade, fde, npth = pd.concat(ade_parts), pd.concat(fde_parts), pd.concat(np_parts)
    src = pd.concat(src_parts)
    pr = pd.concat(keep, ignore_index=True)
    # streaming: predictions at every report of the test flights, matched to windows by (flight, t0)
    pr2 = predict_reports(model, r, estimator_config=config, p_min=p_min, lookahead_s=la, every=STREAMING_EVERY,
                          p_cl_min=p_cl_min, tau_cl=tau_cl)
    res = {"minADE5_km": float(ade.reindex(range(len(w))).mean() / 1000.0),
           "minFDE5_km": float(fde.reindex(range(len(w))).mean() / 1000.0),
           "constant_velocity_ADE_km": float(cv_err.mean() / 1000.0),
           "constant_velocity_FDE_km": float(cv_err[:, -1].mean() / 1000.0),
           "n_windows": int(len(w)), "window_stride_s": int(stride), "k": int(k),
           "windows_with_missing_prediction": int(len(w) - len(ade)),
           "mean_paths_used": float(npth.mean()),
           "share_windows_with_intent_paths": float((src == "intent").mean()),
           "per_lookahead_km": {"lookahead_s": la.tolist(),
                                "constant_velocity": (cv_err.mean(axis=0) / 1000.0).tolist()},
           "input": "strict: a fresh tracker per window sees only the 11 observed reports"}
    if len(pr2):
        key = pd.MultiIndex.from_arrays([w["flight_id"].astype(str), w["t0"].to_numpy(float)])
        pr2 = pr2.set_index(["flight_id", "t"])
        pr2 = pr2[pr2.index.isin(key)].reset_index()
        wid = pd.Series(np.arange(len(w)), index=key)
        pr2["window"] = wid.reindex(pd.MultiIndex.from_arrays([pr2["flight_id"], pr2["t"]])).to_numpy(np.int64)
        a2, f2, _ = _best_of_k(pr2, fut, k)
        res["streaming"] = {"minADE5_km": float(a2.mean() / 1000.0), "minFDE5_km": float(f2.mean() / 1000.0),
                            "n_windows": int(len(a2)),
                            "input": "the tracker streamed over the whole test flight (history before the window)"}
    return {"trajair_protocol": res}, {"windows": w, "obs": obs, "fut": fut, "cv": cv, "paths": pr}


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
        intent_w = pr.loc[pr["source"] == "intent", "window"].unique()
        pick = list(intent_w[np.linspace(0, len(intent_w) - 1, min(6, len(intent_w))).astype(int)]) \
            if len(intent_w) else list(range(min(6, len(w))))
        fig, axes = plt.subplots(2, 3, figsize=(13, 8))
        for ax, i in zip(axes.ravel(), pick):
            draw_airport(ax, airport, 1000.0, patterns=False)
            g = pr[pr["window"] == i].sort_values(["path_probability", "path", "lookahead_s"],
                                                  ascending=[False, True, True])
            for j, (p, h) in enumerate(g.groupby("path", sort=False)):
                if j >= PROTOCOL_K:
                    break
                h = h.sort_values("lookahead_s")
                ax.plot(np.r_[obs[i, -1, 0], h["east_m"]] / 1000, np.r_[obs[i, -1, 1], h["north_m"]] / 1000, "-",
                        color="tab:blue", alpha=0.3 + 0.7 * float(h["path_probability"].iloc[0]),
                        label="predicted (top 5)" if j == 0 else None)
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
        axes.ravel()[0].legend(fontsize=7)
        fig.suptitle("TrajAir test windows: predicted paths (120 s) vs what was flown")
        fig.tight_layout()
        fig.savefig(fig_dir / "predicted_paths.png", dpi=110)
        plt.close(fig)
        names.append("predicted_paths.png")
    return names


def _fmt(v, d=3):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"


def _report(out: Path, data, m: dict, figs: list[str], seconds: float) -> None:
    tp = m.get("trajair_protocol", {})
    pm = m.get("prediction", {})
    cl = m.get("classifier", {})
    lines = [
        "# hier-intent on TrajAir (KBTP)", "",
        f"Data: `{data}` (learn on `train/`, evaluate on `test/`). Run time {seconds:.0f} s.", "",
        "Data credit: TrajAir dataset, AirLab, Carnegie Mellon University — J. Patrikar, B. Moon, J. Oh, "
        "S. Scherer, \"Predicting Like A Pilot: Dataset and Method to Predict Socially-Aware Aircraft "
        "Trajectories in Non-Towered Terminal Airspace\", ICRA 2022. Licence CC BY 4.0, DOI 10.1184/R1/14866251.", "",
        "## Measurement noise (fitted to the resampled positions)", "",
        f"σ from second differences of 1-s positions (var Δ²x = 6σ², top 1% trimmed): "
        f"east {_fmt(m['noise']['east_m'], 2)} m, north {_fmt(m['noise']['north_m'], 2)} m, "
        f"altitude {_fmt(m['noise']['alt_m'], 2)} m; estimator σ_p = {_fmt(m['noise']['estimator_sd_h_m'], 2)} m, "
        f"σ_z = {_fmt(m['noise']['estimator_sd_v_m'], 2)} m.", "",
        "## Navigation model", "",
        f"{m['navigation_model']['n_states']} states, branching factor "
        f"{_fmt(m['navigation_model']['branching_factor'], 2)}, from {m['data']['train_flights']} train flights.", "",
        "## Runway in use from the wind", "",
        f"`runway_from_wind_accuracy` = {_fmt(m['runway_from_wind_accuracy'])} on "
        f"{m['runway']['test']['n_flights']} test flights with a take-off/landing roll "
        f"(windy flights {_fmt(m['runway']['test']['accuracy_windy'])}, calm "
        f"({m['runway']['test']['n_calm']}) {_fmt(m['runway']['test']['accuracy_calm'])} by persistence of the day's "
        f"last non-calm wind; calm → most common runway ({m['runway']['test']['calm_runway']}) instead: "
        f"{_fmt(m['runway']['test']['accuracy_calm_to_most_common'])}; train split "
        f"{_fmt(m['runway']['train']['accuracy'])}).", "",
        "## TrajAirNet protocol (observe 11 s, predict 120 s at 10 s, 3-D km, best of 5)", "",
        "| | ADE (km) | FDE (km) |", "|---|---|---|",
        f"| learned model, minADE5/minFDE5 | {_fmt(tp.get('minADE5_km'))} | {_fmt(tp.get('minFDE5_km'))} |",
    ]
    if "streaming" in tp:
        s = tp["streaming"]
        lines.append(f"| learned model, tracker streamed over the whole flight (not the protocol's input) | "
                     f"{_fmt(s['minADE5_km'])} | {_fmt(s['minFDE5_km'])} |")
    lines += [f"| constant velocity | {_fmt(tp.get('constant_velocity_ADE_km'))} | "
              f"{_fmt(tp.get('constant_velocity_FDE_km'))} |", "",
              f"{tp.get('n_windows', 0)} windows (start every {tp.get('window_stride_s', 1)} s). "
              "TrajAirNet's published 7days1 minADE5 ≈ 0.70 km.", ""]
    rc = m.get("runway_conditioned")
    if rc:
        t2 = rc["trajair_protocol"]
        lines += ["### With the runway-configuration prior (one model per configuration, chosen by the wind)", "",
                  f"Train flights per configuration {rc['train_flights']}, test {rc['test_flights']}: "
                  f"minADE5 {_fmt(t2['minADE5_km'])} km, minFDE5 {_fmt(t2['minFDE5_km'])} km on "
                  f"{t2['n_windows']} windows (constant velocity {_fmt(t2['constant_velocity_ADE_km'])} / "
                  f"{_fmt(t2['constant_velocity_FDE_km'])}); without the prior {_fmt(tp.get('minADE5_km'))} / "
                  f"{_fmt(tp.get('minFDE5_km'))}.", ""]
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
                  "report; long look-aheads on the longer flights only).", ""]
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
    for k in ("minADE5_km", "minFDE5_km", "constant_velocity_ADE_km", "constant_velocity_FDE_km"):
        v = np.array([p[k] if p["n_windows"] else 0.0 for p in parts], float)
        out[k] = float((v * n).sum() / n.sum()) if n.sum() else float("nan")
    return out


def _conditioned(train, test, airport, calm, cfg, settings, labels, ch, stride, seed, n_clusters, jobs, progress,
                 log, t_start) -> dict:
    """Navigation models learned per runway configuration; test flights use the model of the
    configuration predicted from their wind (issue 7, item 5)."""
    from hier_intent.faa_pattern import faa_pattern_model

    from .evaluation import PredictionSums, prediction_metrics, run_prediction
    from .navigation_learner import NavigationModelLearner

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
        tp, _ = trajairnet_protocol(mdl, te, cfg, stride=stride, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"])
        parts.append(tp["trajair_protocol"])
        out["models"][rw]["protocol"] = {k: v for k, v in tp["trajair_protocol"].items() if k != "per_lookahead_km"}
        log(f"conditioned model {rw}: {out['models'][rw]['n_states']} states, "
            f"{tp['trajair_protocol']['n_windows']} windows ({time.perf_counter() - t_start:.0f} s)")
    out["trajair_protocol"] = _combine_protocol(parts)
    out["prediction"] = prediction_metrics(sums, settings)
    return out


def run_trajair(data, out, *, stride: int = 1, rms_stride: int = 10, n_jobs=None, seed: int = 0, n_clusters="thesis",
                conditioned: bool = True, progress: bool = False, log=print) -> dict:
    """The whole ``hier-intent trajair`` run (module docstring); returns the metrics dict."""
    from hier_intent.airports import load_airport
    from inference.extraction import available_cores, estimator_config_for

    from .evaluation import (EvaluationSettings, classifier_metrics, prediction_metrics, record_classification,
                             run_prediction, informed_metrics)
    from .navigation_learner import NavigationModelLearner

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
    from hier_intent.faa_pattern import faa_pattern_model

    sums = run_prediction(model, test_s, truth, labels, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                          unlearned=faa_pattern_model("KBTP"), settings=settings, config=cfg, n_jobs=jobs,
                          progress=progress)
    m["prediction"] = prediction_metrics(sums, settings)
    m["informed"] = informed_metrics(sums)
    log(f"prediction done ({time.perf_counter() - t_start:.0f} s)")
    # 3. protocol
    tp, raw = trajairnet_protocol(model, test, cfg, stride=stride, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"])
    m.update(tp)
    tp0 = m["trajair_protocol"]
    log(f"protocol: {tp0['n_windows']} windows, minADE5 {tp0['minADE5_km']:.3f} km "
        f"({time.perf_counter() - t_start:.0f} s)")
    # issue item 5: runway-configuration prior from the wind → one navigation model per configuration
    if conditioned:
        m["runway_conditioned"] = _conditioned(train, test, airport, calm, cfg, settings, labels, ch, stride, seed,
                                               n_clusters, jobs, progress, log, t_start)
    # 6. outputs
    figs = _figures(out, model, airport, train, m, raw)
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
                        progress=not args.quiet, log=(lambda s: None) if args.quiet else print)
    except (ValueError, FileNotFoundError) as e:
        raise CLIError(str(e)) from e
    tp = m["trajair_protocol"]
    if tp["n_windows"] == 0:
        return (f"TrajAir: no protocol window of 131 s in the test split; runway from wind "
                f"{m['runway_from_wind_accuracy']:.3f} → {Path(args.out) / 'report.md'}")
    return (f"TrajAir: minADE5 {tp['minADE5_km']:.3f} km / minFDE5 {tp['minFDE5_km']:.3f} km (constant velocity "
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
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_trajair)
