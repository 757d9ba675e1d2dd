"""The TrajAirNet protocol on TrajAir windows (issue 7, ``docs/trajair.md``).

Observe 11 s (:data:`PROTOCOL_OBS_S`), predict 120 s at 10 s (:data:`PROTOCOL_LOOKAHEAD_S`), 3-D
km, ADE over 12 points, FDE at 120 s, best of K = 5 paths:

* :func:`protocol_windows` — the windows of aircraft present every second for 131 s;
* :func:`constant_velocity` — the baseline on the same windows;
* :func:`strict_predictions` — a fresh tracker per window, fed only its 11 observed reports;
* :func:`protocol_pool`, :func:`fit_protocol_weights` — the candidate pool of the predictive
  mixture (:mod:`hier_intent.learning.experiments.trajair_predict`) and its weights and
  resolution, fitted on the training windows;
* :func:`trajairnet_protocol` — the scored path sets on a test split.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from hier_intent.inference.classifier import ClassifierParams
from hier_intent.parallel import map_tasks

from .trajair_labels import flights_sorted

__all__ = ["protocol_windows", "constant_velocity", "window_arrays", "strict_predictions", "protocol_pool",
           "fit_protocol_weights", "trajairnet_protocol", "strict_prediction_sets", "STRICT_COLUMNS",
           "ProtocolTraining", "protocol_training", "ablation", "loop_shares", "PROTOCOL_OBS_S", "PROTOCOL_LOOKAHEAD_S", "PROTOCOL_K",
           "POOL_P_MIN", "FIT_STRIDE_S", "STREAMING_EVERY", "CLASSIFIER"]

#: TrajAirNet protocol: observed seconds (11 reports at 1 s: t0 − 10 … t0).
PROTOCOL_OBS_S = 10.0
#: TrajAirNet protocol: predicted points (s after the last observation).
PROTOCOL_LOOKAHEAD_S = tuple(float(v) for v in np.arange(10.0, 121.0, 10.0))
#: Best of K paths.
PROTOCOL_K = 5
#: p_min of the tracker run that fills the candidate pool (more, less probable intent paths to
#: choose from; the most-probable set keeps the thesis's 0.05).
POOL_P_MIN = 0.01
#: The classifier defaults (p_cl_min, τ_cl) of the protocol's tracker runs: the one definition,
#: :class:`hier_intent.inference.classifier.ClassifierParams`.
CLASSIFIER = ClassifierParams()
#: Training windows for the path-set weights start every this many seconds.
FIT_STRIDE_S = 20
#: Streaming variant: predictions written every N-th report of a flight (windows whose last
#: observation falls there are scored).
STREAMING_EVERY = 10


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
    r, fl, starts, ends = flights_sorted(reports)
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


def window_arrays(windows):
    """The sorted reports table and the observed / future positions of :func:`protocol_windows`' windows.

    Returns
    -------
    table : DataFrame
        ``windows.attrs["table"]``.
    obs : (N, n_obs, 3) float, m
        East, north, altitude of the observed reports (1 s apart).
    fut : (N, Q, 3) float, m
        The flown positions at :data:`PROTOCOL_LOOKAHEAD_S` after the last observation.
    """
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


#: Columns of :func:`strict_predictions`' rows (besides ``window``).
STRICT_COLUMNS = ("path", "lookahead_s", "east_m", "north_m", "alt_m", "path_probability", "source")


def _strict_chunk(task) -> list[pd.DataFrame]:
    """One chunk of :func:`strict_prediction_sets` (a process-pool task).

    One tracker streams the chunk's windows (each its own flight, ``n_obs`` reports); paths are
    searched at the last report only — the search and the trajectories change no tracker memory, so
    the rows equal :func:`hier_intent.inference.tracker.predict_reports`' at that report. Each further
    ``p_min`` re-runs only the search and the trajectories on the same estimates and beliefs.
    """
    from dataclasses import replace

    from hier_intent.inference.classifier import COMPLYING
    from hier_intent.inference.tracker import (IntentTracker, predict, prediction_rows, resolve_config,
                                               search_intent_paths, stream_reports)

    model, sub, n_obs, config, p_mins, p_cl_min, tau_cl = task
    la = np.asarray(PROTOCOL_LOOKAHEAD_S)
    cfgs = [resolve_config(model, config, sub, p_min=p, lookahead_s=la, p_cl_min=p_cl_min, tau_cl=tau_cl)
            for p in p_mins]
    trk = IntentTracker(model, cfgs[0].replace_settings(search_paths=False))
    names = np.array(trk.ma.names + ("",), dtype=object)
    last = None
    for k, fids, out in stream_reports(trk, sub):
        if k == n_obs - 2:  # the next (last) report searches paths
            trk.config = trk.params = cfgs[0]
        last = (k, np.asarray(fids, dtype=object), out)
    assert last is not None and last[0] == n_obs - 1
    k, fids, out = last
    parts = []
    for i, cfg in enumerate(cfgs):
        if i:
            active = out.valid & (out.behavior.behavior == COMPLYING)
            paths = search_intent_paths(trk.ma, out.behavior.p_next, out.kinematics, active, cfg)
            out = replace(out, paths=paths, prediction=predict(trk.ma, paths, out.kinematics, out.behavior,
                                                               out.valid, cfg))
        rows = prediction_rows(out, fids, k, names, la)
        pr = pd.DataFrame({c: rows[c] for c in ("flight_id",) + STRICT_COLUMNS})
        pr["window"] = pr["flight_id"].str[1:].astype(np.int64)
        parts.append(pr.drop(columns="flight_id"))
    return parts


def strict_prediction_sets(model, r: pd.DataFrame, st: np.ndarray, n_obs: int, config, *, p_mins,
                           p_cl_min: float, tau_cl: float, chunk: int = 5000, n_jobs: int = 1) -> list[pd.DataFrame]:
    """Tracker rows at the last observation of each window, a *fresh* tracker per window fed
    only its ``n_obs`` observed reports (the protocol's input); ``window`` = row of ``st``; one
    table per path threshold of ``p_mins`` (the same estimates, searched at each).
    Chunks of ``chunk`` windows are independent: ``n_jobs`` > 1 runs them on the shared pool
    (:func:`hier_intent.parallel.map_tasks`; same result)."""
    cols = [c for c in ("t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps") if c in r.columns]
    tasks = []
    for c0 in range(0, len(st), int(chunk)):
        ids = np.arange(c0, min(c0 + int(chunk), len(st)))
        rows = (st[ids, None] + np.arange(n_obs)[None, :]).ravel()
        sub = r.iloc[rows][cols].copy()
        sub["flight_id"] = np.repeat([f"w{i:08d}" for i in ids], n_obs)
        tasks.append((model, sub, n_obs, config, tuple(float(p) for p in p_mins), p_cl_min, tau_cl))
    res = map_tasks(_strict_chunk, tasks, n_jobs)
    return [pd.concat([c[i] for c in res], ignore_index=True) for i in range(len(p_mins))]


def strict_predictions(model, r: pd.DataFrame, st: np.ndarray, n_obs: int, config, *, p_min: float,
                       p_cl_min: float, tau_cl: float, chunk: int = 5000, n_jobs: int = 1) -> pd.DataFrame:
    """:func:`strict_prediction_sets` at one path threshold ``p_min``."""
    return strict_prediction_sets(model, r, st, n_obs, config, p_mins=(p_min,), p_cl_min=p_cl_min, tau_cl=tau_cl,
                                  chunk=chunk, n_jobs=n_jobs)[0]


def protocol_pool(model, faa_model, reports: pd.DataFrame, config, *, stride: int = 1,
                  pool_p_min: float = POOL_P_MIN, p_cl_min: float = CLASSIFIER.p_cl_min,
                  tau_cl: float = CLASSIFIER.tau_cl, n_jobs: int = 1):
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
    r, obs, fut = window_arrays(w)
    st, n_obs = w["start"].to_numpy(np.int64), w.attrs["n_obs"]
    kw = dict(p_min=pool_p_min, p_cl_min=p_cl_min, tau_cl=tau_cl, n_jobs=n_jobs)
    learned = strict_predictions(model, r, st, n_obs, config, **kw)
    faa = strict_predictions(faa_model, r, st, n_obs, config, **kw) if faa_model is not None else None
    return w, obs, fut, pool_from_predictions(obs, PROTOCOL_LOOKAHEAD_S, learned, faa)


@dataclass
class ProtocolTraining:
    """The training windows of the predictive mixture (:func:`protocol_training`).

    Attributes
    ----------
    weights : RegimeWeights
        Source weights, σ and the resolution d fitted on them.
    pool : CandidatePool
    fut : (N, Q, 3) m
        What the aircraft flew.
    regime : (N,) int
    groups : (N,) str
        Flight of each window (the cross-fitting folds).
    last_obs : (N, 3) m
        Last observed position of each window.
    distances : (N, C, C) m
        Separations of each window's candidates (:func:`~hier_intent.learning.experiments.trajair_predict.pool_distances`).
    """

    weights: object
    pool: object
    fut: np.ndarray
    regime: np.ndarray
    groups: np.ndarray
    last_obs: np.ndarray
    distances: np.ndarray


def protocol_training(model, faa_model, train: pd.DataFrame, config, *, stride: int = 20,
                      pool_p_min: float = POOL_P_MIN, p_cl_min: float = CLASSIFIER.p_cl_min,
                      tau_cl: float = CLASSIFIER.tau_cl, n_jobs: int = 1) -> ProtocolTraining:
    """Source weights and σ of the predictive mixture, fitted by EM on protocol windows of the
    **training** split (every ``stride``-th second; :func:`hier_intent.learning.experiments.trajair_predict.fit_regime_weights`),
    and the resolution d of the most probable distinct paths, chosen on the same training windows
    by cross-fitting over flights (:func:`hier_intent.learning.experiments.trajair_predict.choose_resolution`);
    with the training pool they were fitted on (the ablation refits on it). ValueError when the
    split has no 131-s window."""
    from hier_intent.airports import load_airport

    from .trajair_predict import choose_resolution, fit_regime_weights, flight_regime, pool_distances

    w, obs, fut, pool = protocol_pool(model, faa_model, train, config, stride=stride, pool_p_min=pool_p_min,
                                    p_cl_min=p_cl_min, tau_cl=tau_cl, n_jobs=n_jobs)
    if w is None:
        raise ValueError("the training split has no 131-s protocol window to fit the path-set weights on")
    regime = flight_regime(obs, load_airport(model.airport).pattern_altitude_m)
    groups = w["flight_id"].astype(str).to_numpy()
    rw = fit_regime_weights(pool, fut, regime)
    D = pool_distances(pool)
    rw.resolution_m, rw.resolution_choice = choose_resolution(pool, fut, regime, groups, PROTOCOL_K, distances=D)
    return ProtocolTraining(rw, pool, fut, regime, groups, obs[:, -1], D)


def fit_protocol_weights(model, faa_model, train: pd.DataFrame, config, *, stride: int = 20,
                         pool_p_min: float = POOL_P_MIN, p_cl_min: float = CLASSIFIER.p_cl_min,
                         tau_cl: float = CLASSIFIER.tau_cl, n_jobs: int = 1):
    """The :class:`~hier_intent.learning.experiments.trajair_predict.RegimeWeights` of
    :func:`protocol_training` (source weights, σ, resolution d). ValueError when the split has no
    131-s window."""
    return protocol_training(model, faa_model, train, config, stride=stride, pool_p_min=pool_p_min,
                             p_cl_min=p_cl_min, tau_cl=tau_cl, n_jobs=n_jobs).weights


def ablation(training: ProtocolTraining, pool, fut: np.ndarray, regime: np.ndarray, keys: dict, k: int,
             headline: dict | None = None, distances: np.ndarray | None = None) -> dict:
    """The headline path set drawn from each candidate set of
    :data:`~hier_intent.learning.experiments.trajair_predict.ABLATION_SETS` (issue 22, item 1).

    For each set the pool is restricted to its sources
    (:func:`~hier_intent.learning.experiments.trajair_predict.restrict_pool`) on the training
    *and* the test windows, the regime weights and the resolution d are refitted on the training
    windows (as for the headline: EM, 2-fold cross-fitting over flights), and the ``k`` most probable
    distinct paths are scored on the test windows. ``headline``: the ``all`` set's test ADE / FDE
    arrays (m) when already computed (the headline itself; not recomputed); ``distances``: the test
    pool's candidate separations when already computed (a restricted pool has the same).

    Returns
    -------
    dict
        set name → ``minADE5_km``, ``minFDE5_km``, ``resolution_m``, ``sources`` and, per key of
        ``keys`` (name → (N,) labels), ``by_<name>``: label → ``minADE5_km``, ``minFDE5_km``, ``n_windows``.
    """
    from .trajair_predict import (ABLATION_SETS, best_of_paths, choose_resolution, fit_regime_weights,
                                  restrict_pool, select_most_probable)

    out = {}
    for name, srcs in ABLATION_SETS.items():
        if name == "all" and headline is not None:
            ade, fde, d = headline["ade"], headline["fde"], float(training.weights.resolution_m)
        else:
            tr = restrict_pool(training.pool, srcs)
            rw = fit_regime_weights(tr, training.fut, training.regime)
            d, _ = choose_resolution(tr, training.fut, training.regime, training.groups, k,
                                     distances=training.distances)
            te = restrict_pool(pool, srcs)
            dp = select_most_probable(te, te.mixture_weights(rw.pi_for(regime)), k, d, distances=distances)
            ade, fde = best_of_paths(dp.paths, dp.index >= 0, fut)
        e = {"minADE5_km": float(ade.mean() / 1000.0), "minFDE5_km": float(fde.mean() / 1000.0),
             "resolution_m": float(d), "sources": list(srcs)}
        for kname, key in keys.items():
            e[f"by_{kname}"] = {lab: {"minADE5_km": v["ade"], "minFDE5_km": v["fde"], "n_windows": v["n_windows"]}
                                for lab, v in _breakdown(key, ade=ade, fde=fde).items()}
        out[name] = e
    return out


def loop_shares(last_obs: np.ndarray, paths: np.ndarray, valid: np.ndarray) -> dict:
    """Share of paths turning more than :data:`~hier_intent.learning.experiments.trajair_predict.LOOP_DEG`
    over the 120-s look-ahead (issue 22, item 3): ``last_obs`` (N, 3) m, ``paths`` (N, K, Q, 3) m,
    ``valid`` (N, K) → ``share``, ``n_paths``, ``share_windows`` (windows with such a path)."""
    from .trajair_predict import LOOP_DEG, turning_deg

    loop = (turning_deg(last_obs[:, None], paths) > LOOP_DEG) & valid
    return {"share": float(loop.sum() / max(valid.sum(), 1)), "n_paths": int(valid.sum()),
            "share_windows": float(loop.any(axis=1).mean()) if len(loop) else float("nan")}


def _breakdown(key: np.ndarray, **err) -> dict:
    """Mean of each error array (m → km) and the count per value of ``key``."""
    df = pd.DataFrame({"key": key, **err})
    g = df.groupby("key")
    out = (g.mean() / 1000.0).round(4)
    out["n_windows"] = g.size()
    return {str(k): v for k, v in out.to_dict(orient="index").items()}


def trajairnet_protocol(model, test: pd.DataFrame, config, *, stride: int = 1, p_min: float = 0.05,
                        p_cl_min: float = CLASSIFIER.p_cl_min, tau_cl: float = CLASSIFIER.tau_cl,
                        k: int = PROTOCOL_K,
                        chunk: int = 5000, faa_model=None, source_weights=None, pool_p_min: float = POOL_P_MIN,
                        labels: pd.DataFrame | None = None, streaming: bool = True,
                        n_jobs: int = 1, headline: str = "most_probable_distinct",
                        training: ProtocolTraining | None = None) -> tuple[dict, dict]:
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

    The headline ``minADE5_km`` / ``minFDE5_km`` (docs/interfaces.md: best of the 5 most probable) are
    the ``most_probable_distinct`` set's (``headline="coverage"``: the coverage set's; ``path_set``
    says which), without ``source_weights`` the ``most_probable`` set's; ``coverage_minADE5_km`` /
    ``coverage_minFDE5_km`` always carry the coverage figures when computed. ``training``
    (:func:`protocol_training`): its weights stand for ``source_weights``, and the ``ablation``
    entry (:func:`ablation`) refits each candidate set on its pool; ``loops``: the share of paths
    turning > 300° over the look-ahead (:func:`loop_shares`) of each path set and of the flown
    futures (test and training windows). ``streaming``: the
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
    if headline not in ("most_probable_distinct", "coverage"):
        raise ValueError(f"headline must be 'most_probable_distinct' or 'coverage', got {headline!r}")
    if training is not None and source_weights is None:
        source_weights = training.weights
    la = np.asarray(PROTOCOL_LOOKAHEAD_S)
    w = protocol_windows(test, stride=stride)
    if len(w) == 0:  # reported, not an error: a short test split has no protocol window
        nan = float("nan")
        return {"trajair_protocol": {"minADE5_km": nan, "minFDE5_km": nan, "constant_velocity_ADE_km": nan,
                                     "constant_velocity_FDE_km": nan, "n_windows": 0, "window_stride_s": int(stride),
                                     "k": int(k)}}, {}
    r, obs, fut = window_arrays(w)
    n_obs, N = w.attrs["n_obs"], len(w)
    cv = constant_velocity(obs, la)
    cv_err = np.linalg.norm(cv - fut, axis=-1)
    st = w["start"].to_numpy(np.int64)
    sample = np.unique(np.linspace(0, N - 1, min(60, N)).astype(int))
    kw = dict(p_cl_min=p_cl_min, tau_cl=tau_cl, chunk=chunk, n_jobs=n_jobs)
    if source_weights is not None:
        pr, learned = strict_prediction_sets(model, r, st, n_obs, config, p_mins=(p_min, pool_p_min), **kw)
    else:
        pr, learned = strict_predictions(model, r, st, n_obs, config, p_min=p_min, **kw), None
    mp = _most_probable_set(pr, fut, k, p_min)
    res = {"constant_velocity_ADE_km": float(cv_err.mean() / 1000.0),
           "constant_velocity_FDE_km": float(cv_err[:, -1].mean() / 1000.0),
           "n_windows": int(N), "window_stride_s": int(stride), "k": int(k),
           "windows_with_missing_prediction": int(np.isnan(mp["ade"]).sum()),
           "most_probable": mp["summary"],
           "input": "strict: a fresh tracker per window sees only the 11 observed reports"}
    per_la = {"lookahead_s": la.tolist(), "constant_velocity": (cv_err.mean(axis=0) / 1000.0).tolist(),
              "most_probable_best_ade_path": mp["per_lookahead_km"]}
    keys = {"tracker_output": np.where(mp["source"] == "intent", "intent_paths", "mode_only_fallback"),
            "most_probable_final_spread": pd.cut(mp["spread"], [-1.0, 1.0, 200.0, 1000.0, np.inf],
                                                 labels=["<1 m (one path)", "1-200 m", "200-1000 m", ">1 km"]
                                                 ).astype(str)}
    if labels is not None and "operation" in labels:
        keys["operation"] = labels["operation"].reindex(w["flight_id"].astype(str)).fillna("unlabelled").to_numpy()
    errs = {"most_probable_ade": mp["ade"], "most_probable_fde": mp["fde"], "cv_ade": cv_err.mean(1),
            "cv_fde": cv_err[:, -1]}
    raw_paths = pr[pr["window"].isin(sample)].assign(source_set="most_probable")
    if source_weights is not None:
        faa = strict_predictions(faa_model, r, st, n_obs, config, p_min=pool_p_min, **kw) \
            if faa_model is not None else None
        mx = _mixture_sets(model, obs, fut, learned, faa, source_weights, k=k, pool_p_min=pool_p_min,
                           headline=headline, sample=sample)
        errs.update(mx["errors"])
        per_la.update(mx["per_lookahead_km"])
        res.update(mx["sets"])
        res["coverage_minADE5_km"], res["coverage_minFDE5_km"] = res["coverage"]["minADE5_km"], \
            res["coverage"]["minFDE5_km"]
        keys["regime"] = mx["regime"]
        res["path_set"] = mx["path_set"]
        raw_paths = mx["paths"]
        res["loops"] = _loops(obs, fut, pr, mx, k, training)
        if training is not None:
            res["ablation"] = ablation(training, mx["pool"], fut, mx["regime_index"],
                                       {n_: keys[n_] for n_ in ("operation", "regime") if n_ in keys}, k,
                                       headline={"ade": mx["errors"]["distinct_ade"],
                                                 "fde": mx["errors"]["distinct_fde"]}, distances=mx["distances"])
    else:
        res["path_set"] = "most_probable"
    head = res[res["path_set"]]
    res["minADE5_km"], res["minFDE5_km"] = head["minADE5_km"], head["minFDE5_km"]
    res["ratio_cv_to_model"] = {"ADE": res["constant_velocity_ADE_km"] / res["minADE5_km"],
                                "FDE_120s": res["constant_velocity_FDE_km"] / res["minFDE5_km"]}
    res["per_lookahead_km"] = per_la
    res["mean_paths_used"] = mp["summary"]["mean_paths_used"]
    res["share_windows_with_intent_paths"] = mp["summary"]["share_windows_with_intent_paths"]
    res["breakdown_km"] = {name: _breakdown(key, **errs) for name, key in keys.items()}
    if streaming:
        s_ = _streaming(model, r, w, fut, config, p_min=p_min, p_cl_min=p_cl_min, tau_cl=tau_cl, k=k)
        if s_ is not None:
            res["streaming"] = s_
    return {"trajair_protocol": res}, {"windows": w, "obs": obs, "fut": fut, "cv": cv, "paths": raw_paths}


def _most_probable_set(pr: pd.DataFrame, fut: np.ndarray, k: int, p_min: float) -> dict:
    """The tracker's own ``k`` most probable paths per window (:func:`trajairnet_protocol`'s
    ``most_probable`` set): per-window arrays (N,) ``ade``, ``fde`` (m, NaN: no prediction),
    ``source``, ``spread``; ``per_lookahead_km`` of the min-ADE path; ``summary`` (the metrics entry)."""
    N = len(fut)
    ade, fde, npth = (x.reindex(range(N)).to_numpy() for x in _best_of_k(pr, fut, k))
    src = pr.groupby("window")["source"].first().reindex(range(N)).to_numpy()
    spread = _final_spread(pr, k).reindex(range(N)).to_numpy()
    summary = {"minADE5_km": float(np.nanmean(ade) / 1000.0), "minFDE5_km": float(np.nanmean(fde) / 1000.0),
               "mean_paths_used": float(np.nanmean(npth)),
               "share_windows_with_intent_paths": float(np.mean(src == "intent")), "p_min": float(p_min)}
    per_la = (np.nanmean(_err_of_best(pr, fut, k, N), axis=0) / 1000.0).tolist()
    return {"ade": ade, "fde": fde, "source": src, "spread": spread, "per_lookahead_km": per_la, "summary": summary}


def _mixture_sets(model, obs: np.ndarray, fut: np.ndarray, learned: pd.DataFrame, faa: pd.DataFrame | None,
                  source_weights, *, k: int, pool_p_min: float, headline: str, sample: np.ndarray) -> dict:
    """The path sets drawn from the predictive mixture (:func:`trajairnet_protocol`): the ``k`` most
    probable distinct paths (at the fitted resolution and at d = 0) and the coverage set.

    Returns
    -------
    dict
        ``sets`` ({"most_probable_distinct", "coverage"}: metrics entries), ``errors`` (per-window
        ADE / FDE arrays, m), ``per_lookahead_km`` (min-ADE path of each set), ``regime`` (N,),
        ``path_set`` (the headline's name) and ``paths`` (the headline set's scored paths of the
        ``sample`` windows, for figures).
    """
    from hier_intent.airports import load_airport

    from .trajair_predict import (REGIMES, SOURCES, best_of_paths, best_of_selected, flight_regime,
                                  pool_distances, pool_from_predictions, select_coverage, select_most_probable)

    la = np.asarray(PROTOCOL_LOOKAHEAD_S)
    N = len(obs)
    pool = pool_from_predictions(obs, la, learned, faa)
    regime = flight_regime(obs, load_airport(model.airport).pattern_altitude_m)
    wts = pool.mixture_weights(source_weights.pi_for(regime) if hasattr(source_weights, "pi_for")
                               else source_weights.pi)
    rows_n = np.arange(N)[:, None]
    sw_dict = source_weights.to_dict()
    # the protocol read literally: the k most probable distinct paths of the predictive mixture
    d_res = float(getattr(source_weights, "resolution_m", 0.0))
    D = pool_distances(pool)  # once for every selection below
    dp = select_most_probable(pool, wts, k, d_res, distances=D)
    ok = dp.index >= 0
    ade_d, fde_d = best_of_paths(dp.paths, ok, fut)
    dp0 = select_most_probable(pool, wts, k, 0.0, distances=D)
    ade_0, fde_0 = best_of_paths(dp0.paths, dp0.index >= 0, fut)
    # the coverage choice (named option): weighted K-medoids
    sel = select_coverage(pool, wts, k, distances=D)
    ade_c, fde_c = best_of_selected(pool, sel, fut)
    errors = dict(distinct_ade=ade_d, distinct_fde=fde_d, coverage_ade=ade_c, coverage_fde=fde_c)
    per_la = {}
    for name, P, okk in (("most_probable_distinct", dp.paths, ok),
                         ("coverage", pool.paths[rows_n, np.maximum(sel, 0)], sel >= 0)):
        e = np.where(okk[:, :, None], np.linalg.norm(P - fut[:, None], axis=-1), np.inf)  # (N, k, Q)
        per_la[f"{name}_best_ade_path"] = (e[np.arange(N), np.argmin(e.mean(-1), axis=1)].mean(0)
                                           / 1000.0).tolist()

    def shares(idx):
        src_ = pool.source[rows_n, np.maximum(idx, 0)][idx >= 0]
        return {s_: float(v) for s_, v in pd.Series(np.array(SOURCES)[src_]).value_counts(normalize=True).items()}

    common = {"pool_p_min": float(pool_p_min), "faa_candidates": faa is not None,
              "mean_candidates": float(pool.valid.sum(1).mean())}
    sets = {"most_probable_distinct": {
        "minADE5_km": float(ade_d.mean() / 1000.0), "minFDE5_km": float(fde_d.mean() / 1000.0),
        "resolution_m": d_res, "representative": "mode (the most probable merged candidate)",
        "mean_probability_of_the_k_paths": float(dp.probability.sum(1).mean()),
        "mean_candidates_merged": float(dp.n_merged[ok].mean()),
        "selected_source_share": shares(dp.index),
        "at_resolution_0": {"minADE5_km": float(ade_0.mean() / 1000.0),
                            "minFDE5_km": float(fde_0.mean() / 1000.0),
                            "mean_probability_of_the_k_paths": float(dp0.probability.sum(1).mean())},
        **common, "source_weights": sw_dict},
        "coverage": {"minADE5_km": float(ade_c.mean() / 1000.0), "minFDE5_km": float(fde_c.mean() / 1000.0),
                     "selected_source_share": shares(sel), **common, "source_weights": sw_dict}}
    path_set = "coverage" if headline == "coverage" else "most_probable_distinct"
    if headline == "coverage":
        scored, sprob, sidx = pool.paths[rows_n, np.maximum(sel, 0)], wts[rows_n, np.maximum(sel, 0)], sel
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
    paths = pd.concat(rows, ignore_index=True).assign(source_set=path_set)
    return {"sets": sets, "errors": errors, "per_lookahead_km": per_la, "regime": np.array(REGIMES)[regime],
            "regime_index": regime, "path_set": path_set, "paths": paths, "pool": pool, "distinct": dp,
            "distances": D}


def _loops(obs: np.ndarray, fut: np.ndarray, pr: pd.DataFrame, mx: dict, k: int,
           training: ProtocolTraining | None) -> dict:
    """The ``loops`` entry of :func:`trajairnet_protocol` (issue 22, item 3): :func:`loop_shares`
    of the headline distinct paths, the tracker's own ``k`` most probable intent paths, the
    pool's intent candidates, and the flown futures of the test (and training) windows."""
    from .trajair_predict import LOOP_DEG, SOURCES

    pos, win = _sorted_paths(pr, k)
    intent = pr.sort_values(["window", "path_probability", "path", "lookahead_s"],
                            ascending=[True, False, True, True], kind="stable")
    Q = len(PROTOCOL_LOOKAHEAD_S)
    src = intent["source"].to_numpy()[::Q]
    keep = pd.Series(intent["window"].to_numpy()[::Q]).groupby(intent["window"].to_numpy()[::Q]).cumcount() < k
    src = src[keep.to_numpy()]
    pool, dp = mx["pool"], mx["distinct"]
    last = obs[:, -1]
    out = {"threshold_deg": LOOP_DEG, "over": "the 120-s look-ahead (12 points at 10 s, from the last observation)",
           "most_probable_distinct": loop_shares(last, dp.paths, dp.index >= 0),
           "tracker_most_probable_intent": loop_shares(last[win], pos[:, None], (src == "intent")[:, None]),
           "intent_candidates": loop_shares(last, pool.paths, pool.source == SOURCES.index("intent")),
           "flown_test": loop_shares(last, fut[:, None], np.ones((len(fut), 1), bool))}
    if training is not None:
        out["flown_train"] = loop_shares(training.last_obs, training.fut[:, None],
                                         np.ones((len(training.fut), 1), bool))
    return out


def _streaming(model, r: pd.DataFrame, w: pd.DataFrame, fut: np.ndarray, config, *, p_min: float, p_cl_min: float,
               tau_cl: float, k: int) -> dict | None:
    """The tracker streamed over each whole test flight, its ``k`` most probable paths scored at
    the windows' last observations (more input than the protocol allows); None when no window's
    last observation carries a prediction."""
    from hier_intent.inference.tracker import predict_reports

    la = np.asarray(PROTOCOL_LOOKAHEAD_S)
    pr2 = predict_reports(model, r, estimator_config=config, p_min=p_min, lookahead_s=la, every=STREAMING_EVERY,
                          p_cl_min=p_cl_min, tau_cl=tau_cl)
    key = pd.MultiIndex.from_arrays([w["flight_id"].astype(str), w["t0"].to_numpy(float)])
    pr2 = pr2.set_index(["flight_id", "t"])
    pr2 = pr2[pr2.index.isin(key)].reset_index()
    if not len(pr2):
        return None
    wid = pd.Series(np.arange(len(w)), index=key)
    pr2["window"] = wid.reindex(pd.MultiIndex.from_arrays([pr2["flight_id"], pr2["t"]])).to_numpy(np.int64)
    a2, f2, _ = _best_of_k(pr2, fut, k)
    return {"minADE5_km": float(a2.mean() / 1000.0), "minFDE5_km": float(f2.mean() / 1000.0),
            "n_windows": int(len(a2)), "path_set": "most_probable",
            "input": "the tracker streamed over the whole test flight (history before the window)"}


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
