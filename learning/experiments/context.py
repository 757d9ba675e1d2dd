"""What a context prior is worth: ``hier-intent context`` (docs/context.md; docs/interfaces.md,
"Traffic and context").

``hier-intent context --train DIR --test DIR --out DIR [--context LIST]`` learns the navigation
model once on the training directory, then a context prior for every entry of LIST (``none``, each
named context, and all of them together), and scores each on the test flights with one streaming
pass of the tracker (:class:`hier_intent.inference.tracker.IntentTracker`) per entry:

* **goal log score** — the mean over scored reports of log P(true goal). The goal of a report
  is where the aircraft's current leg ends: the runway it touches down on next (a touch-and-go
  counts), or "none" when it never lands again (a departure, a transit), read from the
  simulated truth (:func:`next_goal_labels`; the reports of complying aircraft in the air are
  scored). P(goal) comes from the tracker's outputs: its distribution of the next navigation
  state P(s(1)) (``IntentUpdate.p_next``, tilted by the prior) and the model's first-passage
  probabilities h[s, g] = p(the chain from s reaches threshold g before any other threshold) of
  the transitions tilted by the prior (:func:`hier_intent.dbn.absorption_probabilities`,
  :func:`hier_intent.priors.tilt_rows`), with the prior's goal log-weights v_g(x)
  (:meth:`hier_intent.priors.ContextPrior.goal_log_weights`) and an explicit "none" bucket of
  weight e⁰ (goal states: docs/thesis.md §5)::

      P(g) = Σ_s P(s(1) = s) ĥ[s, g],   ĥ[s, ·] = [h[s, g] e^{v_g} …, 1 − Σ_g h[s, g]] / H(s)

  (H(s) the row sum: the goal law of the h-transformed chain the tracker runs on,
  :func:`hier_intent.dbn.context_state_log_weights`; v = 0 gives ĥ = [h, 1 − Σ h]),

  computed in log space. A report whose P(true goal) is exactly zero (no state it may be in
  leads there) has log score −inf: such reports are counted (``n_goal_zero``) and the score is
  the mean over the others — no floor is applied.
* **goal accuracy** — share of scored reports whose most probable bucket (a runway or none) is the true one.
* **behaviour TPR at FPR 0.05** — the classifier ROC of
  :func:`hier_intent.learning.experiments.evaluation.classifier_metrics` over every report.
* **RMS at 120 s and 300 s** — the tracker's combined prediction (probability-weighted mean over
  its paths, mode-only without a path) at the reports of complying flights that it classifies
  complying, scored by :func:`hier_intent.learning.experiments.evaluation.prediction_errors`.

The margin of every context over ``none`` carries a bootstrap confidence interval over test
flights (:func:`bootstrap_margins`; the same resampled flights for both sides).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["CONTEXT_SCORE_KEYS", "SCORED_LOOKAHEADS_S", "parse_context_list", "runway_goals", "next_goal_labels",
           "goal_log_probabilities", "state_goal_distribution", "goal_tables", "FlightScores", "score_prior", "summarise",
           "bootstrap_margins", "context_table", "context_figure", "report_markdown", "run_context",
           "with_truth_context", "fit_runway_rule", "fit_context_prior", "goal_examples", "available_contexts",
           "DEFAULT_CONTEXTS",
           "learn_context_names", "learn_context_prior", "check_context_names", "model_context", "register"]

log = logging.getLogger(__name__)

#: Keys of each entry of ``metrics["context"]`` (docs/interfaces.md).
CONTEXT_SCORE_KEYS = ("goal_log_score", "goal_accuracy", "tpr_at_fpr_0.05", "rms_error_m_120s",
                      "rms_error_m_300s", "n_reports")
#: Look-aheads of the RMS scores, s.
SCORED_LOOKAHEADS_S = (120.0, 300.0)
#: Name of the entry that holds every named context at once.
ALL = "all"


# ====================================================================== --context
def parse_context_list(text: str, known=None, flag: str = "--context") -> list[str]:
    """``--context`` as a list of entries: ``none``, context names, ``all`` (comma-separated).

    Parameters
    ----------
    text : str
        E.g. ``"none,wind,time_of_day,all"`` or ``"time_of_day"``.
    known : collection of str, optional
        The accepted context names (default: any name; a user column is checked when it is read).
    flag : str
        Named in the error.

    Returns
    -------
    list of str
        Distinct entries in the order given, ``none`` first (added when missing: every context is
        scored against it).

    Raises
    ------
    ValueError
        One line: an empty entry, a duplicate, or a name outside ``known``.
    """
    items = [s.strip() for s in str(text).split(",")]
    if not items or any(not s for s in items):
        raise ValueError(f"{flag} must be a comma-separated list of context names (e.g. none,time_of_day); "
                         f"got {text!r}")
    if len(set(items)) != len(items):
        raise ValueError(f"{flag} names a context twice: {text!r}")
    if known is not None:
        bad = [s for s in items if s not in ("none", ALL) and s not in set(known)]
        if bad:
            raise ValueError(f"{flag}: unknown context {bad[0]!r}; known: none, {', '.join(sorted(known))}, all")
    return ["none"] + [s for s in items if s != "none"]


# ====================================================================== goals
def runway_goals(model) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The runway-threshold goal states of a model (``threshold_<end>``).

    Returns
    -------
    states : (T,) int
        Their state indices.
    goal_pos : (T,) int
        Their positions in ``model.goal_states`` (the columns of a prior's goal log-weights).
    names : list of str
        The runway end names (``"09"``, ``"27"``).
    """
    goals = list(model.goal_states or ())
    pos = [k for k, g in enumerate(goals) if model.states[g].name.startswith("threshold_")]
    if not pos:
        raise ValueError("the model has no runway-threshold goal state (threshold_<end>)")
    return (np.array([goals[k] for k in pos], np.int64), np.array(pos, np.int64),
            [model.states[goals[k]].name[len("threshold_"):] for k in pos])


def next_goal_labels(reports: pd.DataFrame, truth: pd.DataFrame, runway_names: list[str]) -> dict:
    """The true next goal at every report: the runway the aircraft touches down on next, or "none".

    From the simulated truth at the report's time (the sample within
    :data:`.evaluation.TRUTH_TOLERANCE_S`): a complying aircraft in the air that touches down
    later in its flight (``on_ground`` turns true; a touch-and-go counts, the leg ends at the
    threshold) has the goal ``threshold_<runway>`` of its runway in use (truth ``runway``); one
    that never lands again (a departure, a transit) has "none" (index T = ``len(runway_names)``).
    Not scored (−1): non-complying flights, aircraft on the ground, reports without a truth sample.

    Returns
    -------
    dict
        Flight id → (n,) int labels of its reports in time order (the order in which
        :func:`hier_intent.inference.tracker.stream_reports` feeds them).
    """
    from hier_intent.units import time_seconds

    from .evaluation import TRUTH_TOLERANCE_S

    T = len(runway_names)
    where = {n: i for i, n in enumerate(runway_names)}
    tr = truth.assign(flight_id=truth["flight_id"].astype(str), _t=time_seconds(truth["t"]))
    rep = reports.assign(flight_id=reports["flight_id"].astype(str), _t=time_seconds(reports["t"]))
    out = {}
    by_t = dict(tuple(tr.sort_values("_t", kind="stable").groupby("flight_id", sort=False)))
    for f, r in rep.sort_values(["flight_id", "_t"], kind="stable").groupby("flight_id", sort=False):
        g = by_t.get(f)
        lab = np.full(len(r), -1, np.int64)
        if g is None or str(g["behavior"].iloc[0]) != "complying":
            out[f] = lab
            continue
        tt, ground = g["_t"].to_numpy(float), g["on_ground"].to_numpy(bool)
        down = tt[1:][ground[1:] & ~ground[:-1]]  # touchdown times
        goal = where.get(str(g["runway"].iloc[0]), -1) if "runway" in g else -1
        tq = r["_t"].to_numpy(float)
        k = np.clip(np.searchsorted(tt, tq), 1, len(tt) - 1) if len(tt) > 1 else np.zeros(len(tq), np.int64)
        k = np.where(np.abs(tt[k - 1] - tq) < np.abs(tt[k] - tq), k - 1, k) if len(tt) > 1 else k
        ok = np.abs(tt[k] - tq) <= TRUTH_TOLERANCE_S
        lands = np.searchsorted(down, tq, side="right") < len(down)
        lab = np.where(lands, goal, T)
        lab[~ok | ground[k] | (lands & (goal < 0))] = -1
        out[f] = lab.astype(np.int64)
    return out


def goal_log_probabilities(p_next, hh) -> np.ndarray:
    """log P(g) of each report over the T runways and the "none" bucket (module docstring).

    Parameters
    ----------
    p_next : (B, S)
        P(s(1)) of each report (rows sum to one), as the tracker gives it (tilted by the prior).
    hh : (B, S, T + 1)
        Goal distribution from each state (rows sum to one; :func:`goal_tables`).

    Returns
    -------
    (B, T + 1)
        Log-probabilities; the last column is "none". −inf where a bucket has no mass (no floor).
    """
    m = np.einsum("bs,bst->bt", np.asarray(p_next, float), np.asarray(hh, float))
    with np.errstate(divide="ignore"):
        return np.log(m / m.sum(axis=1, keepdims=True))


def state_goal_distribution(h, v) -> np.ndarray:
    """Per state, the distribution of the goal reached under the goal-tilted chain, (S, T + 1).

    ``h`` (S, T): first-passage probabilities h'[s, g] of the chain tilted by w; ``v`` (T,): goal
    log-weights. Returns [h'[s, g] e^{v_g}, 1 − Σ_g h'[s, g]] / H'(s), H'(s) the row sum — the goal
    law of the h-transformed chain the tracker runs on (:func:`hier_intent.dbn.context_state_log_weights`);
    v = 0 gives [h', 1 − Σ h'].
    """
    h = np.asarray(h, float)
    a = np.concatenate([h * np.exp(np.asarray(v, float))[None, :], np.clip(1.0 - h.sum(axis=1), 0.0, None)[:, None]],
                       axis=1)
    return a / a.sum(axis=1, keepdims=True)


def goal_tables(model, prior, X) -> np.ndarray:
    """Goal distribution from each state (:func:`state_goal_distribution`), per context row.

    Parameters
    ----------
    model : NavigationModel
    prior : ContextPrior or None
    X : (N, F) context features (ignored without a prior)

    Returns
    -------
    (N, S, T + 1)
        The first-passage law over the runway thresholds and "none" of the chain the tracker runs
        for row n: the transitions tilted by w_eff(x) (:func:`hier_intent.dbn.context_state_log_weights`:
        the state tilt w and, when the prior has goal weights, the h-transform of its goal tilt v
        over ``model.goal_states``). Without a goal tilt w_eff = w (N = 1, the context-free chain,
        without a prior).
    """
    from hier_intent.dbn import absorption_probabilities, context_state_log_weights
    from hier_intent.priors import tilt_rows

    P = model.transitions.toarray()
    states, _, _ = runway_goals(model)
    S, T = P.shape[0], len(states)
    if prior is None:
        return state_goal_distribution(absorption_probabilities(P, states), np.zeros(T))[None]
    X = prior.check_features(X, "context")
    w = context_state_log_weights(P, model.goal_states if prior.n_goals else [], prior, X)
    rows = np.arange(S)
    return np.stack([state_goal_distribution(absorption_probabilities(tilt_rows(P, rows, np.broadcast_to(w[i], (S, S))),
                                                                      states), np.zeros(T)) for i in range(len(X))])


# ====================================================================== one scoring pass
@dataclass
class FlightScores:
    """Per-flight sums of one scoring pass (added over flights by :func:`summarise`).

    Attributes
    ----------
    flights : (N,) object
        Flight ids (rows of every array).
    goal_n : (N,) int
        Goal-scored reports (:func:`next_goal_labels` ≥ 0, with a state estimate).
    goal_logp : (N,) float
        Σ log P(true goal) over the scored reports with P > 0.
    goal_zero : (N,) int
        Scored reports with P(true goal) = 0.
    goal_hits : (N,) int
        Scored reports whose most probable bucket is the true runway.
    sse, count : (N, L) m², int
        Σ squared 3-D error and count at each of :data:`SCORED_LOOKAHEADS_S`.
    records : DataFrame
        Classification records of every report (``flight_id``, ``t``, ``log_q1_best``, ``k_man``,
        ``has_history``, ``has_prior``), as :func:`.evaluation.record_classification` gives them.
    """

    flights: np.ndarray
    goal_n: np.ndarray
    goal_logp: np.ndarray
    goal_zero: np.ndarray
    goal_hits: np.ndarray
    sse: np.ndarray
    count: np.ndarray
    records: pd.DataFrame


def _goal_update(acc: dict, out, k: int, fids, tables, code_of, goal_of) -> None:
    """Add the goal scores of the k-th reports of ``fids`` (:func:`next_goal_labels` ``goal_of``)."""
    rows = np.array([code_of[f] for f in fids], np.int64)
    tg = np.array([goal_of[f][k] for f in fids], np.int64)
    sel = np.flatnonzero(out.valid & (tg >= 0))
    if not len(sel):
        return
    row = rows[sel] if len(tables) > 1 else np.zeros(len(sel), np.int64)
    lp = goal_log_probabilities(out.p_next[sel], tables[row])
    lt = lp[np.arange(len(sel)), tg[sel]]
    hit = np.argmax(lp, axis=1) == tg[sel]
    fl = rows[sel]
    np.add.at(acc["n"], fl, 1)
    np.add.at(acc["zero"], fl, np.isneginf(lt).astype(np.int64))
    np.add.at(acc["logp"], fl, np.where(np.isfinite(lt), lt, 0.0))
    np.add.at(acc["hits"], fl, hit.astype(np.int64))


def score_prior(model, reports: pd.DataFrame, truth: pd.DataFrame, labels: pd.DataFrame, *, prior=None,
                context: pd.DataFrame | None = None, config=None, stride: int = 10,
                progress: bool = False) -> FlightScores:
    """One streaming pass of the tracker over a test set, with or without a context prior.

    Parameters
    ----------
    model : NavigationModel
    reports, truth : DataFrame
        Canonical reports and simulated truth of the same flights.
    labels : DataFrame
        :func:`.evaluation.flight_labels` of the truth.
    prior : ContextPrior, optional
        None: the context-free model.
    context : DataFrame, optional
        Per-flight context features (index flight ids, columns ``prior.feature_names``).
    config : IntentConfig, optional
        Default :meth:`IntentConfig.from_model` with look-aheads :data:`SCORED_LOOKAHEADS_S`.
    stride : int
        RMS scored every ``stride``-th report of each flight (goal and classifier: every report);
        paths are searched at those reports only (the search changes no tracker memory).
    progress : bool

    Returns
    -------
    FlightScores
    """
    from hier_intent.inference.classifier import COMPLYING
    from hier_intent.inference.config import IntentConfig
    from hier_intent.inference.tracker import IntentTracker, stream_reports
    from hier_intent.units import time_seconds

    from .evaluation import prediction_errors

    cfg = config if config is not None else IntentConfig.from_model(model, lookahead_s=SCORED_LOOKAHEADS_S)
    reports = reports.assign(flight_id=reports["flight_id"].astype(str))
    flights = reports["flight_id"].unique()
    code_of = {f: i for i, f in enumerate(flights)}
    _, _, runways = runway_goals(model)
    goal_of = next_goal_labels(reports, truth, runways)
    truth = truth.assign(t=time_seconds(truth["t"]))  # the tracker's clock (UTC timestamps → s)
    pos = labels["positive"].reindex(flights, fill_value=False).to_dict()
    X = None if prior is None else context.loc[flights, list(prior.feature_names)].to_numpy(float)
    tables = goal_tables(model, prior, X)
    quiet = cfg.replace_settings(search_paths=False)  # paths are searched at the RMS reports only
    trk = IntentTracker(model, cfg, prior=prior)  # report 0 is an RMS report
    if prior is not None:  # each flight's context, used from its first report on
        trk.set_context(list(flights), context.loc[flights, list(prior.feature_names)])
    N = len(flights)
    acc = {"n": np.zeros(N, np.int64), "zero": np.zeros(N, np.int64), "logp": np.zeros(N),
           "hits": np.zeros(N, np.int64)}
    recs, preds = [], []
    for k, fids, out in stream_reports(trk, reports):
        v = out.valid
        beh = out.behavior
        fa = np.asarray(fids, dtype=object)
        recs.append(pd.DataFrame({"flight_id": fa[v], "t": out.t[v], "log_q1_best": beh.log_q1_best[v],
                                  "k_man": beh.k_man[v], "has_history": out.has_history[v], "has_prior": beh.prior[v]}))
        _goal_update(acc, out, k, fids, tables, code_of, goal_of)
        trk.config = trk.params = cfg if (k + 1) % int(stride) == 0 else quiet  # the next update's settings
        if k % int(stride) == 0:
            tp = np.flatnonzero(v & (beh.behavior == COMPLYING) & np.array([pos[f] for f in fids], bool))
            if len(tp):
                m = out.prediction.mean[tp]  # (b, L, 3)
                L = m.shape[1]
                preds.append(pd.DataFrame({"flight_id": np.repeat(fa[tp], L), "t": np.repeat(out.t[tp], L),
                                           "lookahead_s": np.tile(out.prediction.lookahead_s, len(tp)),
                                           "east_m": m[..., 0].ravel(), "north_m": m[..., 1].ravel(),
                                           "alt_m": m[..., 2].ravel()}))
    sse, count = _rms_sums(preds, truth, code_of, N, prediction_errors)
    rec = pd.concat(recs, ignore_index=True)
    rec.attrs["n_reports"] = int(len(reports))
    return FlightScores(np.asarray(flights, dtype=object), acc["n"], acc["logp"], acc["zero"], acc["hits"],
                        sse, count, rec)


def _rms_sums(preds, truth, code_of, N, prediction_errors) -> tuple[np.ndarray, np.ndarray]:
    """Per-flight Σ error² and counts at :data:`SCORED_LOOKAHEADS_S` of the scored predictions."""
    L = len(SCORED_LOOKAHEADS_S)
    sse, count = np.zeros((N, L)), np.zeros((N, L), np.int64)
    if not preds:
        return sse, count
    try:
        err = prediction_errors(pd.concat(preds, ignore_index=True), truth)
    except ValueError:  # no prediction has a truth at its look-ahead time
        return sse, count
    fl = err["flight_id"].map(code_of).to_numpy(np.int64)
    la = np.searchsorted(np.asarray(SCORED_LOOKAHEADS_S), err["lookahead_s"].to_numpy(float))
    e2 = err["error_m"].to_numpy(float) ** 2
    np.add.at(sse, (fl, la), e2)
    np.add.at(count, (fl, la), 1)
    return sse, count


# ====================================================================== summaries
def _ratio(num, den) -> float:
    return float(num / den) if den > 0 else float("nan")


def summarise(fs: FlightScores, labels: pd.DataFrame, no_history_resets: bool) -> dict:
    """The ``metrics["context"]`` entry S of one pass (docs/interfaces.md) plus ``n_goal_zero``
    (scored reports with P(true goal) = 0, left out of the mean) and ``n_flights``.

    ``no_history_resets``: alg. 4's rule of the ROC sweep (:func:`.evaluation.history_rule`).
    """
    from .evaluation import EvaluationSettings, classifier_metrics

    cl = classifier_metrics(fs.records, labels, EvaluationSettings(), None, no_history_resets)
    n, zero = int(fs.goal_n.sum()), int(fs.goal_zero.sum())
    sse, cnt = fs.sse.sum(axis=0), fs.count.sum(axis=0)
    rms = [float(np.sqrt(a / c)) if c > 0 else float("nan") for a, c in zip(sse, cnt)]
    return {"goal_log_score": _ratio(fs.goal_logp.sum(), n - zero), "goal_accuracy": _ratio(fs.goal_hits.sum(), n),
            "tpr_at_fpr_0.05": float(cl["tpr_at_fpr_0.05"]), "rms_error_m_120s": rms[0], "rms_error_m_300s": rms[1],
            "n_reports": n, "n_goal_zero": zero, "n_flights": int(len(fs.flights))}


def _flight_stats(fs: FlightScores) -> dict[str, tuple[np.ndarray, np.ndarray, bool]]:
    """Per metric, (numerator, denominator, root) per flight: metric = (Σ num / Σ den) (square-rooted)."""
    return {"goal_log_score": (fs.goal_logp, fs.goal_n - fs.goal_zero, False),
            "goal_accuracy": (fs.goal_hits.astype(float), fs.goal_n, False),
            "rms_error_m_120s": (fs.sse[:, 0], fs.count[:, 0], True),
            "rms_error_m_300s": (fs.sse[:, 1], fs.count[:, 1], True)}


def bootstrap_margins(base: FlightScores, other: FlightScores, rng: np.random.Generator, n_resamples: int = 1000,
                      level: float = 0.95) -> dict:
    """Margin of ``other`` over ``base`` (other − base) per metric, with a percentile bootstrap
    interval over flights (the same resampled flights on both sides: a paired bootstrap).

    Parameters
    ----------
    base, other : FlightScores
        Passes over the same flights (same order).
    rng : numpy.random.Generator
    n_resamples : int
    level : float
        Coverage of the interval.

    Returns
    -------
    dict
        Metric → ``{"margin", "ci_low", "ci_high"}`` for the goal log score, goal accuracy and the
        RMS at 120 / 300 s (an RMS margin below zero is an improvement), plus ``n_resamples`` and
        ``level``. A metric with no scored report on one side has NaN entries.
    """
    if list(base.flights) != list(other.flights):
        raise ValueError("bootstrap_margins: the two passes must score the same flights in the same order")
    N = len(base.flights)
    W = np.stack([np.bincount(rng.integers(0, N, N), minlength=N) for _ in range(int(n_resamples))]).astype(float)
    a, b = _flight_stats(base), _flight_stats(other)
    q = [(1 - level) / 2, 1 - (1 - level) / 2]
    out: dict = {"n_resamples": int(n_resamples), "level": float(level)}
    for k in a:
        (na, da, root), (nb, db, _) = a[k], b[k]
        f = np.sqrt if root else (lambda x: x)
        with np.errstate(invalid="ignore", divide="ignore"):
            m = f(nb.sum() / db.sum()) - f(na.sum() / da.sum()) if da.sum() > 0 and db.sum() > 0 else np.nan
            res = f((W @ nb) / (W @ db)) - f((W @ na) / (W @ da))
        res = res[np.isfinite(res)]
        lo, hi = np.quantile(res, q) if len(res) else (np.nan, np.nan)
        out[k] = {"margin": float(m), "ci_low": float(lo), "ci_high": float(hi)}
    return out


# ====================================================================== learning the prior
def with_truth_context(reports: pd.DataFrame, truth: pd.DataFrame | None) -> pd.DataFrame:
    """Reports with the simulated wind (``wind_east_mps``, ``wind_north_mps``) and runway in use
    (``runway``) of each flight, from its truth, where the reports lack them: in simulation these
    are observed covariates (a METAR, the runway announced), recorded in the truth table."""
    if truth is None:
        return reports
    cols = [c for c in ("wind_east_mps", "wind_north_mps", "runway") if c in truth.columns and c not in reports.columns]
    if not cols:
        return reports
    per = truth.assign(flight_id=truth["flight_id"].astype(str)).groupby("flight_id", sort=False)[cols].first()
    fid = reports["flight_id"].astype(str)
    return reports.assign(**{c: per[c].reindex(fid).to_numpy() for c in cols})


def _flight_runways(learner, reports: pd.DataFrame, airport, prior_runway) -> list[str]:
    """Runway in use of each training sequence's flight: the reports' ``runway`` column, else the
    runway the wind favours (``prior_runway``: wind (N, 2) → runway names, "" when calm)."""
    from hier_intent.context import ContextEncoder

    fids = [str(f) for f in learner.sequence_flights_]
    if "runway" in reports.columns:
        per = reports.assign(flight_id=reports["flight_id"].astype(str)).groupby("flight_id")["runway"].first()
        return ["" if pd.isna(per.get(f)) else str(per.get(f)) for f in fids]
    enc = ContextEncoder(["wind"]).fit(reports, airport)
    wind = enc.transform(reports, per="flight").to_frame().reindex(fids).to_numpy(float)
    return list(prior_runway(wind))


def fit_runway_rule(learner, reports: pd.DataFrame, airport):
    """The runway-from-wind rule (:class:`hier_intent.priors.RunwayRulePrior`) for a fitted learner:
    states labelled by the runway of the training flights that visit them
    (:func:`hier_intent.priors.runway_state_labels`), confidence fitted on the training transitions
    (:func:`hier_intent.learning.context_prior.fit_runway_confidence`)."""
    from hier_intent.context import ContextEncoder
    from hier_intent.learning.context_prior import fit_runway_confidence
    from hier_intent.priors import RunwayRulePrior, runway_state_labels

    model = learner.model_
    S, G = model.n_states, len(model.goal_states or ())
    shell = RunwayRulePrior.from_airport(airport, np.full(S, "", dtype=object), n_goals=G)
    names = np.array(list(shell.runways) + [""], dtype=object)
    runways = _flight_runways(learner, reports, airport, lambda W: names[shell.favoured_runway(W)])
    labels = runway_state_labels(learner.sequences_, runways, S)
    enc = ContextEncoder(["wind"]).fit(reports, airport)
    ctx = enc.transform(reports, per="flight")
    rule = RunwayRulePrior.from_airport(airport, labels, n_goals=G, feature_names=ctx.feature_names)
    src, dst, X = learner.transition_examples(ctx.X, flight_ids=[str(f) for f in ctx.index])
    return fit_runway_confidence(rule, X, src, dst, model.transitions), enc


def fit_context_prior(learner, reports: pd.DataFrame, airport, names, *, method: str = "map", rng=0,
                      select_alpha: float | None = 0.01):
    """Learn the context prior of a fitted navigation-model learner for the named contexts.

    ``["wind"]`` alone is the runway-from-wind rule with a fitted confidence
    (:func:`fit_runway_rule`); any other list is a log-linear prior on the encoded features
    (:class:`hier_intent.learning.context_prior.LogLinearPriorLearner`, shrunk toward the
    context-free model; a feature whose score test does not reject "no tilt" at ``select_alpha``
    is left out, None: every feature is fitted). Only the transition tilt w(x) is learned: the goal a flight reaches
    follows from the tilted chain (:func:`goal_tables`). A goal tilt v(x) fitted on top of it, on
    the legs of the training sequences given their start state (:func:`goal_examples`,
    :meth:`~hier_intent.learning.context_prior.LogLinearPriorLearner.fit_goals`), was measured on
    daily traffic and does not help (docs/context.md, "Why the time of day is not selected").

    Parameters
    ----------
    learner : NavigationModelLearner
        Fitted on ``reports``.
    reports : DataFrame
        The training reports, with the context's columns (:func:`with_truth_context`).
    airport : Airport
    names : list of str
        Context groups (:data:`hier_intent.context.CONTEXT_GROUPS`) or report columns.
    method : "map" or "svi"
    rng : int or numpy.random.Generator
        Seed of SVI's draws.
    select_alpha : float or None
        Level of the learner's score test (default 0.01, the learner's).

    Returns
    -------
    prior : ContextPrior
    encoder : ContextEncoder
        Fitted on ``reports``; ``encoder.transform(test, per="flight")`` gives the prior's features.
    """
    from hier_intent.context import ContextEncoder
    from hier_intent.learning.context_prior import LogLinearPriorLearner

    names = list(names)
    if names == ["wind"]:
        return fit_runway_rule(learner, reports, airport)
    enc = ContextEncoder(names).fit(reports, airport)
    ctx = enc.transform(reports, per="flight")
    src, dst, X = learner.transition_examples(ctx.X, flight_ids=[str(f) for f in ctx.index])
    model = learner.model_
    G = len(model.goal_states or ())
    est = LogLinearPriorLearner(method=method, rng=rng, select_alpha=select_alpha)
    est.fit(X, src, dst, model.transitions, feature_names=ctx.feature_names, n_goals=G)
    return est.prior_, enc


def goal_examples(learner, prior, X, flight_ids):
    """The legs of the training label sequences as goal examples, for the goal tilt v(x).

    A leg starts at a sequence's first label and after each goal state it visits
    (``model.goal_states``: runway thresholds, entry points, exit states); its goal is the next
    goal state of the sequence. A leg that starts in a goal state or reaches none before the
    sequence ends (the landing roll after a full stop) is skipped. Each example's base is the
    goal law from its start state s under the chain tilted by the prior's state tilt w(x) of its
    flight, h'[s, ·] (:func:`hier_intent.dbn.absorption_probabilities`), so that the goal tilt
    fitted on it is the part of the goal's dependence on x that w leaves out — the goal factor of
    the h-transform the tracker applies (:func:`hier_intent.dbn.context_state_log_weights`). One
    example per leg: given its start state, the goal of a leg does not depend on the earlier legs
    (a Markov chain), so the examples of a flight are not counted as evidence twice.

    Parameters
    ----------
    learner : NavigationModelLearner
        Fitted (``sequences_``, ``sequence_flights_``).
    prior : ContextPrior
        The state tilt w (its goal tilt is ignored).
    X : (n, F)
        Per-flight context rows aligned with ``flight_ids``.
    flight_ids : (n,) str

    Returns
    -------
    Xg : (N, F)
    g : (N,) int
        Position of each leg's goal in ``model.goal_states``.
    start : (N,) int
        Start state of each leg.
    base : (N, G)
        h'[start, ·] of each leg.
    """
    from hier_intent.dbn import absorption_probabilities
    from hier_intent.priors import tilt_rows

    model = learner.model_
    P = model.transitions.toarray()
    goals = np.asarray(model.goal_states, np.int64)
    S, G = P.shape[0], len(goals)
    gpos = np.full(S, -1, np.int64)
    gpos[goals] = np.arange(G)
    row = {str(f): i for i, f in enumerate(flight_ids)}
    X = np.asarray(X, float).reshape(len(row), -1)
    W = prior.state_log_weights(X)
    laws: dict = {}
    Xg, g, start = [], [], []
    for q, f in zip(learner.sequences_, learner.sequence_flights_):
        q, i = np.asarray(q, np.int64), row[str(f)]
        at_goal = np.flatnonzero(gpos[q] >= 0)
        for k in np.r_[0, at_goal + 1]:
            nxt = at_goal[at_goal > k]
            if k < len(q) and gpos[q[k]] < 0 and len(nxt):
                Xg.append(i)
                g.append(gpos[q[nxt[0]]])
                start.append(q[k])
    base = np.zeros((len(g), G))
    for i in set(Xg):
        if i not in laws:
            Pi = tilt_rows(P, np.arange(S), np.broadcast_to(W[i], (S, S))) if W[i].any() else P
            laws[i] = absorption_probabilities(Pi, goals)
        sel = np.flatnonzero(np.asarray(Xg) == i)
        base[sel] = laws[i][np.asarray(start, np.int64)[sel]]
    return X[np.asarray(Xg, np.int64)].reshape(len(g), -1), np.array(g, np.int64), np.array(start, np.int64), base


# ====================================================================== the experiment
#: Contexts scored when ``--context`` is not given (those the training data support).
DEFAULT_CONTEXTS = ("wind", "time_of_day", "day_of_week")


def available_contexts(reports: pd.DataFrame, airport, names=DEFAULT_CONTEXTS) -> list[str]:
    """The names of ``names`` that an encoder can be fitted for on ``reports`` (the columns exist,
    absolute times for the time groups)."""
    from hier_intent.context import ContextEncoder

    ok = []
    for n in names:
        try:
            ContextEncoder([n]).fit(reports, airport)
        except ValueError:
            continue
        ok.append(n)
    return ok


def _entries(requested: list[str]) -> dict[str, list[str]]:
    """Entry name → the context names it uses (``none``: none; ``all``: every named one)."""
    named = [n for n in requested if n not in ("none", ALL)]
    out: dict[str, list[str]] = {"none": []}
    for n in named:
        out[n] = [n]
    if ALL in requested or len(named) > 1:
        out[ALL] = named
    if not named:
        out.pop(ALL, None)
    return out


def context_table(metrics: dict) -> str:
    """Markdown table of ``metrics["context"]`` with the margins over ``none`` and their intervals."""
    rows = ["| context | goal log score | goal accuracy | TPR @ FPR 0.05 | RMS 120 s (m) | RMS 300 s (m) | reports "
            "| Δ goal log score [95 % CI] | Δ RMS 300 s, m [95 % CI] |", "|---|---|---|---|---|---|---|---|---|"]
    for name, S in metrics["context"].items():
        mg = metrics.get("context_margins", {}).get(name)
        d = lambda k: "" if mg is None else f"{mg[k]['margin']:+.4f} [{mg[k]['ci_low']:+.4f}, {mg[k]['ci_high']:+.4f}]"  # noqa: E731
        r = lambda k: "" if mg is None else f"{mg[k]['margin']:+.0f} [{mg[k]['ci_low']:+.0f}, {mg[k]['ci_high']:+.0f}]"  # noqa: E731
        rows.append(f"| {name} | {S['goal_log_score']:.4f} | {S['goal_accuracy']:.3f} | {S['tpr_at_fpr_0.05']:.3f} | "
                    f"{S['rms_error_m_120s']:.0f} | {S['rms_error_m_300s']:.0f} | {S['n_reports']} | "
                    f"{d('goal_log_score')} | {r('rms_error_m_300s')} |")
    return "\n".join(rows)


def context_figure(metrics: dict, path) -> None:
    """Margins over ``none`` (goal log score, RMS at 300 s) with their bootstrap intervals."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    mg = metrics.get("context_margins", {})
    names = list(mg)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for ax, key, label in ((axes[0], "goal_log_score", "Δ goal log score (higher is better)"),
                           (axes[1], "rms_error_m_300s", "Δ RMS at 300 s, m (lower is better)")):
        m = np.array([mg[n][key]["margin"] for n in names], float)
        lo = np.array([mg[n][key]["ci_low"] for n in names], float)
        hi = np.array([mg[n][key]["ci_high"] for n in names], float)
        ax.bar(range(len(names)), m, color="tab:blue")
        # a percentile interval of a ratio need not contain the margin (or only to rounding): no negative bar
        ax.errorbar(range(len(names)), m, yerr=np.clip([m - lo, hi - m], 0.0, None), fmt="none", color="k", capsize=4)
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_xticks(range(len(names)), names)
        ax.set_title(label, fontsize=9)
    fig.suptitle("Context vs none: margin and 95 % bootstrap interval over test flights", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _learn_model(train, airport, seed, preset, n_jobs, progress):
    from ..navigation_learner import NavigationModelLearner

    t0 = time.perf_counter()
    learner = NavigationModelLearner(airport, rng=seed, preset=preset, n_jobs=n_jobs, progress=progress)
    learner.fit(train, description="context: training split")
    return learner, time.perf_counter() - t0


def run_context(train, test, *, contexts=None, seed: int = 0, method: str = "map", stride: int = 10,
                n_resamples: int = 1000, preset: str = "recommended", n_jobs: int = 1, progress: bool = False,
                select_alpha: float | None = 0.01) -> dict:
    """The ``hier-intent context`` experiment (module docstring); returns the metrics dict.

    Parameters
    ----------
    train, test : tuple (reports, truth, airport name)
        As :func:`hier_intent.io.read_any` returns them; the test split needs its truth.
    contexts : list of str, optional
        :func:`parse_context_list`'s entries (default: ``none``, :data:`DEFAULT_CONTEXTS` the
        training data support, ``all``).
    seed : int
        Seed of the model's k-means, of the prior's SVI and of the bootstrap
        (``numpy.random.default_rng(seed)``).
    method : "map" or "svi"
    stride : int
        RMS scored every ``stride``-th report.
    select_alpha : float or None
        The log-linear learner's score-test level (:func:`fit_context_prior`; None: no selection).
    n_resamples : int
        Bootstrap resamples.
    preset : str
    n_jobs : int
    progress : bool

    Returns
    -------
    dict
        ``context`` {entry: S} (docs/interfaces.md), ``context_margins`` {entry:
        :func:`bootstrap_margins`}, ``context_learning`` (seconds and prior of each entry,
        ``time_ratio`` = (model + prior) / model), ``data``.
    """
    from hier_intent.airports import load_airport

    from .evaluation import EvaluationSettings, flight_labels, history_rule

    (tr, tr_truth, ap_name), (te, te_truth, _) = train, test
    if te_truth is None or len(te_truth) == 0:
        raise ValueError("the test split has no truth (score a simulated directory with truth.parquet)")
    airport = load_airport(ap_name)
    tr, te = with_truth_context(tr, tr_truth), with_truth_context(te, te_truth)
    if contexts is None:
        contexts = ["none"] + available_contexts(tr, airport) + [ALL]
    entries = _entries(contexts)
    import hier_intent.learning.context_prior  # noqa: F401  (Pyro and torch imported before the clocks start)

    learner, t_model = _learn_model(tr, airport, seed, preset, n_jobs, progress)
    model = learner.model_
    labels = flight_labels(te_truth)
    rule = history_rule(model, EvaluationSettings())
    rng = np.random.default_rng(seed)
    m: dict = {"data": {"train_flights": int(tr["flight_id"].nunique()), "test_flights": int(te["flight_id"].nunique()),
                        "airport": airport.name},
               "context": {}, "context_margins": {}, "context_learning": {"model_seconds": t_model, "priors": {}}}
    base = None
    for name, names in entries.items():
        prior, ctx, t_prior = None, None, 0.0
        if names:
            t0 = time.perf_counter()
            prior, enc = fit_context_prior(learner, tr, airport, names, method=method, rng=seed,
                                           select_alpha=select_alpha)
            t_prior = time.perf_counter() - t0
            ctx = enc.transform(te, per="flight").to_frame()
            ctx.index = ctx.index.astype(str)
            m["context_learning"]["priors"][name] = {"kind": prior.kind, "features": list(prior.feature_names),
                                                     "seconds": t_prior, "time_ratio": (t_model + t_prior) / t_model,
                                                     "prior": prior.to_dict()}
        fs = score_prior(model, te, te_truth, labels, prior=prior, context=ctx, stride=stride, progress=progress)
        m["context"][name] = summarise(fs, labels, rule)
        if base is None:
            base = fs
        else:
            m["context_margins"][name] = bootstrap_margins(base, fs, rng, n_resamples)
        log.info("context %s: %s", name, m["context"][name])
    return m


def report_markdown(metrics: dict, figure: str) -> str:
    """``report.md`` of ``hier-intent context``: the table, the definitions, the figure."""
    lr = metrics["context_learning"]
    times = "; ".join(f"{n}: +{p['seconds']:.1f} s ({p['time_ratio']:.2f}×)" for n, p in lr["priors"].items())
    d = metrics["data"]
    return "\n".join([
        "# Context priors: what each context is worth", "",
        f"{d['train_flights']} training and {d['test_flights']} test flights at {d['airport']}. "
        "Goal log score: mean over the reports of complying aircraft in the air of log P(the runway they "
        "touch down on next, or none), from the tracker's P(s(1)) and the first-passage probabilities of the "
        "tilted chain (docs/context.md); "
        "Δ = context − none, with a 95 % paired bootstrap interval over test flights.", "",
        context_table(metrics), "",
        f"Learning: the navigation model {lr['model_seconds']:.1f} s; the priors {times} "
        "(ratio = model + prior over model alone).", "",
        f"![margins]({figure})", ""])


def _cmd_context(args) -> str:
    from hier_intent.cli import fail
    from hier_intent.io import read_any
    from hier_intent.jsonio import write_json, write_text_atomic
    from hier_intent.outputs import atomic_directory, check_output

    if args.stride < 1 or args.resamples < 1:
        raise fail("--stride and --resamples must be ≥ 1")
    try:
        alpha = None if args.select_alpha == "none" else float(args.select_alpha)
    except ValueError:
        raise fail(f"--select-alpha must be a level in (0, 1) or none, got {args.select_alpha!r}") from None
    if alpha is not None and not 0.0 < alpha < 1.0:
        raise fail(f"--select-alpha must be a level in (0, 1) or none, got {args.select_alpha!r}")
    contexts = None
    if args.context is not None:
        try:
            contexts = parse_context_list(args.context)
        except ValueError as e:
            raise fail(str(e))
    out = check_output(args.out, inputs=[args.train, args.test], overwrite=args.overwrite, kind="dir")
    try:
        train, test = read_any(args.train), read_any(args.test)
    except (OSError, ValueError) as e:
        raise fail(f"--train/--test: {e}")
    if train[2] is None:
        raise fail(f"--train {args.train}: the data do not name their airport")
    t0 = time.perf_counter()
    try:
        m = run_context(train, test, contexts=contexts, seed=args.seed, method=args.method, stride=args.stride,
                        n_resamples=args.resamples, preset=args.preset, n_jobs=args.n_jobs, progress=not args.quiet,
                        select_alpha=alpha)
    except ValueError as e:
        raise fail(f"context: {e}")
    m["run_seconds"] = time.perf_counter() - t0
    with atomic_directory(out) as tmp:
        (tmp / "figures").mkdir()
        context_figure(m, tmp / "figures" / "context_margins.png")
        write_json(tmp / "metrics.json", m)
        write_text_atomic(tmp / "report.md", report_markdown(m, "figures/context_margins.png"))
    best = {n: S["goal_log_score"] for n, S in m["context"].items()}
    return (f"context: goal log score {', '.join(f'{n} {v:.4f}' for n, v in best.items())} on "
            f"{m['context']['none']['n_reports']} reports in {m['run_seconds']:.0f} s → {Path(args.out) / 'report.md'}")


def register(subparsers) -> None:
    """Add ``context`` to the ``hier-intent`` argument parser."""
    p = subparsers.add_parser("context", help="score the model without and with each context prior (wind, time of day, …)")
    p.add_argument("--train", required=True, help="simulated directory to learn the model and the priors on")
    p.add_argument("--test", required=True, help="simulated directory (with truth) to score on")
    p.add_argument("--out", required=True, help="output directory (metrics.json, report.md, figures/)")
    p.add_argument("--context", default=None,
                   help="comma-separated entries: none, context groups (wind, time_of_day, day_of_week, season, "
                        "runway) or report columns, all (default: none, the groups the data support, all)")
    p.add_argument("--method", choices=("map", "svi"), default="map", help="fit of the log-linear priors (default map)")
    p.add_argument("--select-alpha", default="0.01",
                   help="log-linear priors keep a feature when its score test rejects no tilt at this level "
                        "(default 0.01; none: keep every feature)")
    p.add_argument("--seed", type=int, default=0, help="seed of the model, the priors' SVI and the bootstrap (0)")
    p.add_argument("--stride", type=int, default=10, help="RMS scored every N-th report of each flight (10)")
    p.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples over test flights (1000)")
    p.add_argument("--preset", default="recommended", choices=("recommended", "thesis"))
    p.add_argument("--n-jobs", type=int, default=1, help="worker processes of the model's learning (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output (default: refuse)")
    p.set_defaults(func=_cmd_context)


# ====================================================================== learn --context
def learn_context_names(text: str | None) -> list[str]:
    """``learn --context``: ``none`` → [] (no prior); else the context names of one prior.

    Raises a one-line ValueError for a malformed list, ``all`` (an entry of ``hier-intent
    context``, not a prior) or ``none`` mixed with names."""
    if text is None or str(text).strip() == "none":
        return []
    names = parse_context_list(text)[1:]
    if "none" in [s.strip() for s in str(text).split(",")]:
        raise ValueError(f"--context: 'none' cannot be combined with context names; got {text!r}")
    if ALL in names:
        raise ValueError("--context all is an entry of hier-intent context; learn takes the names of one prior "
                         "(e.g. wind,time_of_day)")
    return names


def learn_context_prior(learner, reports: pd.DataFrame, truth, airport, names, *, seed: int = 0,
                        method: str = "map") -> str:
    """Fit the context prior of ``names`` for a fitted learner and record it, with its encoder, in
    ``learner.model_``'s file record (:meth:`NavigationModelLearner.set_context_prior`); returns
    the summary's tail (``"; context prior log-linear on tod_sin, tod_cos in 3.1 s"``)."""
    t0 = time.perf_counter()
    prior, enc = fit_context_prior(learner, with_truth_context(reports, truth), airport, names, method=method,
                                   rng=seed)
    learner.set_context_prior(prior, enc.to_dict())
    return f"; context prior {prior.kind} on {', '.join(prior.feature_names)} in {time.perf_counter() - t0:.1f} s"


def model_context(model, reports: pd.DataFrame, truth=None):
    """The context prior a model file records and the per-flight features of ``reports`` for it.

    Returns ``(prior, context)``: ``(None, None)`` when the model records no prior; else the
    prior and a DataFrame (index flight ids, columns ``prior.feature_names``) from the recorded
    encoder (:meth:`hier_intent.context.ContextEncoder.from_dict`), the simulated truth's wind and
    runway added where the reports lack them (:func:`with_truth_context`)."""
    from hier_intent.inference.context_tilt import report_context
    from hier_intent.priors import NoContext, model_context_prior

    prior, rec = model_context_prior(model)
    if isinstance(prior, NoContext) or rec is None:
        return None, None
    return prior, report_context(with_truth_context(reports, truth), prior, rec)


def check_context_names(reports: pd.DataFrame, truth, airport, names) -> None:
    """One-line ValueError when the context of ``names`` cannot be encoded from ``reports`` (a
    missing column, no absolute time): checked before any learning."""
    from hier_intent.context import ContextEncoder

    ContextEncoder(list(names)).fit(with_truth_context(reports, truth), airport)
