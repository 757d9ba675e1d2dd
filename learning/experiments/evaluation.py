"""Scoring intent inference against simulated truth (thesis ch. 6): classifier, prediction, search.

The evaluation functions behind ``hier-intent reproduce`` and ``hier-intent evaluate``
(:mod:`hier_intent.learning.experiments.reproduce`). Both run exactly these functions on a test set (reports + truth):

1. **Classifier** (thesis §6.1.1–6.1.2, figs. 6-1 to 6-3) — :func:`record_classification`
   streams *every report of every flight* through :func:`hier_intent.inference.tracker.classify_reports`
   (IMM, CUSUM, alg. 2 matching, eq. 5.5, Q1) and records log Q1(ŝ(1)), k_man and whether a valid
   navigation history exists. Neither depends on (p_cl_min, τ_cl) — they enter only in the
   decision (alg. 3, :func:`hier_intent.inference.classifier.classification_rates`) — so one pass gives the
   whole sweep. Positives: every report of a flight whose truth ``behavior`` is ``complying``
   (airport operations); negatives: every report of a ``non-complying`` (random) flight.
   :func:`classifier_metrics` gives TPR/FPR per (p_cl_min, τ_cl), the ROC, TPR at FPR ≤ 0.05
   (τ_cl = 0), the share of reports classified complying with a valid prior-observation
   sequence, and the chosen operating point (:func:`choose_operating_point`).
2. **Prediction** (§6.1.3, figs. 6-4 to 6-9, table 6.1) — :func:`run_prediction` streams every
   report of every flight through an :class:`hier_intent.inference.tracker.IntentTracker` at the chosen
   operating point (paths are not searched at the other reports) and, every ``stride``-th report
   of each flight (report index k ≡ 0 mod stride), runs the path searches and trajectory
   generation from the tracker's output (``behavior.p_next``, ``kinematics``) for every p_min of
   the grid with the tracker's own prediction functions
   (:func:`hier_intent.inference.tracker.search_intent_paths`, :func:`~hier_intent.inference.tracker.predict_paths`):

   * **scored set** — reports of complying flights classified complying (true positives), with
     a state estimate; the error at look-ahead τ is the 3-D distance between the predicted and
     the true position at t + τ (:class:`TruthIndex`: the truth sample within 0.5 s), counted
     only where the flight still exists at t + τ (so long look-aheads are scored on the longer
     flights). RMS over the scored set per τ.
   * methods — ``state_only`` and ``mode_only`` (§5.4.1, the tracker's propagations),
     ``learned_pmin_P`` (probability-weighted mean over the paths with P ≥ P, eq. 5.1; where no
     path reaches P: the mode-only propagation, as the tracker does), ``learned_most_likely_pmin_P``
     (the path whose first segment is most likely), and ``unlearned`` — the FAA-pattern model
     (:func:`hier_intent.faa_pattern.faa_pattern_model`) run by its own tracker on the same
     reports (same estimator), its paths searched at p_min 0.05 at the *same* scored reports
     (whatever its own classifier says: the comparison is of navigation models, not classifiers).
   * **search cost and paths** (figs. 6-4, 6-5) — for every p_min of a grid: states tested and
     added, number of paths and mean path duration (arrival at the path's last state, capped at
     t_max) per search, for true positives (TP), TP with a valid prior observation, and false
     positives (FP: random flights classified complying).
   * **path durations** (fig. 6-8) — share of predicted paths whose duration is ≥ d over every
     scored-at-stride report of every flight: each path of a complying report; a report without
     a path (classified non-complying, no path with P ≥ p_min, or a leaving aircraft that flies
     none of its paths' states, ``TrajectoryParams.exit_radius_m``) is one mode-only prediction of
     :data:`hier_intent.inference.baselines.NO_INTENT_WINDOW_S` = 40 s.
   * **informed vs uninformed** (§6.1.3, table 6.1, fig. 6-9) — on the scored reports of flights
     that end with a full stop (truth ``operation`` ends in ``full_stop``), the goal known (the
     truth's landing runway → goal state ``threshold_<runway>``): alg. 6 with fallback
     (:func:`hier_intent.inference.search.search_paths` with ``goal``) vs alg. 5, both at p_min 0.05.

Work is split into chunks of flights (longest first, so lockstep batches stay full) run in a
process pool (``n_jobs``; fork, numpy single-threaded in the workers); chunks return sums, which
are added. The result does not depend on ``n_jobs``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from hier_intent.navigation import NavigationModel
from hier_intent.inference.baselines import NO_INTENT_WINDOW_S
from hier_intent.inference.classifier import COMPLYING, classification_rates, effective_k_man
from hier_intent.parallel import active_executor, available_cores, map_tasks, uses_fork
from hier_intent.inference.config import IntentConfig
from hier_intent.inference.tracker import (IntentTracker, classify_reports, predict_paths, resolve_config,
                                           search_intent_paths)
from hier_intent.inference.trajectory import build_trajectories

__all__ = ["EvaluationSettings", "flight_labels", "record_classification", "classifier_metrics",
           "choose_operating_point", "tpr_at_fpr", "run_prediction", "PredictionSums", "prediction_metrics",
           "informed_metrics", "search_cost_metrics", "duration_share", "prediction_breakdown", "evaluate_dataset", "method_names",
           "flight_chunks", "pool_map", "resolve_n_jobs", "history_rule", "unlearned_model", "TruthIndex",
           "TRUTH_TOLERANCE_S", "prediction_errors", "PROTOCOLS", "prediction_protocols", "path_cover",
           "thesis_paths_errors", "whole_window_rms", "loop_paths", "LOOP_TURN_RAD"]


@dataclass(frozen=True)
class EvaluationSettings:
    """What the evaluation computes (module docstring).

    Attributes
    ----------
    stride : int
        Prediction is scored at report indices k ≡ 0 (mod ``stride``) of each flight (every
        report is still processed by the tracker).
    lookahead_s : tuple of float, s
        Look-ahead times of the RMS curves (0, 10, …, 300 s).
    p_cl_grid : tuple of float
        p_cl_min sweep (1e-12 … 1, 10 points per decade).
    tau_cl_grid : tuple of float, s
        τ_cl sweep (0, 10, 20 s).
    chosen_tau_cl : float, s
        τ_cl of the chosen operating point (10 s, thesis §6.1.1).
    chosen_max_fpr : float
        The chosen p_cl_min maximises TPR subject to FPR ≤ this (0.04, the thesis's chosen
        setting); when no p_cl_min meets it, the one maximising TPR − FPR (Youden's J).
    prediction_p_min : tuple of float
        p_min of the RMS curves (0.01, 0.05, 0.2: thesis §6.1.3).
    search_p_min : tuple of float
        p_min grid of the search-cost curves (1e-3 … 1, thesis fig. 6-5).
    main_p_min : float
        p_min of the tracker's own output (``learned_most_likely``, path durations; 0.05).
    unlearned_p_min, informed_p_min : float
        p_min of the unlearned model's search and of the informed comparison (0.05).
    t_max : float, s
        Longest path time (300 s).
    window_s : (float, float), s
        The thesis's prediction window (40–300 s) for "most of the window" statements.
    duration_p_min : tuple of float
        p_min of the path-duration curves (0.05, 0.2: thesis fig. 6-8).
    no_history_resets : bool or None
        Alg. 4's k_man = 0 while there is no valid history, in the classifier sweep
        (:func:`hier_intent.inference.classifier.effective_k_man`). None (default): the model's record, as the
        tracker does (so the sweep and the prediction pass apply the same rule); a bool overrides
        it in the sweep only (an ablation).
    """

    stride: int = 10
    lookahead_s: tuple = tuple(float(v) for v in np.arange(0.0, 301.0, 10.0))
    p_cl_grid: tuple = tuple(float(v) for v in np.logspace(-12.0, 0.0, 121))
    tau_cl_grid: tuple = (0.0, 10.0, 20.0)
    chosen_tau_cl: float = IntentConfig().classifier.tau_cl
    chosen_max_fpr: float = 0.04
    prediction_p_min: tuple = (0.01, 0.05, 0.2)
    search_p_min: tuple = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
    main_p_min: float = 0.05
    unlearned_p_min: float = 0.05
    informed_p_min: float = 0.05
    t_max: float = 300.0
    window_s: tuple = (40.0, 300.0)
    duration_p_min: tuple = (0.05, 0.2)
    no_history_resets: bool | None = None

    def __post_init__(self):
        if int(self.stride) < 1:
            raise ValueError(f"stride must be ≥ 1, got {self.stride}")
        la = np.asarray(self.lookahead_s, float)
        if la.ndim != 1 or la.size == 0 or np.any(la < 0) or np.any(np.diff(la) <= 0):
            raise ValueError("lookahead_s must be increasing times ≥ 0")
        for name in ("prediction_p_min", "search_p_min", "duration_p_min"):
            v = np.asarray(getattr(self, name), float)
            if v.size == 0 or np.any(~(v > 0)) or np.any(v > 1):
                raise ValueError(f"{name} must be probabilities in (0, 1]")
        if self.main_p_min not in self.prediction_p_min:
            raise ValueError("main_p_min must be one of prediction_p_min")

    @property
    def all_p_min(self) -> tuple:
        """Every p_min searched at a scored report (sorted)."""
        return tuple(sorted(set(self.search_p_min) | set(self.prediction_p_min) | set(self.duration_p_min)
                            | {self.informed_p_min}))


def _key(p: float) -> str:
    return f"{p:g}"


def method_names(settings: EvaluationSettings) -> list[str]:
    """Names of the prediction methods scored (rows of :attr:`PredictionSums.sse`)."""
    out = ["state_only", "mode_only", "unlearned", "analog"]
    for p in settings.prediction_p_min:
        out.append(f"learned_pmin_{_key(p)}")
    for p in settings.prediction_p_min:
        out.append(f"learned_most_likely_pmin_{_key(p)}")
    # the thesis's protocol (module docstring, item 2, "thesis protocol"): the same methods scored
    # only where the learned prediction's window covers the look-ahead
    out += ["thesis_state_only", "thesis_mode_only", "thesis_unlearned"]
    for p in settings.prediction_p_min:
        out += [f"thesis_learned_pmin_{_key(p)}", f"thesis_learned_most_likely_pmin_{_key(p)}"]
    # the analog from the true state; the analogs under thesis_mean; every method under thesis_paths
    # ("paths_": each (report, path) lasting to τ once, the baselines weighted alike; PROTOCOLS)
    out += ["analog_true", "thesis_analog", "thesis_analog_true"]
    out += [f"paths_{m}" for m in ("state_only", "mode_only", "unlearned", "analog", "analog_true")]
    for p in settings.prediction_p_min:
        out += [f"paths_learned_pmin_{_key(p)}", f"paths_learned_most_likely_pmin_{_key(p)}"]
    return out


# ====================================================================== labels
def flight_labels(truth: pd.DataFrame) -> pd.DataFrame:
    """Per-flight truth labels: ``positive`` (complying), ``operation``, ``goal`` (runway end of
    the final full stop, or None), ``full_stop`` (operation ends in ``full_stop``).

    Raises
    ------
    ValueError
        A truth table without ``flight_id`` / ``behavior``.
    """
    if truth is None or len(truth) == 0:
        raise ValueError("no truth table: evaluation needs a simulated directory with truth.parquet")
    missing = [c for c in ("flight_id", "t", "east_m", "north_m", "alt_m", "behavior") if c not in truth.columns]
    if missing:
        raise ValueError(f"the truth table lacks columns {missing}")
    g = truth.groupby("flight_id", sort=False)
    first = g.first()
    beh = first["behavior"].astype(str)
    bad = sorted(set(beh) - {"complying", "non-complying"})
    if bad:
        raise ValueError(f"unknown behavior labels in the truth table: {bad}")
    op = first["operation"].astype(str) if "operation" in first else pd.Series("", index=first.index)
    goal = first["goal"].astype(str) if "goal" in first else pd.Series("none", index=first.index)
    full = op.str.endswith("full_stop") & (goal != "none") & (beh == "complying")
    return pd.DataFrame({"positive": (beh == "complying").to_numpy(), "operation": op.to_numpy(),
                         "goal": np.where(goal == "none", None, goal).astype(object),
                         "full_stop": full.to_numpy()}, index=first.index.astype(str))


# ====================================================================== pool
def flight_chunks(reports: pd.DataFrame, n_jobs: int, per_worker: int = 4, lo: int = 8, hi: int = 64) -> list[list[str]]:
    """Flights cut into chunks, longest first (independent of ``n_jobs`` only through the size)."""
    sizes = reports.groupby("flight_id", sort=False).size().sort_values(ascending=False, kind="stable")
    ids = sizes.index.astype(str).tolist()
    size = int(np.clip(np.ceil(len(ids) / max(1, n_jobs * per_worker)), lo, hi))
    return [ids[i:i + size] for i in range(0, len(ids), size)]


def pool_map(fn, tasks, n_jobs: int, desc: str, weights, progress: bool):
    """:func:`hier_intent.parallel.map_tasks` with a progress bar counting ``weights`` (reports) per task."""
    from tqdm.auto import tqdm

    bar = tqdm(total=int(sum(weights)), desc=desc, unit="report", disable=not progress)
    try:
        return map_tasks(fn, tasks, n_jobs, on_done=lambda i, _r: bar.update(weights[i]))
    finally:
        bar.close()


def resolve_n_jobs(n_jobs) -> int:
    """Worker processes: every available core when ``None``; a count ≥ 1 otherwise (ValueError below 1)."""
    if n_jobs is None:
        return available_cores()
    if int(n_jobs) < 1:
        raise ValueError(f"n_jobs must be ≥ 1, got {n_jobs}")
    return int(n_jobs)


# ====================================================================== classifier
def _classify_task(task):
    model, frame, config = task
    with threadpool_limits(limits=1):
        rec = classify_reports(model, frame, config)
    return rec[["flight_id", "t", "log_q1_best", "k_man", "has_history", "has_prior"]], len(frame)


def record_classification(model: NavigationModel, reports: pd.DataFrame, *, config=None, n_jobs=None,
                          progress: bool = False, desc: str = "classify") -> pd.DataFrame:
    """Every report of every flight through the classifier chain (module docstring, item 1).

    Parameters
    ----------
    model : NavigationModel
    reports : DataFrame
        Canonical reports table.
    config : IntentConfig or EstimatorConfig, optional
        Default :meth:`hier_intent.inference.config.IntentConfig.from_model` (the estimator the model
        was learned with); an EstimatorConfig replaces only its estimator.
    n_jobs : int, optional
        Worker processes (default every core).
    progress : bool
    desc : str
        Progress-bar label.

    Returns
    -------
    DataFrame
        ``flight_id``, ``t``, ``log_q1_best``, ``k_man``, ``has_history``, ``has_prior`` (a history or
        the start-of-track pseudo-observation, :attr:`hier_intent.inference.classifier.BehaviorResult.prior`),
        one row per report with a state estimate; ``attrs["n_reports"]`` counts the input reports.
    """
    jobs = resolve_n_jobs(n_jobs)
    cfg = resolve_config(model, config)
    reports = reports.assign(flight_id=reports["flight_id"].astype(str))
    by = dict(tuple(reports.groupby("flight_id", sort=False)))
    chunks = flight_chunks(reports, jobs)
    tasks = [(model, pd.concat([by[f] for f in ch], ignore_index=True), cfg) for ch in chunks]
    res = pool_map(_classify_task, tasks, jobs, desc, [len(t[1]) for t in tasks], progress)
    out = pd.concat([r[0] for r in res], ignore_index=True)
    out.attrs["n_reports"] = int(sum(r[1] for r in res))
    return out


def tpr_at_fpr(roc_points: list[dict], max_fpr: float) -> float:
    """Largest TPR on the ROC with FPR ≤ ``max_fpr``, linear between the sweep's points."""
    pts = sorted({(float(r["fpr"]), float(r["tpr"])) for r in roc_points if np.isfinite(r["fpr"])})
    pts = [(0.0, 0.0)] + pts
    best = 0.0
    for (f0, t0), (f1, t1) in zip(pts[:-1], pts[1:]):
        if f0 <= max_fpr:
            best = max(best, t0)
        if f1 <= max_fpr:
            best = max(best, t1)
        elif f0 < max_fpr < f1:
            best = max(best, t0 + (t1 - t0) * (max_fpr - f0) / (f1 - f0))
    return float(best)


def choose_operating_point(roc: list[dict], tau_cl: float, max_fpr: float) -> dict:
    """The chosen (p_cl_min, τ_cl) (:class:`EvaluationSettings` ``chosen_max_fpr`` rule).

    Returns
    -------
    dict
        ``p_cl_min``, ``tau_cl_s``, ``tpr``, ``fpr``, ``rule`` (``"max TPR at FPR ≤ x"`` or
        ``"max TPR − FPR (no p_cl_min meets FPR ≤ x)"``).
    """
    pts = [r for r in roc if r["tau_cl_s"] == float(tau_cl)]
    if not pts:
        raise ValueError(f"no sweep points at tau_cl = {tau_cl}")
    ok = [r for r in pts if r["fpr"] <= max_fpr and r["tpr"] > 0]
    if ok:
        best = max(ok, key=lambda r: (r["tpr"], -r["fpr"], -r["p_cl_min"]))
        rule = f"max TPR at FPR ≤ {max_fpr:g}"
    else:
        best = max(pts, key=lambda r: (r["tpr"] - r["fpr"], -r["fpr"]))
        rule = f"max TPR − FPR (no p_cl_min meets FPR ≤ {max_fpr:g})"
    return {"p_cl_min": float(best["p_cl_min"]), "tau_cl_s": float(best["tau_cl_s"]), "tpr": float(best["tpr"]),
            "fpr": float(best["fpr"]), "rule": rule}


def classifier_metrics(records: pd.DataFrame, labels: pd.DataFrame, settings: EvaluationSettings,
                       chosen: dict | None = None, no_history_resets: bool | None = None) -> dict:
    """The ``classifier`` entry of the metrics JSON (docs/interfaces.md) and the sweep behind figs. 6-1–6-3.

    Parameters
    ----------
    records : DataFrame
        :func:`record_classification`.
    labels : DataFrame
        :func:`flight_labels`.
    settings : EvaluationSettings
    chosen : dict, optional
        A fixed operating point ``{"p_cl_min", "tau_cl_s"}`` (default: chosen by
        :func:`choose_operating_point`).
    no_history_resets : bool, optional
        Alg. 4's rule for the sweep (default ``settings.no_history_resets``, else False); pass
        the model's (``ModelArrays.no_history_resets``) to match the tracker.

    Returns
    -------
    dict
        ``roc`` (one entry per (p_cl_min, τ_cl): ``tpr``, ``fpr``, ``valid_prior_share``),
        ``tpr_at_fpr_0.05`` (τ_cl = 0), ``tpr_at_fpr_0.05_by_tau``, ``at_p_cl_min_1e-4_tau_0``,
        ``chosen`` (with its ``valid_prior_share``), ``valid_prior_share_max``, ``no_history_rule``,
        ``history_share`` (share of positive / negative reports with a valid history: with the
        no-history rule, the ceilings of TPR / FPR), ``prior_share`` (the same with a history or
        the start-of-track pseudo-observation, records' ``has_prior``), counts.
    """
    fid = records["flight_id"].astype(str)
    missing = sorted(set(fid) - set(labels.index))
    if missing:
        raise ValueError(f"flights without truth labels: {', '.join(missing[:5])}")
    pos = labels["positive"].reindex(fid).to_numpy(bool)
    lq = records["log_q1_best"].to_numpy(float)
    prior = records["has_history"].to_numpy(bool)
    # alg. 4: k_man = 0 (p_man = 1) wherever there is no valid history (hier_intent.inference.classifier),
    # nor the start-of-track pseudo-observation (records' has_prior; = has_history without it)
    rule = no_history_resets if no_history_resets is not None else bool(settings.no_history_resets)
    has_prior = records["has_prior"].to_numpy(bool) if "has_prior" in records else prior
    km = effective_k_man(records["k_man"].to_numpy(float), has_prior, rule).astype(float)
    roc = classification_rates(lq, km, pos, settings.p_cl_grid, settings.tau_cl_grid)
    # share of all reports classified complying with a valid prior sequence (fig. 6-3):
    # P(complying | prior) · P(prior), the same decision rule as the ROC
    share_prior = float(prior.mean()) if len(prior) else float("nan")
    vp = classification_rates(lq, km, prior, settings.p_cl_grid, settings.tau_cl_grid)
    for r, v in zip(roc, vp):
        r["valid_prior_share"] = float(v["tpr"] * share_prior) if prior.any() else 0.0
    by_tau = {_key(t): tpr_at_fpr([r for r in roc if r["tau_cl_s"] == t], 0.05) for t in settings.tau_cl_grid}
    at = classification_rates(lq, km, pos, [1e-4], [0.0])[0]
    if chosen is None:
        ch = choose_operating_point(roc, settings.chosen_tau_cl, settings.chosen_max_fpr)
    else:
        r = classification_rates(lq, km, pos, [chosen["p_cl_min"]], [chosen["tau_cl_s"]])[0]
        ch = {"p_cl_min": float(chosen["p_cl_min"]), "tau_cl_s": float(chosen["tau_cl_s"]), "tpr": r["tpr"],
              "fpr": r["fpr"], "rule": "given"}
    v = classification_rates(lq, km, prior, [ch["p_cl_min"]], [ch["tau_cl_s"]])[0]
    ch["valid_prior_share"] = float(v["tpr"] * share_prior) if prior.any() else 0.0
    comp_pos = ch["tpr"] * pos.sum()
    ch["valid_prior_share_of_positive_classifications"] = (
        float(classification_rates(lq[pos], km[pos], prior[pos], [ch["p_cl_min"]], [ch["tau_cl_s"]])[0]["tpr"]
              * prior[pos].mean() * pos.sum() / comp_pos) if comp_pos > 0 and prior[pos].any() else 0.0)
    # what bounds the rates under alg. 4's no-history rule: a report without a valid history is
    # never complying, so TPR ≤ the positives' history share and FPR ≤ the negatives'
    hist = {"positive": float(prior[pos].mean()) if pos.any() else float("nan"),
            "negative": float(prior[~pos].mean()) if (~pos).any() else float("nan")}
    return {
        "roc": roc,
        "no_history_rule": bool(rule),
        "history_share": hist,
        # with the start-of-track pseudo-observation: share with a history or at the track's start
        "prior_share": {"positive": float(has_prior[pos].mean()) if pos.any() else float("nan"),
                        "negative": float(has_prior[~pos].mean()) if (~pos).any() else float("nan")},
        "tpr_at_fpr_0.05": by_tau.get(_key(0.0), float("nan")),
        "tpr_at_fpr_0.05_by_tau": by_tau,
        "at_p_cl_min_1e-4_tau_0": {"tpr": at["tpr"], "fpr": at["fpr"]},
        "chosen": ch,
        "valid_prior_share_max": float(max(r["valid_prior_share"] for r in roc)),
        "n_reports": int(records.attrs.get("n_reports", len(records))),
        "n_scored": int(len(records)),
        "n_positive": int(pos.sum()), "n_negative": int((~pos).sum()),
        "n_flights": int(fid.nunique()),
    }


# ====================================================================== prediction
@dataclass
class PredictionSums:
    """Sums over scored reports (added over chunks); metrics come from :func:`prediction_metrics`,
    :func:`informed_metrics`, :func:`search_cost_metrics`, :func:`duration_share`.

    Attributes
    ----------
    methods : list of str
    lookahead_s : (Q,) s
    sse : (M, Q) m²
        Sum of squared 3-D errors per method and look-ahead; ``count`` (M, Q) the number of terms.
    n_scored : int
        Scored reports (TP at the stride); ``n_intent`` {p_min key: scored reports with ≥ 1 path};
        ``n_unlearned_intent`` the same for the unlearned model.
    cost : dict {category: (P, 5)}
        Per p_min of ``p_grid``: sums of states tested, states added, paths, path durations (s) and
        the number of searches; categories ``tp``, ``tp_prior``, ``fp``.
    p_grid : tuple of float
    durations : dict {p_min key: (T + 2,) int}
        Histogram of predicted-path durations in 1-s bins 0 … t_max (last bin: ≥ t_max).
    informed : dict
        ``sse`` (2, Q) [informed, uninformed], ``count`` (Q,), sums ``paths``, ``tested``, ``added``
        (2,), ``n`` searched reports, ``n_fallback`` (informed search found nothing), ``n_flights``.
    n_samples : int
        Reports at the stride with a state estimate (all flights).
    detail : dict of lists
        Per scored report at the look-ahead ``detail_lookahead_s`` (200 s, or the nearest): squared
        errors ``e2_<method>`` of ``state_only``, ``mode_only``, the main learned mean and
        ``unlearned`` (NaN where the flight has ended), ``dist_field_m`` (horizontal distance from
        the airport reference point), ``has_history``, ``path_end_s`` (duration of the most likely
        path at ``main_p_min``; NaN without a path) — for the breakdowns of the report.
    loops : (2,) int
        Paths of the scored reports at ``main_p_min`` and those among them that fly a loop
        (:func:`loop_paths`).
    """

    methods: list
    lookahead_s: np.ndarray
    sse: np.ndarray
    count: np.ndarray
    n_scored: int
    n_intent: dict
    n_unlearned_intent: int
    cost: dict
    p_grid: tuple
    durations: dict
    informed: dict
    n_samples: int
    flights_scored: set = field(default_factory=set)
    detail: dict = field(default_factory=dict)
    detail_lookahead_s: float = 200.0
    loops: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))

    @classmethod
    def empty(cls, settings: EvaluationSettings) -> "PredictionSums":
        M = method_names(settings)
        Q = len(settings.lookahead_s)
        P = len(settings.search_p_min)
        T = int(np.ceil(settings.t_max))
        return cls(M, np.asarray(settings.lookahead_s, float), np.zeros((len(M), Q)), np.zeros((len(M), Q), np.int64),
                   0, {_key(p): 0 for p in settings.prediction_p_min}, 0,
                   {c: np.zeros((P, 5)) for c in ("tp", "tp_prior", "fp")}, tuple(settings.search_p_min),
                   {_key(p): np.zeros(T + 2, np.int64) for p in settings.duration_p_min},
                   {"sse": np.zeros((2, Q)), "count": np.zeros(Q, np.int64), "paths": np.zeros(2),
                    "tested": np.zeros(2), "added": np.zeros(2), "n": 0, "n_fallback": 0, "flights": set()},
                   0, set(), {k: [] for k in _DETAIL_KEYS},
                   float(settings.lookahead_s[int(np.argmin(np.abs(np.asarray(settings.lookahead_s) - 200.0)))]))

    def add(self, o: "PredictionSums") -> None:
        self.sse += o.sse
        self.count += o.count
        self.n_scored += o.n_scored
        for k in self.n_intent:
            self.n_intent[k] += o.n_intent[k]
        self.n_unlearned_intent += o.n_unlearned_intent
        for c in self.cost:
            self.cost[c] += o.cost[c]
        for k in self.durations:
            self.durations[k] += o.durations[k]
        for k in ("sse", "count", "paths", "tested", "added"):
            self.informed[k] = self.informed[k] + o.informed[k]
        self.informed["n"] += o.informed["n"]
        self.informed["n_fallback"] += o.informed["n_fallback"]
        self.informed["flights"] |= o.informed["flights"]
        self.n_samples += o.n_samples
        self.flights_scored |= o.flights_scored
        for k in self.detail:
            self.detail[k].extend(o.detail[k])
        self.loops = self.loops + o.loops

    def detail_frame(self) -> pd.DataFrame:
        """:attr:`detail` as a table (one row per scored report)."""
        return pd.DataFrame({k: (np.concatenate(v) if v else np.zeros(0)) for k, v in self.detail.items()})


_DETAIL_KEYS = ("e2_state_only", "e2_mode_only", "e2_learned", "e2_unlearned", "dist_field_m", "has_history",
                "path_end_s")


def _flight_arrays(frame: pd.DataFrame, ids: list[str], cols) -> tuple:
    """Per-flight contiguous arrays of ``frame`` (sorted by flight in ``ids`` order, then t)."""
    order = {f: i for i, f in enumerate(ids)}
    f = frame.assign(_o=frame["flight_id"].astype(str).map(order)).sort_values(["_o", "t"], kind="stable")
    counts = np.bincount(f["_o"].to_numpy(np.int64), minlength=len(ids))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return starts, counts, {c: (f[c].to_numpy(float) if c in f.columns else np.full(len(f), np.nan)) for c in cols}


def _truth_keys(tstarts, tcounts, tt):
    """Sort keys of the truth rows: flight index · span + t (increasing; flights in chunk order)."""
    span = float(np.nanmax(tt) - np.nanmin(tt)) + 1.0e4 if len(tt) else 1.0
    fl = np.repeat(np.arange(len(tcounts)), tcounts)
    return fl * span + (tt - (np.nanmin(tt) if len(tt) else 0.0)), span, (np.nanmin(tt) if len(tt) else 0.0)


#: The truth-lookup rule (:class:`TruthIndex`): a truth sample within this many seconds of the time.
TRUTH_TOLERANCE_S = 0.5


class TruthIndex:
    """True positions of a list of flights, looked up at any times — the one truth-lookup rule of the scoring.

    Rule: the true position of a flight at time t is its earliest truth sample within
    :data:`TRUTH_TOLERANCE_S` = 0.5 s of t; there is none when no sample is that close (the flight
    has ended, or a gap). No interpolation: simulated truth is sampled at the report times (1 Hz),
    so t + τ for a whole-second look-ahead τ lands on a sample (thesis §6.1.3 scores the error
    at t + τ "where the flight still exists").

    Parameters
    ----------
    truth : DataFrame
        ``flight_id``, ``t`` (s), ``east_m``, ``north_m``, ``alt_m``.
    ids : list of str
        The flights, in the order of the ``flights`` indices of :meth:`at` (flights without truth:
        never found).
    """

    def __init__(self, truth: pd.DataFrame, ids: list[str]):
        tstarts, tcounts, T = _flight_arrays(truth, ids, ("t", "east_m", "north_m", "alt_m", "v_east_mps",
                                                          "v_north_mps", "v_up_mps"))
        self.pos = np.column_stack([T["east_m"], T["north_m"], T["alt_m"]])
        self.vel = np.column_stack([T["v_east_mps"], T["v_north_mps"], T["v_up_mps"]])  # NaN where absent
        self.keys, self.span, self.t0 = _truth_keys(tstarts, tcounts, T["t"])

    def _rows(self, flights, times) -> tuple[np.ndarray, np.ndarray]:
        """Truth row of each (flight, time) (clipped) and whether it lies within the tolerance."""
        target = np.asarray(flights)[:, None] * self.span + (times - self.t0)
        j = np.clip(np.searchsorted(self.keys, target - TRUTH_TOLERANCE_S), 0, len(self.keys) - 1)
        return j, np.abs(self.keys[j] - target) <= TRUTH_TOLERANCE_S

    def at(self, flights, times) -> tuple[np.ndarray, np.ndarray]:
        """True positions of ``flights`` (B,) (indices into ``ids``) at ``times`` (B, Q) s: (B, Q, 3) m
        (NaN where none) and the (B, Q) mask of the times that have a truth."""
        times = np.asarray(times, float)
        if len(self.keys) == 0:
            return np.full(times.shape + (3,), np.nan), np.zeros(times.shape, bool)
        j, ok = self._rows(flights, times)
        return np.where(ok[..., None], self.pos[j], np.nan), ok

    def states_at(self, flights, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`at`, with the true velocities: positions (B, Q, 3) m, velocities (B, Q, 3) m/s
        (NaN where none, or where the truth has no velocity columns) and the (B, Q) mask."""
        times = np.asarray(times, float)
        if len(self.keys) == 0:
            nan = np.full(times.shape + (3,), np.nan)
            return nan, nan.copy(), np.zeros(times.shape, bool)
        j, ok = self._rows(flights, times)
        return (np.where(ok[..., None], self.pos[j], np.nan), np.where(ok[..., None], self.vel[j], np.nan), ok)


def prediction_errors(predictions: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Position errors of predictions against the true trajectory at t + look-ahead (:class:`TruthIndex` rule).

    Parameters
    ----------
    predictions : DataFrame
        ``flight_id``, ``t``, ``lookahead_s``, ``east_m``, ``north_m``, ``alt_m`` (+ any columns),
        e.g. :func:`hier_intent.inference.tracker.method_predictions` or
        :func:`~hier_intent.inference.tracker.predict_reports`.
    truth : DataFrame
        Truth table (``flight_id``, ``t``, ``east_m``, ``north_m``, ``alt_m``) sampled at the report
        times; rows without a truth sample within 0.5 s of t + look-ahead are dropped.

    Returns
    -------
    DataFrame
        ``predictions`` with ``error_h_m`` (horizontal), ``error_v_m`` (|vertical|) and
        ``error_m`` (3-D) added, for the rows with a truth.

    Raises
    ------
    ValueError
        No prediction has a truth at its look-ahead time.
    """
    ids = truth["flight_id"].astype(str).unique().tolist()
    index = TruthIndex(truth.assign(flight_id=truth["flight_id"].astype(str)), ids)
    code = predictions["flight_id"].astype(str).map({f: i for i, f in enumerate(ids)})
    g = predictions[code.notna().to_numpy()].copy()
    fl = code.dropna().to_numpy(np.int64)
    tq = g["t"].to_numpy(float) + g["lookahead_s"].to_numpy(float)
    true, ok = index.at(fl, tq[:, None])
    ok = ok[:, 0]
    if not ok.any():
        raise ValueError("no prediction has a truth at its look-ahead time")
    g = g[ok].copy()
    d = g[["east_m", "north_m", "alt_m"]].to_numpy(float) - true[ok, 0]
    g["error_h_m"] = np.hypot(d[:, 0], d[:, 1])
    g["error_v_m"] = np.abs(d[:, 2])
    g["error_m"] = np.sqrt((d * d).sum(axis=1))
    return g.reset_index(drop=True)


def _predict_paths(ma, paths, kin, config: IntentConfig, fallback, thesis_window=None):
    """Mean and most likely predicted positions (B, Q, 3), the path trajectories and each aircraft's
    most likely path row (−1: none) — the tracker's :func:`hier_intent.inference.tracker.predict_paths`.
    With ``thesis_window = (t_max, min_window)`` also the thesis-protocol prediction
    (:func:`_thesis_window`): its mean, most likely path, their (B, Q) masks and the paths'
    own positions (n, Q, 3)."""
    pp = predict_paths(ma, paths, kin, config, fallback)
    ml = pp.combined.most_likely_path
    if thesis_window is None:
        return pp.mean, pp.most_likely, pp.trajectories, ml
    thesis = _thesis_window(paths, pp.positions, pp.trajectories, config.lookahead, ml, pp.mean, pp.most_likely,
                            fallback, *thesis_window)
    return pp.mean, pp.most_likely, pp.trajectories, ml, thesis + (pp.positions,)


def _thesis_window(paths, pos, traj, la, ml, mean_all, most_all, fallback, t_max: float, min_window: float):
    """The thesis's variable prediction window (thesis §5.4.2, §6.1.3; docs/thesis.md §6–7).

    A path predicts only up to its own duration d = min(arrival at the last state the search found
    (``searched_end_time``, alg. 5 before any chain continuation), t_max); an aircraft's prediction
    at look-ahead τ is the probability-weighted mean over its paths with d ≥ τ (eq. 5.1, renormalised
    over those paths) and exists where one exists. The minimum window (40 s, thesis §6.1.3) is
    always predicted: there, without a covering path, the all-path mean (or, without paths, the
    no-intent propagation ``fallback``, §5.4.1).

    Returns
    -------
    mean, most : (B, Q, 3) m
    mean_ok, most_ok : (B, Q) bool
        Where the probability-weighted mean / the most likely path (first segment most likely)
        predicts.
    """
    B, Q = mean_all.shape[:2]
    short = la[None, :] <= min_window  # (1, Q)
    if len(paths) == 0:
        ok = np.broadcast_to(short, (B, Q)).copy()
        return fallback, fallback, ok, ok.copy()
    cover = path_cover(traj, la, t_max)  # (n, Q)
    w = paths.probability[:, None] * cover  # P(n) where the path covers τ
    wsum = np.zeros((B, Q))
    num = np.zeros((B, Q, 3))
    np.add.at(wsum, paths.aircraft, w)
    np.add.at(num, paths.aircraft, w[..., None] * pos)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov_mean = num / np.where(wsum > 0, wsum, 1.0)[..., None]
    has_cover = wsum > 0
    mean = np.where(has_cover[..., None], cov_mean, mean_all)
    mean_ok = has_cover | short
    has = ml >= 0
    ml_cover = np.zeros((B, Q), bool)
    ml_cover[has] = cover[ml[has]]
    most_ok = ml_cover | short
    return mean, most_all, mean_ok, most_ok


def path_cover(traj, la, t_max: float) -> np.ndarray:
    """Whether each path lasts to each look-ahead (n, Q): τ ≤ min(``searched_end_time``, t_max)
    (the thesis's variable window, :func:`_thesis_window`)."""
    dur = np.minimum(traj.searched_end_time, t_max)  # (n,) s
    return la[None, :] <= dur[:, None] + 1e-9


def thesis_paths_errors(e2_paths, aircraft, cover, e2_window, has_cover, short, mask):
    """The ``thesis_paths`` protocol's sums (docs/interfaces.md "Prediction protocols"; thesis §6.1.3).

    Every (report, path) whose path lasts to τ counts once with that path's own squared error;
    inside the minimum window a report without such a path counts once with its thesis-window
    prediction (:func:`_thesis_window`: the all-path mean, or the no-intent propagation).

    Parameters
    ----------
    e2_paths : (n, Q) m²
        Each path's squared 3-D error at each look-ahead.
    aircraft : (n,) int
        The report (row of the batch) of each path.
    cover : (n, Q) bool
        :func:`path_cover`.
    e2_window : (B, Q) m²
        Squared error of each report's thesis-window prediction.
    has_cover : (B, Q) bool
        The report has a path lasting to τ.
    short : (Q,) bool
        τ inside the minimum window.
    mask : (B, Q) bool
        The (report, τ) pairs scored at all (scored report, truth at t + τ).

    Returns
    -------
    sse : (Q,) m²
    weight : (B, Q) int
        Samples per (report, τ): the number of paths lasting to τ, or 1 (minimum window, none lasts),
        0 where not scored — the weights of every other method under this protocol.
    """
    m_path = cover & mask[aircraft] & np.isfinite(e2_paths)
    sse = np.where(m_path, e2_paths, 0.0).sum(axis=0)
    weight = np.zeros(mask.shape, np.int64)
    np.add.at(weight, aircraft, m_path.astype(np.int64))
    fill = mask & ~has_cover & np.asarray(short, bool)[None, :] & np.isfinite(e2_window)
    sse = sse + np.where(fill, e2_window, 0.0).sum(axis=0)
    weight[fill] = 1
    return sse, weight


def whole_window_rms(sse, count) -> np.ndarray:
    """The ``whole_window`` protocol (docs/interfaces.md): RMS over every look-ahead τ' ≤ τ of the
    strict squared errors, from the strict sums ``sse``, ``count`` (Q,) → (Q,) m (NaN: none)."""
    return _rms(np.cumsum(np.asarray(sse, float)), np.cumsum(np.asarray(count)))


def _add_error(sums: PredictionSums, method: str, pred, truth, mask, weight=None) -> None:
    """Add squared errors of ``pred`` (B, Q, 3) where ``mask``; ``weight`` (B, Q): samples per pair."""
    i = sums.methods.index(method)
    e2 = np.sum((pred - truth) ** 2, axis=-1)
    m = mask & np.isfinite(e2)
    if weight is None:
        sums.sse[i] += np.where(m, e2, 0.0).sum(axis=0)
        sums.count[i] += m.sum(axis=0)
        return
    w = np.where(m, weight, 0)
    sums.sse[i] += np.where(w > 0, e2 * w, 0.0).sum(axis=0)
    sums.count[i] += w.sum(axis=0)


#: The analog forecaster of the running :func:`run_prediction` (forked workers inherit it instead of
#: receiving a copy per chunk).
_ANALOG = None


def _prediction_task(task):
    (model, unlearned, frame, truth, labels, config, config_u, settings, analog) = task
    with threadpool_limits(limits=1):
        return _prediction_chunk(model, unlearned, frame, truth, labels, config, config_u, settings,
                                 _ANALOG if analog == "inherit" else analog)


def _analog_prediction(analog, position, velocity, R, starts, k) -> np.ndarray:
    """x̂ + the analog forecast (B, Q, 3) m from the estimated state (``position`` (B, 3) m,
    ``velocity`` (B, 3) m/s) and the reports' own track (report k − h of each flight (first row
    ``starts`` (B,)) for each h of ``history_s``: 1-Hz reports, clipped at the flight's first)."""
    hist = []
    for h in analog.history_s:
        r = starts + max(k - int(round(h)), 0)
        hist.append(np.column_stack([R["east_m"][r], R["north_m"][r], R["alt_m"][r]]))
    phi = analog.features(position, velocity, hist)
    ok = np.all(np.isfinite(phi), axis=1)  # aircraft without a state estimate: no forecast
    out = np.full((len(phi), len(analog.lookahead_s), 3), np.nan)
    out[ok] = position[ok, None, :] + analog.predict_features(phi[ok])
    return out


@dataclass
class _Chunk:
    """What one prediction chunk works with: its flights' arrays, truth, labels, trackers and the
    search configuration per p_min (the trackers run classification only; paths are searched at
    the scored reports, :func:`_score_paths`)."""

    ids: list
    starts: np.ndarray
    counts: np.ndarray
    R: dict
    truth: TruthIndex
    positive: np.ndarray
    goal_idx: np.ndarray
    trk: IntentTracker
    trk_u: IntentTracker | None
    config_p: dict
    config_u: IntentConfig | None
    settings: EvaluationSettings
    analog: object = None

    @classmethod
    def build(cls, model, unlearned, frame, truth, labels, config: IntentConfig, config_u: IntentConfig | None,
              settings: EvaluationSettings, analog=None) -> "_Chunk":
        ids = frame["flight_id"].astype(str).value_counts(sort=False).sort_values(ascending=False,
                                                                                 kind="stable").index.tolist()
        starts, counts, R = _flight_arrays(frame, ids, ("t", "east_m", "north_m", "alt_m", "v_east_mps",
                                                        "v_north_mps"))
        track = dict(lookahead_s=settings.lookahead_s, p_cl_min=None, tau_cl=None, search_paths=False,
                     horizon_s=settings.t_max)
        cfg = config.replace_settings(**track)
        trk = IntentTracker(model, cfg)
        trk_u = (IntentTracker(unlearned, config_u.replace_settings(**track, p_min=settings.unlearned_p_min))
                 if unlearned is not None else None)
        goal_idx = np.full(len(ids), -1, np.int64)
        full = labels["full_stop"].reindex(ids).to_numpy(bool)
        for i, f in enumerate(ids):
            if full[i]:
                goal_idx[i] = trk.goal_indices([f"threshold_{labels.loc[f, 'goal']}"], 1)[0]
        config_p = {p: cfg.replace_settings(p_min=p) for p in settings.all_p_min}
        return cls(ids, starts, counts, R, TruthIndex(truth, ids), labels["positive"].reindex(ids).to_numpy(bool),
                   goal_idx, trk, trk_u, config_p, None if trk_u is None else trk_u.config, settings, analog)


def _prediction_chunk(model, unlearned, frame, truth, labels, config: IntentConfig, config_u: IntentConfig | None,
                      settings: EvaluationSettings, analog=None) -> PredictionSums:
    """One chunk of flights (module docstring, item 2): every report through the trackers, the
    scored reports (k ≡ 0 mod stride) scored."""
    ch = _Chunk.build(model, unlearned, frame, truth, labels, config, config_u, settings, analog)
    sums = PredictionSums.empty(settings)
    R = ch.R
    for k in range(int(ch.counts.max()) if len(ch.counts) else 0):
        live = np.flatnonzero(ch.counts > k)
        r = ch.starts[live] + k
        fids = [ch.ids[i] for i in live]
        args = (R["t"][r], R["east_m"][r], R["north_m"][r], R["alt_m"][r], R["v_east_mps"][r], R["v_north_mps"][r])
        out = ch.trk.update(fids, *args)
        out_u = ch.trk_u.update(fids, *args) if ch.trk_u is not None else None
        if k % int(settings.stride) == 0:
            _score_reports(ch, sums, k, live, fids, out, out_u)
    return sums


def _score_reports(ch: _Chunk, sums: PredictionSums, k: int, live, fids, out, out_u) -> None:
    """Score one batch of reports (report index k of the ``live`` flights of the chunk)."""
    settings = ch.settings
    la = np.asarray(settings.lookahead_s, float)
    valid = out.valid
    beh, kin = out.behavior, out.kinematics
    comp = valid & (beh.behavior == COMPLYING)
    pos_f = ch.positive[live]
    cats = {"tp": comp & pos_f, "tp_prior": comp & pos_f & out.has_history, "fp": comp & ~pos_f}
    scored = cats["tp"]
    sums.n_samples += int(valid.sum())
    sums.n_scored += int(scored.sum())
    sums.flights_scored |= {fids[i] for i in np.flatnonzero(scored)}
    tru, ok = ch.truth.at(live, out.t[:, None] + la[None, :])
    mask = ok & scored[:, None]
    pr = out.prediction
    baselines = [("state_only", pr.state_only), ("mode_only", pr.mode_only)]
    if ch.analog is not None and scored.any():
        sc = np.flatnonzero(scored)
        pa, pt = np.full(tru.shape, np.nan), np.full(tru.shape, np.nan)
        pa[sc] = _analog_prediction(ch.analog, kin.position[sc], kin.velocity[sc], ch.R, ch.starts[live][sc], k)
        pt[sc] = _analog_true_prediction(ch, live[sc], out.t[sc])
        baselines += [("analog", pa), ("analog_true", pt)]
    for name, pred in baselines:
        _add_error(sums, name, pred, tru, mask)
    main = _score_paths(ch, sums, out, cats, valid, comp, tru, mask)
    for name, pred in baselines:  # the protocols' pairs: where the main p_min's learned prediction is scored
        _add_error(sums, f"thesis_{name}", pred, tru, main["th_mask"])
        _add_error(sums, f"paths_{name}", pred, tru, mask, weight=main["paths_w"])
    _score_informed(ch, sums, out, scored, live, fids, tru, ok, main["found"])
    e2_u = _score_unlearned(ch, sums, out_u, scored, tru, mask, main["th_mask"], main["paths_w"])
    if scored.any():
        qd = int(np.argmin(np.abs(la - sums.detail_lookahead_s)))
        sc = np.flatnonzero(scored)
        d = sums.detail
        for name, pred in (("e2_state_only", pr.state_only), ("e2_mode_only", pr.mode_only),
                           ("e2_learned", main["mean"])):
            d[name].append(np.sum((pred[sc, qd] - tru[sc, qd]) ** 2, axis=-1))
        d["e2_unlearned"].append(e2_u[sc])
        d["dist_field_m"].append(np.hypot(kin.position[sc, 0], kin.position[sc, 1]))
        d["has_history"].append(out.has_history[sc].astype(float))
        d["path_end_s"].append(main["end"][sc])


def _score_paths(ch: _Chunk, sums: PredictionSums, out, cats, valid, comp, tru, mask) -> dict:
    """The learned model's paths at every p_min of the grid (search cost, RMS curves, durations).

    Returns
    -------
    dict
        ``mean`` (the main p_min's combined prediction), ``end`` (its most likely path's duration,
        NaN: none), ``th_mask`` (where the thesis protocol scores), ``found`` (paths and mean of
        the informed comparison's p_min).
    """
    settings = ch.settings
    beh, kin, pr = out.behavior, out.kinematics, out.prediction
    ma = ch.trk.ma
    scored = cats["tp"]
    T_bins = len(next(iter(sums.durations.values()))) - 1 if sums.durations else 0
    res = {"found": {}, "th_mask": mask, "paths_w": mask.astype(np.int64)}
    for p in settings.all_p_min:
        cfg = ch.config_p[p]
        ps = search_intent_paths(ma, beh.p_next, kin, comp, cfg)
        if p in settings.prediction_p_min:
            mean, most, traj, ml, (th_mean, th_most, th_ok, th_most_ok, pos) = _predict_paths(
                ma, ps, kin, cfg, pr.mode_only, thesis_window=(settings.t_max, NO_INTENT_WINDOW_S))
        elif p == settings.informed_p_min:
            mean, most, traj, ml = _predict_paths(ma, ps, kin, cfg, pr.mode_only)
        else:
            traj = build_trajectories(ma, ps, kin, cfg.trajectory)
        dur = np.minimum(traj.end_time, settings.t_max) if len(ps) else np.zeros(0)
        if p in settings.search_p_min:
            j = settings.search_p_min.index(p)
            for c, sel in cats.items():
                if not sel.any():
                    continue
                on_path = sel[ps.aircraft]
                sums.cost[c][j] += (ps.n_tested[sel].sum(), ps.n_added[sel].sum(), ps.n_paths[sel].sum(),
                                    dur[on_path].sum(), sel.sum())
        if p in settings.prediction_p_min:
            _add_error(sums, f"learned_pmin_{_key(p)}", mean, tru, mask)
            _add_error(sums, f"learned_most_likely_pmin_{_key(p)}", most, tru, mask)
            _add_error(sums, f"thesis_learned_pmin_{_key(p)}", th_mean, tru, mask & th_ok)
            _add_error(sums, f"thesis_learned_most_likely_pmin_{_key(p)}", th_most, tru, mask & th_most_ok)
            w = _score_thesis_paths(sums, p, ps, traj, pos, th_mean, th_most, th_most_ok, tru, mask, settings)
            if p == settings.main_p_min:
                res["th_mask"] = mask & th_ok
                res["paths_w"] = w
                on = scored[ps.aircraft] if len(ps) else np.zeros(0, bool)
                sums.loops += (int(on.sum()), int((loop_paths(traj, settings.t_max) & on).sum()) if len(ps) else 0)
            sums.n_intent[_key(p)] += int((scored & (ps.n_paths > 0)).sum())
        if p in settings.duration_p_min:
            _add_durations(sums.durations[_key(p)], ps, dur, valid, T_bins)
        if p == settings.informed_p_min:
            res["found"] = {"paths": ps, "mean": mean}
        if p == settings.main_p_min:
            res["mean"] = mean
            res["end"] = (np.where(ml >= 0, dur[np.maximum(ml, 0)], np.nan) if len(dur)
                          else np.full(len(ml), np.nan))
    return res


def _score_thesis_paths(sums: PredictionSums, p: float, ps, traj, pos, th_mean, th_most, th_most_ok, tru, mask,
                        settings: EvaluationSettings) -> np.ndarray:
    """The learned model at ``p`` under ``thesis_paths`` (:func:`thesis_paths_errors`); returns its
    (B, Q) sample weights."""
    la = np.asarray(settings.lookahead_s, float)
    short = la <= NO_INTENT_WINDOW_S
    if len(ps):
        cover = path_cover(traj, la, settings.t_max)
        e2p = np.sum((pos - tru[ps.aircraft]) ** 2, axis=-1)
        has = np.zeros(mask.shape, bool)
        np.logical_or.at(has, ps.aircraft, cover)
    else:
        cover, e2p, has = np.zeros((0, len(la)), bool), np.zeros((0, len(la))), np.zeros(mask.shape, bool)
    e2w = np.sum((th_mean - tru) ** 2, axis=-1)
    sse, w = thesis_paths_errors(e2p, ps.aircraft if len(ps) else np.zeros(0, np.int64), cover, e2w, has, short,
                                 mask)
    i = sums.methods.index(f"paths_learned_pmin_{_key(p)}")
    sums.sse[i] += sse
    sums.count[i] += w.sum(axis=0)
    _add_error(sums, f"paths_learned_most_likely_pmin_{_key(p)}", th_most, tru, mask & th_most_ok)
    return w


#: A predicted path flies a loop where one segment turns through more than this, rad (300°).
LOOP_TURN_RAD = np.deg2rad(300.0)


def loop_paths(traj, t_max: float) -> np.ndarray:
    """Which paths (n,) turn through more than :data:`LOOP_TURN_RAD` within one segment (an arc
    of rate ω for τ_a: heading change ω τ_a) that starts before ``t_max`` — the loops nobody flies."""
    turn = np.abs(traj.sigma) * np.abs(traj.omega) * traj.tau_a  # (n, K) rad
    return np.any((turn > LOOP_TURN_RAD) & (traj.t0 < t_max), axis=1)


def _analog_true_prediction(ch: "_Chunk", flights, t) -> np.ndarray:
    """The analog forecast (B, Q, 3) m from the *true* state at report times ``t`` (B,) s of the chunk's
    ``flights`` (B,): true position, velocity and past positions (clipped at the flight's first report;
    :func:`hier_intent.learning.analog.analog_features`' rule) — the bound a perfect estimator would give."""
    t0 = ch.R["t"][ch.starts[flights]]
    times = np.column_stack([t] + [np.maximum(t - h, t0) for h in ch.analog.history_s])
    pos, vel, ok = ch.truth.states_at(flights, times)
    out = np.full((len(flights), len(ch.analog.lookahead_s), 3), np.nan)
    good = ok.all(axis=1) & np.all(np.isfinite(vel[:, 0]), axis=1)
    if good.any():
        phi = ch.analog.features(pos[good, 0], vel[good, 0], [pos[good, j] for j in range(1, times.shape[1])])
        out[good] = pos[good, 0][:, None, :] + ch.analog.predict_features(phi)
    return out


def _add_durations(h, ps, dur, valid, T_bins: int) -> None:
    """Add the path durations of one search to the histogram ``h`` (fig. 6-8): an aircraft flying
    none of its paths' states (leaving: ``TrajectoryParams.exit_radius_m``) makes one no-intent
    prediction, like an aircraft without a path."""
    flown = np.zeros(len(valid), bool)
    if len(ps):
        np.logical_or.at(flown, ps.aircraft, dur > 0)
    no_intent = valid & ((ps.n_paths == 0) | ~flown)
    keep = flown[ps.aircraft] if len(ps) else np.zeros(0, bool)
    d = np.concatenate([dur[keep], np.full(int(no_intent.sum()), NO_INTENT_WINDOW_S)])
    h += np.bincount(np.minimum(np.floor(d).astype(np.int64), T_bins), minlength=T_bins + 1)


def _score_informed(ch: _Chunk, sums: PredictionSums, out, scored, live, fids, tru, ok, found) -> None:
    """Informed vs uninformed search: full-stop landings, goal known (table 6.1, fig. 6-9)."""
    settings = ch.settings
    inf_rows = scored & (ch.goal_idx[live] >= 0)
    if not inf_rows.any():
        return
    beh, kin = out.behavior, out.kinematics
    cfg = ch.config_p[settings.informed_p_min]
    psi = search_intent_paths(ch.trk.ma, beh.p_next, kin, inf_rows, cfg, np.where(inf_rows, ch.goal_idx[live], -1))
    mean_i, _, _, _ = _predict_paths(ch.trk.ma, psi, kin, cfg, out.prediction.mode_only)
    psu, mean_u = found["paths"], found["mean"]
    m = ok & inf_rows[:, None]
    inf = sums.informed
    for row, pred in ((0, mean_i), (1, mean_u)):
        e2 = np.sum((pred - tru) ** 2, axis=-1)
        inf["sse"][row] += np.where(m, e2, 0.0).sum(axis=0)
    inf["count"] += m.sum(axis=0)
    for row, ps in ((0, psi), (1, psu)):
        inf["paths"][row] += ps.n_paths[inf_rows].sum()
        inf["tested"][row] += ps.n_tested[inf_rows].sum()
        inf["added"][row] += ps.n_added[inf_rows].sum()
    inf["n"] += int(inf_rows.sum())
    inf["n_fallback"] += int((inf_rows & ~psi.informed).sum())
    inf["flights"] |= {fids[i] for i in np.flatnonzero(inf_rows)}


def _score_unlearned(ch: _Chunk, sums: PredictionSums, out_u, scored, tru, mask, th_mask, paths_w) -> np.ndarray:
    """The unlearned (FAA pattern) model at the same scored reports; returns its squared error at the
    detail look-ahead per aircraft (NaN where not scored)."""
    e2 = np.full(len(scored), np.nan)
    if out_u is None or not scored.any():
        return e2
    la = np.asarray(ch.settings.lookahead_s, float)
    qd = int(np.argmin(np.abs(la - sums.detail_lookahead_s)))
    rows = scored & out_u.valid
    ma, cfg = ch.trk_u.ma, ch.config_u
    ps = search_intent_paths(ma, out_u.behavior.p_next, out_u.kinematics, rows, cfg)
    mean, _, _, _ = _predict_paths(ma, ps, out_u.kinematics, cfg, out_u.prediction.mode_only)
    _add_error(sums, "unlearned", mean, tru, mask & rows[:, None])
    _add_error(sums, "thesis_unlearned", mean, tru, th_mask & rows[:, None])
    _add_error(sums, "paths_unlearned", mean, tru, mask & rows[:, None], weight=paths_w)
    sums.n_unlearned_intent += int((rows & (ps.n_paths > 0)).sum())
    return np.where(rows, np.sum((mean[:, qd] - tru[:, qd]) ** 2, axis=-1), np.nan)


def run_prediction(model: NavigationModel, reports: pd.DataFrame, truth: pd.DataFrame, labels: pd.DataFrame, *,
                   p_cl_min: float, tau_cl: float, unlearned: NavigationModel | None = None,
                   settings: EvaluationSettings = EvaluationSettings(), config=None, n_jobs=None,
                   progress: bool = False, analog=None) -> PredictionSums:
    """The prediction pass (module docstring, item 2) over every flight of a test set.

    Parameters
    ----------
    model : NavigationModel
        The learned model.
    reports, truth : DataFrame
        Canonical reports and truth tables of the same flights.
    labels : DataFrame
        :func:`flight_labels` of the truth.
    p_cl_min, tau_cl : float
        The classifier's operating point.
    unlearned : NavigationModel, optional
        The unlearned comparison model (FAA pattern); None: not scored. Inferred with its own
        record's settings (:meth:`IntentConfig.from_model`) and the learned model's estimator.
    settings : EvaluationSettings
    config : IntentConfig or EstimatorConfig, optional
        Default :meth:`IntentConfig.from_model` of the model (an EstimatorConfig replaces only its
        estimator). The look-aheads, t_max and the searches' p_min are the ``settings``'.
    n_jobs : int, optional
    progress : bool
    analog : hier_intent.learning.analog.AnalogForecaster, optional
        A fitted forecaster (look-aheads = ``settings.lookahead_s``) scored as the ``analog`` method
        from the estimated state and the reports' track at the same scored reports; None: not scored.

    Returns
    -------
    PredictionSums
    """
    global _ANALOG
    if analog is not None and tuple(float(v) for v in analog.lookahead_s) != tuple(settings.lookahead_s):
        raise ValueError("the analog forecaster's lookahead_s must equal settings.lookahead_s")

    jobs = resolve_n_jobs(n_jobs)
    cfg = resolve_config(model, config, p_cl_min=float(p_cl_min), tau_cl=float(tau_cl))
    cfg_u = (IntentConfig.from_model(unlearned, estimator=cfg.estimator, p_cl_min=float(p_cl_min), tau_cl=float(tau_cl))
             if unlearned is not None else None)
    reports = reports.assign(flight_id=reports["flight_id"].astype(str))
    truth = truth.assign(flight_id=truth["flight_id"].astype(str))
    missing = sorted(set(reports["flight_id"]) - set(labels.index))
    if missing:
        raise ValueError(f"flights without truth: {', '.join(missing[:5])}")
    by_r = dict(tuple(reports.groupby("flight_id", sort=False)))
    by_t = dict(tuple(truth.groupby("flight_id", sort=False)))
    empty_t = truth.iloc[:0]
    tasks = []
    for ch in flight_chunks(reports, jobs):
        fr = pd.concat([by_r[f] for f in ch], ignore_index=True)
        tr = pd.concat([by_t.get(f, empty_t) for f in ch], ignore_index=True)
        tasks.append((model, unlearned, fr, tr, labels.loc[ch], cfg, cfg_u, settings, analog))
    forked = jobs > 1 and len(tasks) > 1 and uses_fork() and active_executor() is None  # not on Dask workers
    if forked and analog is not None:  # forked workers inherit it: no copy per chunk
        tasks = [t[:-1] + ("inherit",) for t in tasks]
    _ANALOG = analog
    try:
        res = pool_map(_prediction_task, tasks, jobs, "predict", [len(t[2]) for t in tasks], progress)
    finally:
        _ANALOG = None
    total = PredictionSums.empty(settings)
    for r in res:
        total.add(r)
    return total


def _rms(sse, count):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(sse / np.maximum(count, 1)), np.nan)


def _list(a) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, float)]


def prediction_metrics(sums: PredictionSums, settings: EvaluationSettings) -> dict:
    """The ``prediction`` entry of the metrics JSON.

    Returns
    -------
    dict
        ``lookahead_s``; ``rms_error_m`` {method: list per look-ahead} with the INTERFACES names
        (``learned_pmin_0.05``, ``learned_pmin_0.2``, ``learned_most_likely`` = the most likely path
        at ``main_p_min``) and the extra p_min curves; ``n_scored_by_lookahead``; ``n_scored``
        (reports), ``n_flights``, ``intent_share`` {p_min: share of scored reports with ≥ 1 path},
        ``unlearned_intent_share``; ``stride``; ``duration_share`` (fig. 6-8);
        ``window_statements`` (the thesis's claims evaluated over the window).
    """
    la = sums.lookahead_s
    rms = {m: _rms(sums.sse[i], sums.count[i]) for i, m in enumerate(sums.methods)}
    out_rms = {}
    for m, v in rms.items():
        if (m.startswith(("thesis_", "paths_")) or m == "analog_true"
                or (m == "analog" and not sums.count[sums.methods.index(m)].any())):
            continue
        out_rms[m] = _list(v)
    out_rms["learned_most_likely"] = out_rms[f"learned_most_likely_pmin_{_key(settings.main_p_min)}"]
    lo, hi = settings.window_s
    w = (la >= lo) & (la <= hi)
    main = rms[f"learned_pmin_{_key(settings.main_p_min)}"]
    best_key = max(settings.prediction_p_min)
    best = rms[f"learned_pmin_{_key(best_key)}"]

    def share(cond):
        c = cond[w]
        fin = np.isfinite(c.astype(float))
        return float(np.mean(c)) if fin.any() else float("nan")

    with np.errstate(invalid="ignore"):
        stmt = {
            "share_of_window_learned_2x_below_state_only": share(2.0 * main < rms["state_only"]),
            "share_of_window_learned_2x_below_mode_only": share(2.0 * main < rms["mode_only"]),
            "share_of_window_learned_below_unlearned": share(main < rms["unlearned"]),
            "share_of_window_pmin_0.2_not_worse_than_0.05": share(best <= main * (1 + 1e-9)),
        }
    cnt = sums.count[sums.methods.index(f"learned_pmin_{_key(settings.main_p_min)}")]
    # the thesis protocol: the same claims where the learned prediction's window covers τ
    th = {m[len("thesis_"):]: v for m, v in rms.items() if m.startswith("thesis_")}
    th_main = th[f"learned_pmin_{_key(settings.main_p_min)}"]
    th_cnt = sums.count[sums.methods.index(f"thesis_learned_pmin_{_key(settings.main_p_min)}")]
    with np.errstate(invalid="ignore"):
        th_stmt = {
            "share_of_window_learned_2x_below_state_only": share(2.0 * th_main < th["state_only"]),
            "share_of_window_learned_2x_below_mode_only": share(2.0 * th_main < th["mode_only"]),
            "share_of_window_learned_below_unlearned": share(th_main < th["unlearned"]),
            "share_of_window_pmin_0.2_not_worse_than_0.05":
                share(th[f"learned_pmin_{_key(best_key)}"] <= th_main * (1 + 1e-9)),
        }
    th_rms = {m: _list(v) for m, v in th.items()}
    th_rms["learned_most_likely"] = th_rms[f"learned_most_likely_pmin_{_key(settings.main_p_min)}"]
    thesis_protocol = {
        "definition": "thesis §5.4.2/§6.1.3: a path predicts up to its own duration (arrival at the last "
                      "state alg. 5 found, ≤ t_max); at look-ahead τ the prediction is the probability-weighted "
                      "mean over the paths lasting to τ, scored only where one exists (always up to the 40 s "
                      "minimum window); every method is scored on those same (report, τ) pairs",
        "rms_error_m": th_rms,
        "n_scored_by_lookahead": [int(v) for v in th_cnt],
        "coverage_by_lookahead": [float(a / b) if b else None for a, b in zip(th_cnt, cnt)],
        "window_statements": th_stmt,
    }
    protocols = prediction_protocols(sums, settings, thesis_protocol["definition"])
    return {
        "lookahead_s": [float(v) for v in la],
        "rms_error_m": out_rms,
        "n_scored_by_lookahead": [int(v) for v in cnt],
        "n_scored": int(sums.n_scored), "n_flights": len(sums.flights_scored),
        "intent_share": {k: (v / sums.n_scored if sums.n_scored else float("nan")) for k, v in sums.n_intent.items()},
        "unlearned_intent_share": (sums.n_unlearned_intent / sums.n_scored if sums.n_scored else float("nan")),
        "stride": int(settings.stride),
        "error": "3-D distance between predicted and true position at t + look-ahead (m)",
        "duration_share": duration_share(sums),
        "breakdown_lookahead_s": float(sums.detail_lookahead_s),
        "breakdown": prediction_breakdown(sums),
        "window_s": list(settings.window_s),
        "window_statements": stmt,
        "thesis_protocol": thesis_protocol,
        "protocols": protocols,
        "loop_share": {"paths": int(sums.loops[0]),
                       "share_over_300deg_in_one_segment": (float(sums.loops[1] / sums.loops[0]) if sums.loops[0]
                                                            else None),
                       "p_min": float(settings.main_p_min)},
    }


#: The prediction protocols (docs/interfaces.md "Prediction protocols"): prefix of their methods in
#: :attr:`PredictionSums.methods` (whole_window: from the strict sums) and their definitions.
PROTOCOLS = {
    "strict": ("", "the combined prediction (probability-weighted mean over every path with P ≥ p_min) at t + τ "
                   "at every scored report where the flight still exists"),
    "thesis_paths": ("paths_", "thesis §6.1.3 as read: RMS at τ over every (report, path) whose path lasts ≥ τ "
                               "(arrival at the last state the search found, ≤ t_max), each path counted once with "
                               "its own error; inside the 40 s minimum window a report without such a path counts "
                               "once with its all-path mean (or the no-intent propagation); every other method is "
                               "scored on the same (report, τ) pairs, each weighted by the learned model's number of "
                               "samples there (p_min 0.05)"),
    "thesis_mean": ("thesis_", None),
    "whole_window": ("", "RMS over every look-ahead τ' ≤ τ of the strict errors"),
}


def _protocol_rms(sums: PredictionSums, prefix: str, cumulative: bool) -> tuple[dict, dict]:
    """RMS per method {name: (Q,)} and counts of one protocol (``analog`` named ``analog_estimated``)."""
    rms, cnt = {}, {}
    for i, m in enumerate(sums.methods):
        if prefix and not m.startswith(prefix):
            continue
        if not prefix and m.startswith(("thesis_", "paths_")):
            continue
        name = m[len(prefix):]
        name = "analog_estimated" if name == "analog" else name
        if name.startswith("analog") and not sums.count[i].any():
            continue
        rms[name] = whole_window_rms(sums.sse[i], sums.count[i]) if cumulative else _rms(sums.sse[i], sums.count[i])
        cnt[name] = np.cumsum(sums.count[i]) if cumulative else sums.count[i]
    return rms, cnt


def _window_statements(rms: dict, main: str, best: str, w: np.ndarray) -> dict:
    """The thesis's claims over the window ``w`` (Q,) bool for one protocol's RMS curves."""
    def share(cond):
        c = cond[w]
        return float(np.mean(c)) if np.isfinite(c.astype(float)).any() else float("nan")

    with np.errstate(invalid="ignore"):
        out = {"share_of_window_learned_2x_below_state_only": share(2.0 * rms[main] < rms["state_only"]),
               "share_of_window_learned_2x_below_mode_only": share(2.0 * rms[main] < rms["mode_only"]),
               "share_of_window_learned_below_unlearned": share(rms[main] < rms["unlearned"]),
               "share_of_window_pmin_0.2_not_worse_than_0.05": share(rms[best] <= rms[main] * (1 + 1e-9))}
        if "analog_estimated" in rms:
            out["share_of_window_learned_within_5pct_of_analog_estimated"] = share(
                rms[main] <= 1.05 * rms["analog_estimated"])
    return out


def prediction_protocols(sums: PredictionSums, settings: EvaluationSettings, thesis_mean_definition: str) -> dict:
    """``prediction.protocols`` (docs/interfaces.md): per protocol of :data:`PROTOCOLS` ``definition``,
    ``lookahead_s``, ``rms_error_m`` {method: (Q,)} (the strict methods, ``learned_most_likely`` = the most
    likely path at ``main_p_min``, ``analog_estimated`` / ``analog_true`` where scored),
    ``n_scored_by_lookahead`` ((report, τ) pairs the main learned curve scores; whole_window: cumulative),
    ``coverage_by_lookahead`` (those pairs / the strict protocol's), ``window_statements``; thesis_paths
    also ``n_samples_by_lookahead`` ((report, path, τ) samples)."""
    la = sums.lookahead_s
    main = f"learned_pmin_{_key(settings.main_p_min)}"
    best = f"learned_pmin_{_key(max(settings.prediction_p_min))}"
    w = (la >= settings.window_s[0]) & (la <= settings.window_s[1])
    strict_n = sums.count[sums.methods.index(main)]
    out = {}
    for name, (prefix, definition) in PROTOCOLS.items():
        rms, cnt = _protocol_rms(sums, prefix, name == "whole_window")
        rms["learned_most_likely"] = rms[f"learned_most_likely_pmin_{_key(settings.main_p_min)}"]
        if name == "thesis_paths":  # pairs: where the learned samples exist (thesis_mean's pairs)
            pairs = sums.count[sums.methods.index(f"thesis_{main}")]
        else:
            pairs = cnt[main]
        ref = np.cumsum(strict_n) if name == "whole_window" else strict_n
        out[name] = {"definition": definition or thesis_mean_definition, "lookahead_s": [float(v) for v in la],
                     "rms_error_m": {m: _list(v) for m, v in rms.items()},
                     "n_scored_by_lookahead": [int(v) for v in pairs],
                     "coverage_by_lookahead": [float(a / b) if b else None for a, b in zip(pairs, ref)],
                     "window_statements": _window_statements(rms, main, best, w)}
        if name == "thesis_paths":
            out[name]["n_samples_by_lookahead"] = [int(v) for v in cnt[main]]
    return out


def prediction_breakdown(sums: PredictionSums) -> list[dict]:
    """RMS error at the detail look-ahead (200 s) by where the scored report is (horizontal distance
    from the field: < 3 km, 3–8 km, ≥ 8 km), by whether it has a valid prior observation, and by
    whether the most likely path ends before the look-ahead (the rest is the straight extrapolation
    after the last state).

    Returns
    -------
    list of dict
        ``group``, ``n`` (reports with truth at the look-ahead), ``share``, and ``rms_<method>`` for
        ``state_only``, ``mode_only``, ``learned``, ``unlearned``.
    """
    d = sums.detail_frame()
    if len(d) == 0:
        return []
    d = d[np.isfinite(d["e2_learned"])]
    n_all = max(len(d), 1)
    tau = sums.detail_lookahead_s
    groups = [("all", np.ones(len(d), bool)),
              ("< 3 km from the field", d["dist_field_m"] < 3000.0),
              ("3–8 km", (d["dist_field_m"] >= 3000.0) & (d["dist_field_m"] < 8000.0)),
              ("≥ 8 km", d["dist_field_m"] >= 8000.0),
              ("valid prior observation", d["has_history"] > 0.5),
              ("no prior observation", d["has_history"] <= 0.5),
              (f"most likely path ends before {tau:g} s", d["path_end_s"] < tau),
              (f"most likely path reaches {tau:g} s", d["path_end_s"] >= tau),
              ("no path (mode-only fallback)", ~np.isfinite(d["path_end_s"]))]
    out = []
    for name, sel in groups:
        sel = np.asarray(sel, bool)
        row = {"group": name, "n": int(sel.sum()), "share": float(sel.sum() / n_all)}
        for m in ("state_only", "mode_only", "learned", "unlearned"):
            v = d[f"e2_{m}"].to_numpy()[sel]
            v = v[np.isfinite(v)]
            row[f"rms_{m}"] = float(np.sqrt(v.mean())) if len(v) else float("nan")
        out.append(row)
    return out


def duration_share(sums: PredictionSums) -> dict:
    """Share of predicted paths with duration ≥ d (fig. 6-8): {p_min: {"duration_s", "share"}}."""
    out = {}
    for k, h in sums.durations.items():
        n = h.sum()
        surv = np.cumsum(h[::-1])[::-1] / n if n else np.full(len(h), np.nan)
        out[k] = {"duration_s": list(range(len(h))), "share": _list(surv), "n_paths": int(n)}
    return out


def informed_metrics(sums: PredictionSums) -> dict:
    """The ``informed`` entry (ratios informed / uninformed; table 6.1, fig. 6-9)."""
    inf = sums.informed
    n = inf["n"]
    if n == 0:
        return {"n_reports": 0, "n_flights": 0}
    rms_i = _rms(inf["sse"][0], inf["count"])
    rms_u = _rms(inf["sse"][1], inf["count"])
    per = {k: (inf[k] / n).tolist() for k in ("paths", "tested", "added")}
    ratio = lambda a, b: float(a / b) if b > 0 else float("nan")  # noqa: E731
    return {
        "paths_ratio": ratio(per["paths"][0], per["paths"][1]),
        "states_sampled_ratio": ratio(per["tested"][0], per["tested"][1]),
        "states_added_ratio": ratio(per["added"][0], per["added"][1]),
        "peak_rms_ratio": ratio(np.nanmax(rms_i), np.nanmax(rms_u)) if np.isfinite(rms_u).any() else float("nan"),
        "mean_paths": {"informed": per["paths"][0], "uninformed": per["paths"][1]},
        "mean_states_sampled": {"informed": per["tested"][0], "uninformed": per["tested"][1]},
        "mean_states_added": {"informed": per["added"][0], "uninformed": per["added"][1]},
        "peak_rms_m": {"informed": float(np.nanmax(rms_i)), "uninformed": float(np.nanmax(rms_u))},
        "rms_error_m": {"informed": _list(rms_i), "uninformed": _list(rms_u)},
        "lookahead_s": [float(v) for v in sums.lookahead_s],
        "fallback_share": inf["n_fallback"] / n,
        "n_reports": int(n), "n_flights": len(inf["flights"]),
    }


def search_cost_metrics(sums: PredictionSums) -> list[dict]:
    """The ``search_cost`` entry: per p_min, mean states tested and added per search (true
    positives), with the TP-with-prior and false-positive figures (figs. 6-4, 6-5)."""
    out = []
    for j, p in enumerate(sums.p_grid):
        row = {"p_min": float(p)}
        for c, prefix in (("tp", ""), ("tp_prior", "with_prior_"), ("fp", "false_positive_")):
            tested, added, paths, dur, n = sums.cost[c][j]
            row[f"{prefix}states_tested"] = float(tested / n) if n else float("nan")
            row[f"{prefix}states_added"] = float(added / n) if n else float("nan")
            row[f"{prefix}paths"] = float(paths / n) if n else float("nan")
            row[f"{prefix}mean_path_duration_s"] = float(dur / paths) if paths else float("nan")
            row[f"{prefix}n_searches"] = int(n)
        out.append(row)
    return out


# ====================================================================== all of it
def history_rule(model, settings: EvaluationSettings) -> bool:
    """Alg. 4's no-history rule of the sweep: the settings' override, else the model's
    (:meth:`IntentConfig.from_model` ``matching.no_history_resets``; ``model`` may be an IntentConfig)."""
    if settings.no_history_resets is not None:
        return bool(settings.no_history_resets)
    cfg = model if isinstance(model, IntentConfig) else IntentConfig.from_model(model)
    return cfg.matching.no_history_resets


def unlearned_model(model: NavigationModel, config: IntentConfig | None = None) -> NavigationModel:
    """The unlearned comparison: :func:`hier_intent.faa_pattern.faa_pattern_model` of the model's airport
    carrying the model's matching settings (gate, no-history rule, start states, distance-term
    ceiling — not its learned entry points) in its record
    (:func:`hier_intent.inference.matching.with_inference_settings`)."""
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.inference.matching import with_inference_settings

    m = (IntentConfig.from_model(model) if config is None else config).matching
    return with_inference_settings(faa_pattern_model(model.airport), m.match_gate_sigma, m.no_history_resets,
                                   start_state_min=m.start_state_min, q_dist_sd_max_m=m.q_dist_sd_max_m)


def evaluate_dataset(model: NavigationModel, reports: pd.DataFrame, truth: pd.DataFrame, *, unlearned=None,
                     settings: EvaluationSettings = EvaluationSettings(), chosen: dict | None = None,
                     n_jobs=None, progress: bool = False, reference_classifier: bool = True,
                     analog=None) -> tuple[dict, dict]:
    """Classifier, prediction, informed search and search cost of a model on a test set.

    Parameters
    ----------
    model : NavigationModel
    reports, truth : DataFrame
    unlearned : NavigationModel, optional
        The unlearned comparison (default: :func:`hier_intent.faa_pattern.faa_pattern_model` of the
        model's airport, with the model's inference settings, :func:`unlearned_model`).
    settings : EvaluationSettings
    chosen : dict, optional
        Fixed operating point ``{"p_cl_min", "tau_cl_s"}`` (default: chosen from the sweep).
    n_jobs : int, optional
    progress : bool
    reference_classifier : bool
        Also sweep the classifier with the unlearned model (``classifier["unlearned_reference"]``).
    analog : hier_intent.learning.analog.AnalogForecaster, optional
        Also score the analog forecast (:func:`run_prediction`).

    Returns
    -------
    metrics : dict
        ``classifier``, ``prediction``, ``informed``, ``search_cost`` (docs/interfaces.md).
    raw : dict
        ``records`` (classification records), ``sums`` (PredictionSums), ``labels``.
    """
    labels = flight_labels(truth)
    cfg = IntentConfig.from_model(model)
    if unlearned is None:  # the unlearned FAA-pattern model, inferred with the model's online-inference settings
        unlearned = unlearned_model(model, cfg)
    rec = record_classification(model, reports, config=cfg, n_jobs=n_jobs, progress=progress)
    cl = classifier_metrics(rec, labels, settings, chosen, history_rule(model, settings))
    if reference_classifier:
        rec_u = record_classification(unlearned, reports, config=cfg.estimator, n_jobs=n_jobs, progress=progress,
                                      desc="classify (unlearned)")
        ref = classifier_metrics(rec_u, labels, settings, None, history_rule(unlearned, settings))
        cl["unlearned_reference"] = {k: ref[k] for k in ("roc", "tpr_at_fpr_0.05", "tpr_at_fpr_0.05_by_tau",
                                                         "at_p_cl_min_1e-4_tau_0", "chosen")}
    ch = cl["chosen"]
    sums = run_prediction(model, reports, truth, labels, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                          unlearned=unlearned, settings=settings, config=cfg, n_jobs=n_jobs, progress=progress,
                          analog=analog)
    metrics = {"classifier": cl, "prediction": prediction_metrics(sums, settings),
               "informed": informed_metrics(sums), "search_cost": search_cost_metrics(sums)}
    return metrics, {"records": rec, "sums": sums, "labels": labels}

