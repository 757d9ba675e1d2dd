"""Conflict probabilities on real simultaneous traffic: ``hier-intent conflicts`` (issue 19, ``docs/forecast.md``).

``hier-intent conflicts --data DIR [--model MODEL] --out OUT [--horizon S] [--sep-nm X] [--sep-ft Y]``
on a TrajAir split directory:

1. The navigation model (``--model``, or learned on ``DIR/train``) and the forecast errors
   (:class:`hier_intent.learning.forecast_errors.ForecastErrorLearner`, σ and the
   dead-reckoning share learned on ``DIR/train`` windows; :mod:`.calibration`).
2. **Pairs.** Aircraft sharing a TrajAir scene (the file name's scene id) are on one clock:
   real simultaneous traffic. At every report time that is a multiple of ``--clock-step`` s,
   every two aircraft of a scene that are both airborne (height above the field >
   :data:`hier_intent.learning.experiments.trajair_labels.AIRBORNE_M`), both tracked over the
   whole next T s and not already within the minima form a scored report.
3. **Scores.** Ours: P(LoS within T) from the two predictive mixtures, the aircraft treated as
   independent (:func:`hier_intent.inference.conflict.loss_of_separation_probability`; pairs of
   equal P ordered by the mixtures' mean normalised miss, :func:`ranked_score`). The
   baseline: closest point of approach on straight-line extrapolation of the last 11 s
   (:func:`hier_intent.inference.conflict.straight_line_miss`, alert when the normalised miss < 1).
   Truth: the recorded separation over the next T s (1-s reports). ROC / AUC and precision /
   recall over reports; an **event** is a loss of separation's onset (the first second of
   LoS after a scored report), its lead time the time from the earliest alert in the T s before
   it. At the baseline's own false-alert rate (its m < 1 rule), our threshold with the same rate
   is compared: true-alert rate and mean lead time of the detected events.

Writes ``OUT/metrics.json`` (key ``conflicts``, docs/interfaces.md), ``OUT/figures/*.png`` and
``OUT/report.md``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hier_intent.inference.conflict import HORIZON_S, MISS_CAP, loss_of_separation_probability, straight_line_miss
from hier_intent.units import FT, NM

__all__ = ["register", "run_conflicts", "scene_of", "shared_scenes", "scored_pairs", "actual_separation", "alert_scores", "conflicts_from_predictions", "write_conflicts_table", "ranked_score",
           "conflict_metrics", "CLOCK_STEP_S"]

log = logging.getLogger(__name__)

#: Scored report times: multiples of this many seconds on the scene clock.
CLOCK_STEP_S = 5.0


def scene_of(flight_ids) -> np.ndarray:
    """TrajAir scene of each flight id (``"split:scene-icao…"`` → ``"split:scene"``, :func:`hier_intent.io.read_trajair`)."""
    return np.array([str(f).split("-", 1)[0] for f in flight_ids], dtype=object)


def shared_scenes(reports: pd.DataFrame) -> pd.DataFrame:
    """The reports of the flights whose scene holds at least one other flight (only they form pairs)."""
    fid = reports["flight_id"].astype(str)
    sc = pd.Series(scene_of(fid.to_numpy()), index=reports.index)
    n = fid.groupby(sc).transform("nunique")
    if not (n > 1).any():
        raise ValueError("no scene with two or more flights: no simultaneous traffic to score")
    return reports[(n > 1).to_numpy()]


def scored_pairs(keys: pd.DataFrame, alt_m: np.ndarray, airborne_m: float) -> pd.DataFrame:
    """Pairs of windows at the same scene and time, both airborne: ``i``, ``j`` (window rows, i < j), ``t``."""
    k = pd.DataFrame({"w": np.arange(len(keys)), "scene": scene_of(keys["flight_id"]),
                      "t": keys["t"].to_numpy(float)})[np.asarray(alt_m) > airborne_m]
    m = k.merge(k, on=["scene", "t"], suffixes=("_i", "_j"))
    m = m[m["w_i"] < m["w_j"]]
    return pd.DataFrame({"i": m["w_i"].to_numpy(np.int64), "j": m["w_j"].to_numpy(np.int64),
                         "t": m["t"].to_numpy(float)}).reset_index(drop=True)


def actual_separation(keys: pd.DataFrame, pairs: pd.DataFrame, reports: pd.DataFrame, horizon_s: float,
                      sep_h_m: float, sep_v_m: float) -> pd.DataFrame:
    """What happened over the next T s of each pair (recorded positions at 1 s).

    Returns
    -------
    DataFrame
        ``pairs`` with ``tracked`` (both reported every second of [t, t + T]), ``los_now``, ``event``
        (a loss of separation within (0, T]) and ``onset`` (t + the first second of it; NaN).
    """
    from .evaluation import TruthIndex

    fid = keys["flight_id"].astype(str).to_numpy()
    ids = sorted(set(fid[pairs["i"]]) | set(fid[pairs["j"]]))
    code = {f: n for n, f in enumerate(ids)}
    rep = reports.assign(flight_id=reports["flight_id"].astype(str))
    idx = TruthIndex(rep[rep["flight_id"].isin(ids)], ids)
    tau = np.arange(0.0, float(horizon_s) + 1e-9, 1.0)
    tt = pairs["t"].to_numpy(float)[:, None] + tau[None, :]
    pa, oka = idx.at(np.array([code[f] for f in fid[pairs["i"]]], np.int64), tt)
    pb, okb = idx.at(np.array([code[f] for f in fid[pairs["j"]]], np.int64), tt)
    d = pb - pa
    los = (np.hypot(d[..., 0], d[..., 1]) < sep_h_m) & (np.abs(d[..., 2]) < sep_v_m)
    out = pairs.copy()
    out["tracked"] = (oka & okb).all(1)
    out["los_now"] = los[:, 0]
    fut = los[:, 1:]
    out["event"] = fut.any(1)
    out["onset"] = np.where(out["event"], tt[:, 0] + 1.0 + np.argmax(fut, axis=1), np.nan)
    return out


def alert_scores(mixture, obs: np.ndarray, pairs: pd.DataFrame, rng: np.random.Generator, *, horizon_s: float,
                 sep_h_m: float, sep_v_m: float, n_samples: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The alert score (:func:`ranked_score`) and P(LoS within T) of each pair from ``mixture``
    (ForecastMixture, one row per window), and the CPA baseline's normalised miss from the
    windows' observed 11 s ``obs`` (N, 11, 3)."""
    i, j = pairs["i"].to_numpy(), pairs["j"].to_numpy()
    p, mm = loss_of_separation_probability(mixture.subset(i), mixture.subset(j), rng, horizon_s=horizon_s,
                                           sep_h_m=sep_h_m, sep_v_m=sep_v_m, n_samples=n_samples, with_miss=True)
    v = (obs[:, -1] - obs[:, 0]) / (obs.shape[1] - 1)
    miss = straight_line_miss(obs[i, -1], v[i], obs[j, -1], v[j], horizon_s=horizon_s, sep_h_m=sep_h_m,
                              sep_v_m=sep_v_m)
    return ranked_score(p, mm), p, miss


def ranked_score(p: np.ndarray, mean_miss: np.ndarray) -> np.ndarray:
    """The alert score: P(LoS), ties (pairs of equal P, e.g. none of the draws losing separation)
    ordered by the mixtures' mean normalised miss (smaller: more alarming). Monotone in P:
    thresholding it at a P value alerts exactly the pairs of P ≥ that value."""
    return p + (1.0 - np.minimum(mean_miss, MISS_CAP) / MISS_CAP) * 1e-6


def conflicts_from_predictions(rows: pd.DataFrame, reports: pd.DataFrame, errors, rng: np.random.Generator, *,
                               horizon_s: float = HORIZON_S, sep_h_m: float = 0.5 * NM, sep_v_m: float = 500.0 * FT,
                               airborne_m: float | None = None, n_samples: int = 500) -> pd.DataFrame:
    """Pairwise P(loss of separation within T) from path-prediction rows (``hier-intent predict``).

    Every two flights predicted at the same report time ``t`` (one clock for the table), both
    airborne (current height > ``airborne_m``, default the TrajAir labels' rule) and both with
    the 10 s of reports before ``t`` the dead-reckoning path needs, form a pair. Each report's
    mixture is its paths (``rows``: ``source`` ``intent`` / ``mode_only``) with σ and the
    dead-reckoning share of ``errors`` (a fitted ForecastErrorLearner of kinds ``intent``,
    ``mode_only``, ``cv``), from now (0 s, the last report) on; the two aircraft are treated as
    independent (:func:`hier_intent.inference.conflict.loss_of_separation_probability`).

    Returns
    -------
    DataFrame
        ``flight_id_a``, ``flight_id_b``, ``t`` (s), ``p_los``; one row per pair and time.
    """
    from hier_intent.learning.forecast_errors import ForecastInputs, inputs_from_predictions

    from .calibration import OBS_S, PATH_KINDS, constant_velocity_inputs, with_dead_reckoning
    from .evaluation import TruthIndex
    from .trajair_labels import AIRBORNE_M

    keys = rows[["flight_id", "t"]].drop_duplicates().sort_values(["flight_id", "t"], kind="stable")
    keys = keys.reset_index(drop=True)
    ids = sorted(set(keys["flight_id"].astype(str)))
    code = keys["flight_id"].astype(str).map({f: i for i, f in enumerate(ids)}).to_numpy(np.int64)
    rep = reports.assign(flight_id=reports["flight_id"].astype(str))
    obs, ok = TruthIndex(rep[rep["flight_id"].isin(ids)], ids).at(
        code, keys["t"].to_numpy(float)[:, None] + np.arange(-OBS_S, 1.0)[None, :])
    win = pd.Series(np.arange(len(keys)), index=pd.MultiIndex.from_frame(keys))
    w = win.reindex(pd.MultiIndex.from_frame(rows[["flight_id", "t"]])).to_numpy()
    X = inputs_from_predictions(rows.assign(window=w.astype(np.int64)), len(keys), PATH_KINDS)
    la = np.r_[0.0, X.lookahead_s[X.lookahead_s > 0]]
    now = np.broadcast_to(obs[:, -1][:, None, None, :], (len(keys), X.means.shape[1], 1, 3))
    X = ForecastInputs(la, np.concatenate([now, X.means[:, :, X.lookahead_s > 0]], 2), X.weights, X.kind)
    X = with_dead_reckoning(X, constant_velocity_inputs(obs, la))
    alt_ok = obs[:, -1, 2] > (AIRBORNE_M if airborne_m is None else airborne_m)
    k = pd.DataFrame({"w": np.arange(len(keys)), "t": keys["t"].to_numpy(float)})[ok.all(1) & alt_ok]
    m = k.merge(k, on="t", suffixes=("_i", "_j"))
    m = m[m["w_i"] < m["w_j"]]
    i, j = m["w_i"].to_numpy(np.int64), m["w_j"].to_numpy(np.int64)
    cols = {"flight_id_a": keys["flight_id"].to_numpy()[i], "flight_id_b": keys["flight_id"].to_numpy()[j],
            "t": m["t"].to_numpy(float)}
    if i.size == 0:
        return pd.DataFrame({**cols, "p_los": np.zeros(0)})
    mix = errors.mixture(X)
    p = loss_of_separation_probability(mix.subset(i), mix.subset(j), rng, horizon_s=horizon_s, sep_h_m=sep_h_m,
                                       sep_v_m=sep_v_m, n_samples=n_samples)
    return pd.DataFrame({**cols, "p_los": p})


def write_conflicts_table(args, rows: pd.DataFrame, reports: pd.DataFrame, dest) -> Path:
    """``predict --conflicts``: :func:`conflicts_from_predictions` of ``rows`` written to ``dest`` (parquet,
    atomic); the forecast errors from ``args.forecast_errors``, the Monte Carlo seeded 0."""
    from hier_intent.cli import CLIError
    from hier_intent.learning.forecast_errors import load_forecast_errors
    from hier_intent.outputs import atomic_path

    if args.forecast_errors is None:
        raise CLIError("--conflicts needs --forecast-errors (the σ and dead-reckoning share of the mixtures)")
    try:
        tab = conflicts_from_predictions(rows, reports, load_forecast_errors(args.forecast_errors),
                                         np.random.default_rng(0))
    except (OSError, ValueError, KeyError, IndexError) as e:
        raise CLIError(f"--conflicts: {e}")
    with atomic_path(dest) as tmp:
        tab.to_parquet(tmp, index=False)
    return Path(dest)


def _lead_times(scored: pd.DataFrame, alert: np.ndarray) -> np.ndarray:
    """Lead time (s) of every event (pair, onset): onset − the earliest alerted report before it (NaN: missed)."""
    ev = scored[scored["event"].to_numpy()].assign(alert=alert[scored["event"].to_numpy()])
    ev = ev.assign(lead=np.where(ev["alert"], ev["onset"] - ev["t"], np.nan))
    return ev.groupby(["i_flight", "j_flight", "onset"])["lead"].max().to_numpy()


def conflict_metrics(scored: pd.DataFrame, p: np.ndarray, miss: np.ndarray, p_only: np.ndarray | None = None
                     ) -> tuple[dict, dict]:
    """ROC / AUC, precision / recall and lead times of the alert score ``p`` against the CPA
    baseline's normalised miss ``miss`` (module docstring, item 3); ``p_only``: P(LoS) without the
    tie order, whose AUC is reported as ``auc_p_only``.

    ``scored``: :func:`actual_separation` rows kept for scoring, with ``i_flight`` / ``j_flight``.
    """
    from sklearn.metrics import average_precision_score, roc_auc_score, roc_curve

    y = scored["event"].to_numpy(bool)
    if y.all() or not y.any():
        raise ValueError("the scored reports need both events and non-events for a ROC")
    fpr, tpr, thr = roc_curve(y, p)
    cfpr, ctpr, cthr = roc_curve(y, -miss)
    cpa_alert = miss < 1.0
    cpa_far = float(cpa_alert[~y].mean())
    k = int(np.flatnonzero(fpr <= cpa_far + 1e-12).max())
    ours_alert = p >= thr[k] if np.isfinite(thr[k]) else np.zeros(y.shape, bool)
    lead, cpa_lead = _lead_times(scored, ours_alert), _lead_times(scored, cpa_alert)

    def op(alert, lead_):
        tp = int((alert & y).sum())
        return {"tpr": float(tp / y.sum()), "far": float(alert[~y].mean()),
                "precision": float(tp / alert.sum()) if alert.any() else float("nan"),
                "events_detected": float(np.isfinite(lead_).mean()),
                "lead_time_s": float(np.nanmean(lead_)) if np.isfinite(lead_).any() else float("nan")}

    o, c = op(ours_alert, lead), op(cpa_alert, cpa_lead)
    m = {"auc": float(roc_auc_score(y, p)), "cpa_auc": float(roc_auc_score(y, -miss)),
         "average_precision": float(average_precision_score(y, p)),
         "cpa_average_precision": float(average_precision_score(y, -miss)),
         "auc_p_only": float(roc_auc_score(y, p if p_only is None else p_only)),
         "n_pairs": int(len(scored[["i_flight", "j_flight"]].drop_duplicates())),
         "n_events": int(lead.size), "n_reports": int(y.size), "n_positive_reports": int(y.sum()),
         "at_cpa_false_alert_rate": {"tpr": o["tpr"], "cpa_tpr": c["tpr"], "lead_time_s": o["lead_time_s"],
                                     "cpa_lead_time_s": c["lead_time_s"], "false_alert_rate": cpa_far,
                                     "p_threshold": float(thr[k]) if np.isfinite(thr[k]) else None,
                                     "ours": o, "cpa": c}}
    raw = {"roc": (fpr, tpr), "cpa_roc": (cfpr, ctpr), "cpa_point": (c["far"], c["tpr"]),
           "ours_point": (o["far"], o["tpr"])}
    return m, raw


def _forecasts(model, train, test, la, *, max_train_flights, seed, n_jobs, clock_step):
    """Learned forecast errors (train windows) and the test windows' mixtures at look-ahead ``la``."""
    from hier_intent.learning.forecast_errors import ForecastErrorLearner

    from .calibration import PATH_KINDS, constant_velocity_inputs, predict_windows, with_dead_reckoning

    ids = np.sort(train["flight_id"].astype(str).unique())
    if max_train_flights and ids.size > max_train_flights:
        ids = np.sort(np.random.default_rng(seed).choice(ids, int(max_train_flights), replace=False))
    tr_rep = train[train["flight_id"].astype(str).isin(ids)]
    tr = predict_windows({"learned": model}, tr_rep, tr_rep, every=10, lookahead_s=la, n_jobs=n_jobs)
    te = predict_windows({"learned": model}, test, test, every=1, lookahead_s=la, n_jobs=n_jobs, clock_step=clock_step)
    X = {}
    for name, d in (("train", tr), ("test", te)):
        X[name] = with_dead_reckoning(d["inputs"]["learned"], constant_velocity_inputs(d["obs"], la))
    lr = ForecastErrorLearner(kinds=PATH_KINDS + ("cv",), blend_kind="cv", random_state=seed)
    lr.fit(X["train"], tr["fut"], tr["groups"])
    return lr, te, lr.mixture(X["test"])


def run_conflicts(data, out, *, model=None, horizon_s: float = HORIZON_S, sep_nm: float = 0.5, sep_ft: float = 500.0,
                  clock_step: float = CLOCK_STEP_S, max_train_flights: int | None = None, n_samples: int = 500,
                  seed: int = 0, n_jobs: int = 1) -> dict:
    """The whole ``hier-intent conflicts`` run (module docstring); returns the metrics dict."""
    from hier_intent.airports import load_airport
    from hier_intent.jsonio import write_json, write_text_atomic

    from ..navigation_learner import NavigationModelLearner
    from .trajair_labels import AIRBORNE_M, read_split

    t0 = time.perf_counter()
    out = Path(out)
    train, test = read_split(data, "train"), read_split(data, "test")
    test = shared_scenes(test)
    if model is None:
        model = NavigationModelLearner(load_airport("KBTP"), rng=seed, preset="thesis").fit(
            train, description=f"TrajAir {data}/train").model_
    la = tuple(float(v) for v in np.unique(np.r_[np.arange(0.0, horizon_s, 10.0), horizon_s]))
    lr, te, mix = _forecasts(model, train, test, la, max_train_flights=max_train_flights, seed=seed, n_jobs=n_jobs,
                             clock_step=clock_step)
    sep_h, sep_v = sep_nm * NM, sep_ft * FT
    pairs = scored_pairs(te["keys"], te["obs"][:, -1, 2], AIRBORNE_M)
    act = actual_separation(te["keys"], pairs, test, horizon_s, sep_h, sep_v)
    keep = act["tracked"].to_numpy() & ~act["los_now"].to_numpy()
    scored = act[keep].reset_index(drop=True)
    fid = te["keys"]["flight_id"].astype(str).to_numpy()
    scored["i_flight"], scored["j_flight"] = fid[scored["i"]], fid[scored["j"]]
    score, p, miss = alert_scores(mix, te["obs"], scored, np.random.default_rng(seed), horizon_s=horizon_s,
                                  sep_h_m=sep_h, sep_v_m=sep_v, n_samples=n_samples)
    m, raw = conflict_metrics(scored, score, miss, p)
    m.update({"horizon_s": float(horizon_s), "sep_nm": float(sep_nm), "sep_ft": float(sep_ft),
              "clock_step_s": float(clock_step), "n_samples": int(n_samples),
              "reports_skipped": {"not_tracked_over_horizon": int((~act["tracked"]).sum()),
                                  "already_within_minima": int((act["tracked"] & act["los_now"]).sum())},
              "forecast_errors": {"train_windows": int(lr.n_windows_), "dead_reckoning_share": lr.blend_share_.tolist()},
              "independence": "the two aircraft's futures are drawn independently"})
    metrics = {"conflicts": m, "run_time_s": time.perf_counter() - t0}
    out.mkdir(parents=True, exist_ok=True)
    figs = _figures(out, raw, m)
    write_json(out / "metrics.json", metrics)
    write_text_atomic(out / "report.md", _report(data, m, figs))
    return metrics


def _figures(out: Path, raw: dict, m: dict) -> list[str]:
    """The ROC of P(LoS) beside the CPA baseline's, and the lead-time comparison."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    (out / "figures").mkdir(parents=True, exist_ok=True)
    f = Figure(figsize=(5.5, 5))
    FigureCanvasAgg(f)
    ax = f.subplots()
    ax.plot(*raw["roc"], label=f"P(LoS), mixtures (AUC {m['auc']:.3f})")
    ax.plot(*raw["cpa_roc"], label=f"CPA, straight lines (AUC {m['cpa_auc']:.3f})")
    ax.plot(*raw["cpa_point"], "ks", label="CPA alert rule (miss < 1)")
    ax.plot(*raw["ours_point"], "r^", label="P(LoS) at CPA's false-alert rate")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set(xlabel="false-alert rate", ylabel="true-alert rate", xlim=(0, 1), ylim=(0, 1),
           title=f"Loss of separation within {m['horizon_s']:g} s: {m['n_pairs']} pairs, {m['n_events']} events")
    ax.legend(fontsize=8, loc="lower right")
    f.tight_layout()
    f.savefig(out / "figures" / "conflicts_roc.png", dpi=110)
    return ["conflicts_roc.png"]


def _report(data, m: dict, figs: list[str]) -> str:
    """``report.md`` of a conflicts run."""
    o = m["at_cpa_false_alert_rate"]
    lines = [f"# Conflict probabilities on {Path(data).name}", "",
             f"Loss of separation: < {m['sep_nm']:g} NM horizontal and < {m['sep_ft']:g} ft vertical within "
             f"{m['horizon_s']:g} s. {m['n_pairs']} aircraft pairs sharing a scene, both airborne; "
             f"{m['n_reports']} scored reports (every {m['clock_step_s']:g} s), {m['n_positive_reports']} followed by a "
             f"loss of separation; {m['n_events']} events (onsets). The two aircraft are treated as independent.", "",
             "| score | AUC | average precision | true-alert rate | false-alert rate | events detected | "
             "mean lead time (s) |", "|---|---|---|---|---|---|---|",
             f"| P(LoS) from the predictive mixtures | {m['auc']:.3f} | {m['average_precision']:.3f} | "
             f"{o['ours']['tpr']:.3f} | {o['ours']['far']:.3f} | {o['ours']['events_detected']:.3f} | "
             f"{o['ours']['lead_time_s']:.1f} |",
             f"| CPA on straight lines (miss < 1) | {m['cpa_auc']:.3f} | {m['cpa_average_precision']:.3f} | "
             f"{o['cpa']['tpr']:.3f} | {o['cpa']['far']:.3f} | {o['cpa']['events_detected']:.3f} | "
             f"{o['cpa']['lead_time_s']:.1f} |", "",
             "P(LoS) is thresholded at the CPA rule's false-alert rate. Lead time: from the earliest alert in the "
             f"{m['horizon_s']:g} s before an event's onset, over the events detected.", ""]
    lines += [f"![{f}](figures/{f})" for f in figs]
    return "\n".join(lines) + "\n"


def _cmd_conflicts(args) -> str:
    from hier_intent.cli import fail
    from hier_intent.navigation import NavigationModel
    from hier_intent.outputs import check_output

    if not args.horizon > 0 or not args.sep_nm > 0 or not args.sep_ft > 0:
        raise fail("--horizon, --sep-nm and --sep-ft must be > 0")
    if not args.clock_step > 0:
        raise fail("--clock-step must be > 0")
    out = check_output(args.out, inputs=[args.data, args.model], overwrite=args.overwrite, kind="dir")
    model = None
    if args.model is not None:
        try:
            model = NavigationModel.load(args.model)
        except (OSError, ValueError, KeyError) as e:
            raise fail(f"--model {args.model}: {e}")
    try:
        m = run_conflicts(args.data, out, model=model, horizon_s=args.horizon, sep_nm=args.sep_nm, sep_ft=args.sep_ft,
                          clock_step=args.clock_step, max_train_flights=args.max_train_flights, seed=args.seed,
                          n_jobs=args.n_jobs)["conflicts"]
    except ValueError as e:
        raise fail(f"--data {args.data}: {e}")
    o = m["at_cpa_false_alert_rate"]
    return (f"conflicts: AUC {m['auc']:.3f} (CPA {m['cpa_auc']:.3f}); at CPA's false-alert rate TPR {o['tpr']:.3f} "
            f"(CPA {o['cpa_tpr']:.3f}), lead {o['lead_time_s']:.1f} s (CPA {o['cpa_lead_time_s']:.1f} s); "
            f"{m['n_pairs']} pairs, {m['n_events']} events → {Path(args.out) / 'report.md'}")


def register(subparsers) -> None:
    """Add ``conflicts`` to the ``hier-intent`` argument parser."""
    p = subparsers.add_parser("conflicts", help="conflict probabilities between TrajAir aircraft pairs vs CPA alerting")
    p.add_argument("--data", required=True, help="TrajAir split directory with train/ and test/")
    p.add_argument("--model", default=None, help="navigation model file (default: learned on DATA/train)")
    p.add_argument("--out", required=True, help="output directory (metrics.json, report.md, figures/)")
    p.add_argument("--horizon", type=float, default=HORIZON_S, help="T, s (default 120)")
    p.add_argument("--sep-nm", type=float, default=0.5, help="horizontal minimum, NM (default 0.5)")
    p.add_argument("--sep-ft", type=float, default=500.0, help="vertical minimum, ft (default 500)")
    p.add_argument("--clock-step", type=float, default=CLOCK_STEP_S, help="score reports every S s (default 5)")
    p.add_argument("--max-train-flights", type=int, default=None,
                   help="learn the forecast errors on at most N training flights (default all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo and of the subsets (default 0)")
    p.add_argument("--n-jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output (default: refuse)")
    p.set_defaults(func=_cmd_conflicts)
