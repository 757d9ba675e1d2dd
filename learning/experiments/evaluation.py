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
   generation itself from the tracker's output (``behavior.p_next``, ``kinematics``) with the
   same public functions the tracker uses (:func:`hier_intent.inference.search.search_paths`,
   :func:`hier_intent.inference.trajectory.build_trajectories`, :func:`~hier_intent.inference.trajectory.combine_paths`):

   * **scored set** — reports of complying flights classified complying (true positives), with
     a state estimate; the error at look-ahead τ is the 3-D distance between the predicted and
     the true position at t + τ, counted only where the flight still exists at t + τ (so long
     look-aheads are scored on the longer flights). RMS over the scored set per τ.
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

import multiprocessing
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from hier_intent.navigation import NavigationModel
from hier_intent.inference.baselines import NO_INTENT_WINDOW_S
from hier_intent.inference.classifier import COMPLYING, classification_rates, effective_k_man
from hier_intent.inference.extraction import available_cores
from hier_intent.inference.search import SearchParams, search_paths
from hier_intent.inference.tracker import IntentTracker, classify_reports
from hier_intent.inference.trajectory import build_trajectories, combine_paths

__all__ = ["EvaluationSettings", "flight_labels", "record_classification", "classifier_metrics",
           "choose_operating_point", "tpr_at_fpr", "run_prediction", "PredictionSums", "prediction_metrics",
           "informed_metrics", "search_cost_metrics", "duration_share", "prediction_breakdown", "evaluate_dataset", "method_names",
           "flight_chunks", "pool_map", "resolve_n_jobs", "history_rule"]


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
    chosen_tau_cl: float = 10.0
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
    """Run ``fn(task)`` for every task (a process pool when n_jobs > 1); results in task order."""
    from tqdm.auto import tqdm

    bar = tqdm(total=int(sum(weights)), desc=desc, unit="report", disable=not progress)
    out = [None] * len(tasks)
    try:
        if n_jobs <= 1 or len(tasks) <= 1:
            for i, t in enumerate(tasks):
                out[i] = fn(t)
                bar.update(weights[i])
        else:
            # fork (the workers run numpy only); Python ≥ 3.12 warns about forking a threaded parent
            methods = multiprocessing.get_all_start_methods()
            ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r".*fork\(\) may lead to deadlocks",
                                        category=DeprecationWarning)
                with ProcessPoolExecutor(max_workers=min(n_jobs, len(tasks)), mp_context=ctx) as ex:
                    futs = {ex.submit(fn, t): i for i, t in enumerate(tasks)}
                    for fu in as_completed(futs):
                        i = futs[fu]
                        out[i] = fu.result()
                        bar.update(weights[i])
    finally:
        bar.close()
    return out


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
        rec = classify_reports(model, frame, estimator_config=config)
    return rec[["flight_id", "t", "log_q1_best", "k_man", "has_history", "has_prior"]], len(frame)


def record_classification(model: NavigationModel, reports: pd.DataFrame, *, config=None, n_jobs=None,
                          progress: bool = False, desc: str = "classify") -> pd.DataFrame:
    """Every report of every flight through the classifier chain (module docstring, item 1).

    Parameters
    ----------
    model : NavigationModel
    reports : DataFrame
        Canonical reports table.
    config : EstimatorConfig, optional
        Default :func:`hier_intent.inference.extraction.estimator_config_for` of the reports.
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
    from hier_intent.inference.extraction import estimator_config_for

    jobs = resolve_n_jobs(n_jobs)
    cfg = estimator_config_for(reports) if config is None else config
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
    """The ``classifier`` entry of the metrics JSON (INTERFACES.md) and the sweep behind figs. 6-1–6-3.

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


def _truth_at(keys, span, t0, tpos, flights, times):
    """True positions of ``flights`` (B,) at ``times`` (B, Q): (B, Q, 3) and a (B, Q) mask (the flight
    has a truth row within 0.5 s of the time)."""
    target = flights[:, None] * span + (times - t0)
    if len(keys) == 0:
        return np.full(times.shape + (3,), np.nan), np.zeros(times.shape, bool)
    j = np.clip(np.searchsorted(keys, target - 0.5), 0, len(keys) - 1)
    ok = np.abs(keys[j] - target) <= 0.5
    pos = np.where(ok[..., None], tpos[j], np.nan)
    return pos, ok


def _predict_paths(ma, paths, kin, traj_params, la, fallback, thesis_window=None):
    """Mean and most likely predicted positions (B, Q, 3) as the tracker forms them
    (:func:`hier_intent.inference.tracker.predict`), the path trajectories and each aircraft's most likely
    path row (−1: none). With ``thesis_window = (t_max, min_window)`` also the thesis-protocol
    prediction (:func:`_thesis_window`): its mean, most likely path and their (B, Q) masks."""
    traj = build_trajectories(ma, paths, kin, traj_params)
    pos = traj.positions(la)
    ts = combine_paths(paths, pos, traj.within_path(la), la,
                       residual=fallback if getattr(traj_params, "residual_candidate", False) else None,
                       residual_window_s=traj_params.residual_window_s)
    has = paths.n_paths > 0
    mean = np.where(has[:, None, None], ts.mean, fallback)
    most = np.where(has[:, None, None], ts.most_likely, fallback)
    if thesis_window is None:
        return mean, most, traj, ts.most_likely_path
    thesis = _thesis_window(paths, pos, traj, la, ts.most_likely_path, mean, most, fallback, *thesis_window)
    return mean, most, traj, ts.most_likely_path, thesis


def _thesis_window(paths, pos, traj, la, ml, mean_all, most_all, fallback, t_max: float, min_window: float):
    """The thesis's variable prediction window (thesis §5.4.2, §6.1.3; THESIS.md §6–7).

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
    dur = np.minimum(traj.searched_end_time, t_max)  # (n,) s
    cover = la[None, :] <= dur[:, None] + 1e-9  # (n, Q)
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


def _add_error(sums: PredictionSums, method: str, pred, truth, mask) -> None:
    i = sums.methods.index(method)
    e2 = np.sum((pred - truth) ** 2, axis=-1)
    m = mask & np.isfinite(e2)
    sums.sse[i] += np.where(m, e2, 0.0).sum(axis=0)
    sums.count[i] += m.sum(axis=0)


#: The analog forecaster of the running :func:`run_prediction` (forked workers inherit it instead of
#: receiving a copy per chunk).
_ANALOG = None


def _prediction_task(task):
    (model, unlearned, frame, truth, labels, config, settings, p_cl_min, tau_cl, analog) = task
    with threadpool_limits(limits=1):
        return _prediction_chunk(model, unlearned, frame, truth, labels, config, settings, p_cl_min, tau_cl,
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


def _prediction_chunk(model, unlearned, frame, truth, labels, config, settings: EvaluationSettings,
                      p_cl_min, tau_cl, analog=None) -> PredictionSums:
    """One chunk of flights (module docstring, item 2)."""
    la = np.asarray(settings.lookahead_s, float)
    sums = PredictionSums.empty(settings)
    ids = frame["flight_id"].astype(str).value_counts(sort=False).sort_values(ascending=False,
                                                                             kind="stable").index.tolist()
    rcols = ("t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")
    starts, counts, R = _flight_arrays(frame, ids, rcols)
    tstarts, tcounts, T = _flight_arrays(truth, ids, ("t", "east_m", "north_m", "alt_m"))
    tpos = np.column_stack([T["east_m"], T["north_m"], T["alt_m"]])
    keys, span, t0 = _truth_keys(tstarts, tcounts, T["t"])
    positive = labels["positive"].reindex(ids).to_numpy(bool)
    trkL = IntentTracker(model, config, p_min=settings.main_p_min, horizon_s=settings.t_max, lookahead_s=la,
                         p_cl_min=p_cl_min, tau_cl=tau_cl, search=False)
    trkF = (IntentTracker(unlearned, config, p_min=settings.unlearned_p_min, horizon_s=settings.t_max,
                          lookahead_s=la, p_cl_min=p_cl_min, tau_cl=tau_cl, search=False)
            if unlearned is not None else None)
    goal_idx = np.full(len(ids), -1, np.int64)
    full = labels["full_stop"].reindex(ids).to_numpy(bool)
    for i, f in enumerate(ids):
        if full[i]:
            g = labels.loc[f, "goal"]
            goal_idx[i] = trkL.goal_indices([f"threshold_{g}"], 1)[0]
    ma, tp = trkL.ma, trkL.params.trajectory
    qd = int(np.argmin(np.abs(la - sums.detail_lookahead_s)))
    p_all = settings.all_p_min
    T_bins = len(next(iter(sums.durations.values()))) - 1 if sums.durations else 0
    for k in range(int(counts.max()) if len(counts) else 0):
        live = np.flatnonzero(counts > k)
        r = starts[live] + k
        fids = [ids[i] for i in live]
        args = (R["t"][r], R["east_m"][r], R["north_m"][r], R["alt_m"][r], R["v_east_mps"][r], R["v_north_mps"][r])
        out = trkL.update(fids, *args)
        outF = trkF.update(fids, *args) if trkF is not None else None
        if k % int(settings.stride):
            continue
        valid = out.valid
        beh, kin = out.behavior, out.kinematics
        comp = valid & (beh.behavior == COMPLYING)
        pos_f = positive[live]
        cats = {"tp": comp & pos_f, "tp_prior": comp & pos_f & out.has_history, "fp": comp & ~pos_f}
        scored = cats["tp"]
        sums.n_samples += int(valid.sum())
        sums.n_scored += int(scored.sum())
        sums.flights_scored |= {fids[i] for i in np.flatnonzero(scored)}
        tru, ok = _truth_at(keys, span, t0, tpos, live, out.t[:, None] + la[None, :])
        mask = ok & scored[:, None]
        pr = out.prediction
        _add_error(sums, "state_only", pr.state_only, tru, mask)
        _add_error(sums, "mode_only", pr.mode_only, tru, mask)
        if analog is not None and scored.any():
            sc = np.flatnonzero(scored)
            pa = np.full(tru.shape, np.nan)
            pa[sc] = _analog_prediction(analog, kin.position[sc], kin.velocity[sc], R, starts[live][sc], k)
            _add_error(sums, "analog", pa, tru, mask)
        spd = tp.speed(kin.speed)
        found = {}
        for p in p_all:
            ps = search_paths(ma, beh.p_next, kin.position, spd, SearchParams(p_min=p, t_max=settings.t_max),
                              active=comp)
            need_pos = p in settings.prediction_p_min or p == settings.informed_p_min
            if p in settings.prediction_p_min:
                mean, most, traj, ml, (th_mean, th_most, th_ok, th_most_ok) = _predict_paths(
                    ma, ps, kin, tp, la, pr.mode_only, thesis_window=(settings.t_max, NO_INTENT_WINDOW_S))
            elif need_pos:
                mean, most, traj, ml = _predict_paths(ma, ps, kin, tp, la, pr.mode_only)
            else:
                traj = build_trajectories(ma, ps, kin, tp)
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
                if p == settings.main_p_min:
                    th_mask = mask & th_ok
                    _add_error(sums, "thesis_state_only", pr.state_only, tru, th_mask)
                    _add_error(sums, "thesis_mode_only", pr.mode_only, tru, th_mask)
                sums.n_intent[_key(p)] += int((scored & (ps.n_paths > 0)).sum())
            if p in settings.duration_p_min:
                h = sums.durations[_key(p)]
                # an aircraft flying none of its paths' states (leaving: TrajectoryParams.exit_radius_m)
                # makes one no-intent prediction, like an aircraft without a path
                flown = np.zeros(len(live), bool)
                if len(ps):
                    np.logical_or.at(flown, ps.aircraft, dur > 0)
                no_intent = valid & ((ps.n_paths == 0) | ~flown)
                keep = flown[ps.aircraft] if len(ps) else np.zeros(0, bool)
                d = np.concatenate([dur[keep], np.full(int(no_intent.sum()), NO_INTENT_WINDOW_S)])
                h += np.bincount(np.minimum(np.floor(d).astype(np.int64), T_bins), minlength=T_bins + 1)
            if p == settings.informed_p_min:
                found = {"paths": ps, "mean": mean}
            if p == settings.main_p_min:
                main_mean = mean
                main_end = np.where(ml >= 0, dur[np.maximum(ml, 0)], np.nan) if len(dur) else np.full(len(ml), np.nan)
        # informed vs uninformed: full-stop landings, goal known (table 6.1, fig. 6-9)
        inf_rows = scored & (goal_idx[live] >= 0)
        if inf_rows.any():
            gi = np.where(inf_rows, goal_idx[live], -1)
            psi = search_paths(ma, beh.p_next, kin.position, spd,
                               SearchParams(p_min=settings.informed_p_min, t_max=settings.t_max), active=inf_rows,
                               goal=gi)
            mean_i, _, _, _ = _predict_paths(ma, psi, kin, tp, la, pr.mode_only)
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
        # the unlearned (FAA pattern) model at the same scored reports
        e2F = np.full(len(live), np.nan)
        if outF is not None and scored.any():
            rowsF = scored & outF.valid
            psF = search_paths(trkF.ma, outF.behavior.p_next, outF.kinematics.position,
                               trkF.params.trajectory.speed(outF.kinematics.speed),
                               SearchParams(p_min=settings.unlearned_p_min, t_max=settings.t_max), active=rowsF)
            meanF, _, _, _ = _predict_paths(trkF.ma, psF, outF.kinematics, trkF.params.trajectory, la,
                                         outF.prediction.mode_only)
            _add_error(sums, "unlearned", meanF, tru, mask & rowsF[:, None])
            _add_error(sums, "thesis_unlearned", meanF, tru, th_mask & rowsF[:, None])
            sums.n_unlearned_intent += int((rowsF & (psF.n_paths > 0)).sum())
            e2F = np.where(rowsF, np.sum((meanF[:, qd] - tru[:, qd]) ** 2, axis=-1), np.nan)
        if scored.any():
            sc = np.flatnonzero(scored)
            d = sums.detail
            for name, pred in (("e2_state_only", pr.state_only), ("e2_mode_only", pr.mode_only),
                               ("e2_learned", main_mean)):
                d[name].append(np.sum((pred[sc, qd] - tru[sc, qd]) ** 2, axis=-1))
            d["e2_unlearned"].append(e2F[sc])
            d["dist_field_m"].append(np.hypot(kin.position[sc, 0], kin.position[sc, 1]))
            d["has_history"].append(out.has_history[sc].astype(float))
            d["path_end_s"].append(main_end[sc])
    return sums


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
        The unlearned comparison model (FAA pattern); None: not scored.
    settings : EvaluationSettings
    config : EstimatorConfig, optional
        Default :func:`hier_intent.inference.extraction.estimator_config_for` of the reports.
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
    from hier_intent.inference.extraction import estimator_config_for

    if analog is not None and tuple(float(v) for v in analog.lookahead_s) != tuple(settings.lookahead_s):
        raise ValueError("the analog forecaster's lookahead_s must equal settings.lookahead_s")

    jobs = resolve_n_jobs(n_jobs)
    cfg = estimator_config_for(reports) if config is None else config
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
        tasks.append((model, unlearned, fr, tr, labels.loc[ch], cfg, settings, float(p_cl_min), float(tau_cl),
                      analog))
    forked = jobs > 1 and len(tasks) > 1 and "fork" in multiprocessing.get_all_start_methods()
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
        if m.startswith("thesis_") or (m == "analog" and not sums.count[sums.methods.index(m)].any()):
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
    }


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
def history_rule(model: NavigationModel, settings: EvaluationSettings) -> bool:
    """Alg. 4's no-history rule of the sweep: the settings' override, else the model's record."""
    if settings.no_history_resets is not None:
        return bool(settings.no_history_resets)
    from hier_intent.inference.matching import NO_HISTORY_KEY

    rec = model.learner if isinstance(model.learner, dict) else {}
    return bool(rec.get(NO_HISTORY_KEY, False))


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
        model's airport, with the model's inference settings, :func:`hier_intent.inference.matching.with_inference_settings`).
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
        ``classifier``, ``prediction``, ``informed``, ``search_cost`` (INTERFACES.md).
    raw : dict
        ``records`` (classification records), ``sums`` (PredictionSums), ``labels``.
    """
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.inference.extraction import estimator_config_for

    labels = flight_labels(truth)
    cfg = estimator_config_for(reports)
    if unlearned is None:
        # the unlearned FAA-pattern model, inferred with the same online-inference settings as the model
        from hier_intent.inference.matching import (DIST_SD_MAX_KEY, MATCH_GATE_KEY, NO_HISTORY_KEY, START_STATES_KEY,
                                        with_inference_settings)

        rec = model.learner if isinstance(model.learner, dict) else {}
        unlearned = with_inference_settings(faa_pattern_model(model.airport), rec.get(MATCH_GATE_KEY),
                                            rec.get(NO_HISTORY_KEY), start_state_min=rec.get(START_STATES_KEY),
                                            q_dist_sd_max_m=rec.get(DIST_SD_MAX_KEY))
    rec = record_classification(model, reports, config=cfg, n_jobs=n_jobs, progress=progress)
    cl = classifier_metrics(rec, labels, settings, chosen, history_rule(model, settings))
    if reference_classifier:
        rec_u = record_classification(unlearned, reports, config=cfg, n_jobs=n_jobs, progress=progress,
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

