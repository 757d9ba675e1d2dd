"""``hier-intent compare-inference``: exact, approximate and deterministic inference of the DBN side by side.

``hier-intent compare-inference --model MODEL --data PATH --out DIR [--particles 100,1000]
[--guide mean-field] [--svi-steps N] [--svi-window W] [--max-flights N] [--seed S] [--train DIR]
[--no-classifier] [--classifier-unlabelled] [--no-pyro-smc] [--no-context] [--context-strength X] [--quiet]``
(docs/interfaces.md, issue #9):

1. the estimator runs once per flight (:func:`hier_intent.inference.extraction.extract_mcps`, the data path
   of :func:`hier_intent.inference.dbn_exact.posteriors_for_tracks`): each flight's MCP and goal events;
2. every engine answers on the same event sequences (:mod:`hier_intent.inference.dbn_approx`): exact
   (forward algorithm), SMC (vectorised numpy filter at each ``--particles`` count, plain
   histogram and Rao–Blackwellised estimates; :class:`pyro.infer.SMCFilter` at the largest
   count), SVI (``--guide``), and the thesis's deterministic path (the tracker);
3. scores: total variation distance to exact (:func:`hier_intent.inference.dbn_exact.total_variation`,
   mean of the behavior / previous / next / goal distances, averaged over every event of every
   flight), cost per update (wall time), goal-prediction accuracy against truth (simulated
   data), and the classifier comparison of :func:`hier_intent.learning.experiments.behavior_comparison.behavior_classifier_comparison`.

Goal accuracy: the truth's goal of a flight is the runway end of its final full stop, else
"none" (random flights, departures, touch-and-goes). An engine's goal distribution is read on
those classes — P(runway r) = P(goal = ``threshold_r``), P(none) = everything else (the other
goal states, such as pattern entries, and "none") — and its argmax is scored at every event
(for a full-stop flight: every event before its touchdown, the first on-ground truth report
after an airborne one; later events are past the goal).

Costs (µs per update, CPU time of the process, single-threaded numpy/torch advised:
``OMP_NUM_THREADS=1``): ``exact`` and ``svi`` run batched over the flights (one forward step /
one SVI fit per event index for all flights), ``exact_single`` one flight at a time; SMC per
flight (vectorised over particles); all divided by the number of events. The deterministic path updates at every
report: ``deterministic`` is the intent layer's time (matching, next-state likelihood and
classifier stages of the tracker, batched over aircraft; the estimator, which every engine
needs, excluded) per aircraft-report, and ``deterministic_per_event`` the same total divided by
the number of events.

Classifier keys: the Pyro behavior classifier is fitted on ``--train`` (a simulated directory)
or, without it, on a random half of the ``--data`` flights (stratified by behavior; seed
``--seed``), both classifiers scored on the other half. The fit uses the training flights'
behavior labels (issue #9: "with labels where given"; simulated training data always have them)
unless ``--classifier-unlabelled``.

Context (issue #16; ``--no-context`` skips it): every engine runs again with a context prior as an
observed covariate (:meth:`hier_intent.dbn.DBNParameters.with_context`): one feature x per flight,
x ~ N(0, 1) drawn from ``numpy.random.default_rng([seed, 16])`` (not the SMC stream, so the
context-free figures are unchanged), and the log-linear tilt of :func:`demo_context_prior` (goal
log-weights ±``--context-strength`` · x by goal, behaviour log-odds x). ``tv_to_exact`` is
without context; ``tv_to_exact_context`` (and ``…_by_marginal``) scores each engine with context
against exact inference with context; ``context`` records the prior, the draws and
``tv_exact_context_vs_none`` (how far the context moves the exact answer: the scale the engines'
errors are to be read against).

Writes ``DIR/metrics.json`` (keys ``tv_to_exact``, ``tv_to_exact_context``, ``us_per_update``,
``classifier_tpr_at_fpr_0.05``, ``goal_accuracy``, …), ``DIR/report.md`` and
``DIR/figures/{tv_vs_particles,goal_accuracy,cost_per_update}.png``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hier_intent.cli import fail
from hier_intent.jsonio import write_json, write_text_atomic

__all__ = ["register", "compare_inference", "parse_particles", "goal_classes", "goal_accuracy", "tv_figure",
           "goal_accuracy_figure", "cost_figure", "demo_context_prior"]

log = logging.getLogger(__name__)

#: Particle counts of the TV-vs-particles curve, run besides ``--particles`` (100 and 1,000 always:
#: the contract keys ``smc_100`` and ``smc_1000``).
CURVE_PARTICLES = (10, 30, 100, 300, 1000)


def _cpu() -> float:
    """CPU seconds of this process (costs are CPU time: robust to other jobs on a shared machine)."""
    return time.process_time()


def parse_particles(text: str) -> tuple[int, ...]:
    """``--particles``: comma-separated positive integers, e.g. ``"100,1000"``."""
    try:
        ns = tuple(int(v) for v in str(text).split(",") if v.strip())
    except ValueError:
        ns = ()
    if not ns or any(n < 1 for n in ns):
        raise fail(f"--particles must be comma-separated positive integers, got {text!r}")
    return tuple(sorted(set(ns)))


def goal_classes(params, truth_goals) -> tuple[list, np.ndarray]:
    """Truth classes (runway ends of the model's threshold goals, then "none") and the (G + 1, C)
    matrix mapping an engine's goal distribution to them (module docstring)."""
    names = params.goal_names  # goal states then "none"
    runways = sorted({n[len("threshold_"):] for n in names if n.startswith("threshold_")}
                     | {str(g) for g in truth_goals if g is not None and str(g) != "none"})
    classes = runways + ["none"]
    M = np.zeros((len(names), len(classes)))
    for i, n in enumerate(names):
        r = n[len("threshold_"):] if n.startswith("threshold_") else None
        M[i, classes.index(r) if r in runways else len(classes) - 1] = 1.0
    return classes, M


def goal_accuracy(posts: dict, truth_goal: dict, params, touchdown: dict | None = None) -> dict:
    """Accuracy of the argmax goal class at the events, against each flight's truth goal.

    Parameters
    ----------
    posts : dict flight_id → DBNPosterior
    truth_goal : dict flight_id → runway end or None
    params : DBNParameters
    touchdown : dict flight_id → s, optional
        Touchdown time of each full-stop flight: its events from then on are not scored (the
        goal has been reached; the navigation chain goes on to the taxi and the next leg).

    Returns
    -------
    dict
        ``accuracy`` (all events), ``accuracy_full_stop`` (events of flights with a runway goal),
        ``accuracy_none`` (the others), ``per_event`` DataFrame (flight_id, event index, t,
        correct, truth).
    """
    classes, M = goal_classes(params, truth_goal.values())
    rows = []
    for f, p in posts.items():
        if f not in truth_goal or len(p) == 0:
            continue
        tg = truth_goal[f]
        tg = "none" if tg is None or str(tg) == "none" else str(tg)
        pred = np.argmax(np.asarray(p.goal) @ M, axis=1)
        keep = np.ones(len(p), bool)
        td = (touchdown or {}).get(f, np.nan)
        if tg != "none" and np.isfinite(td):
            keep = np.asarray(p.t) < td
        rows.append(pd.DataFrame({"flight_id": f, "event": np.arange(len(p)), "t": p.t,
                                  "correct": np.asarray(classes, dtype=object)[pred] == tg, "truth": tg})[keep])
    if not rows:
        return {"accuracy": float("nan"), "accuracy_full_stop": float("nan"), "accuracy_none": float("nan"),
                "per_event": pd.DataFrame(columns=["flight_id", "event", "t", "correct", "truth"])}
    d = pd.concat(rows, ignore_index=True)
    fs = d["truth"] != "none"
    mean = lambda m: float(d.loc[m, "correct"].mean()) if m.any() else float("nan")  # noqa: E731
    return {"accuracy": float(d["correct"].mean()), "accuracy_full_stop": mean(fs), "accuracy_none": mean(~fs),
            "per_event": d}


def _tv_summary(posts: dict, exact: dict) -> dict:
    """Event-weighted mean TV to exact, per marginal and overall (``mean`` of the four)."""
    from hier_intent.inference.dbn_exact import total_variation

    acc = {k: 0.0 for k in ("behavior", "previous", "next", "goal", "mean")}
    n = 0
    for f, p in posts.items():
        T = len(p)
        if T == 0:
            continue
        tv = total_variation(p, exact[f])
        for k in acc:
            acc[k] += tv[k] * T
        n += T
    return {k: (v / n if n else float("nan")) for k, v in acc.items()}


def _select_flights(ids: list, max_flights: int | None) -> list:
    """Every flight, or ``max_flights`` spread evenly over the sorted ids (deterministic)."""
    ids = sorted(ids)
    if max_flights is None or max_flights >= len(ids):
        return ids
    idx = np.unique(np.linspace(0, len(ids) - 1, int(max_flights)).round().astype(int))
    return [ids[i] for i in idx]


def _touchdown_times(truth: pd.DataFrame) -> dict:
    """Per flight: time of the first touchdown (on_ground after airborne), NaN if none."""
    out = {}
    if truth is None or "on_ground" not in truth.columns:
        return out
    for f, g in truth.groupby("flight_id", sort=False):
        g = g.sort_values("t")
        og = g["on_ground"].to_numpy(bool)
        td = np.flatnonzero(og[1:] & ~og[:-1])
        out[str(f)] = float(g["t"].to_numpy()[td[0] + 1]) if td.size else float("nan")
    return out


def _classifier(model, reports, truth, train, seed: int, progress: bool, labelled: bool = False) -> dict:
    """TPR at FPR 0.05 of the Pyro and threshold behavior classifiers (module docstring)."""
    from .behavior_comparison import behavior_classifier_comparison

    if train is not None:
        tr_rep, tr_truth = train
        te_rep, te_truth = reports, truth
        split = "train set --train, test set --data"
    else:
        rng = np.random.default_rng([seed, 1])
        beh = truth.groupby("flight_id")["behavior"].first().astype(str)
        tr_ids = []
        for _, ids in beh.groupby(beh):
            ids = np.array(sorted(ids.index.astype(str)))
            tr_ids += list(rng.permutation(ids)[: len(ids) // 2])
        fid = reports["flight_id"].astype(str)
        tid = truth["flight_id"].astype(str)
        tr_rep, te_rep = reports[fid.isin(tr_ids)], reports[~fid.isin(tr_ids)]
        tr_truth, te_truth = truth[tid.isin(tr_ids)], truth[~tid.isin(tr_ids)]
        split = f"halves of --data ({len(tr_ids)} training flights, stratified by behavior)"
    split += ", labelled fit" if labelled else ", unlabelled fit"
    res = behavior_classifier_comparison(model, tr_rep, tr_truth, te_rep, te_truth,
                                         rng=np.random.default_rng([seed, 2]), labelled=labelled, progress=progress)
    return {"pyro": float(res["pyro"]["tpr_at_fpr_0.05"]), "threshold": float(res["threshold"]["tpr_at_fpr_0.05"]),
            "split": split}


def compare_inference(model_path, data_path, out_dir, *, particles=(100, 1000), guide: str = "mean-field",
                      svi_steps: int = 100, svi_window: int = 2, max_flights: int | None = None, seed: int = 0,
                      classifier: bool = True, train_path=None, pyro_smc: bool = True,
                      classifier_labelled: bool = True, progress: bool = True, context: bool = True,
                      context_strength: float = 2.0) -> dict:
    """Run the comparison (module docstring) and write its outputs; returns the metrics dict.

    Raises
    ------
    CLIError
        Missing or invalid model, unreadable data, airport mismatch, no MCP events, bad options.
    """
    from hier_intent.dbn import DBNParameters
    from hier_intent.inference.dbn_approx import svi_posteriors

    t_start = time.perf_counter()
    particles = _check_options(particles, guide, svi_steps, svi_window, max_flights)
    model, reports, truth, train = _read_inputs(model_path, data_path, train_path)
    out = Path(out_dir)
    fig_dir = out / "figures"
    try:
        fig_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise fail(f"cannot write the output directory {out}: {e.strerror or e}") from None
    ids = _select_flights(reports["flight_id"].astype(str).unique().tolist(), max_flights)
    reports = reports[reports["flight_id"].astype(str).isin(ids)]
    if truth is not None:
        truth = truth[truth["flight_id"].astype(str).isin(ids)]
    params = DBNParameters.from_navigation_model(model)
    rng = np.random.default_rng(seed)
    us: dict[str, float] = {}

    log.info("1/5 estimator (IMM + CUSUM + goal events) over %d flights, %s reports", len(ids), f"{len(reports):,}")
    mcps, events, lls = _events(model, params, reports, data_path, progress)
    fids = list(events)
    n_events = int(sum(len(v[0]) for v in events.values()))
    log.info("2/5 exact engine on %s events of %d flights", f"{n_events:,}", len(fids))
    exact = _exact_engine(params, reports, mcps, lls, n_events, us)
    smc, curve = _smc_engines(params, events, lls, exact, particles, pyro_smc, rng, n_events, us, progress)
    log.info("4/5 SVI (%s, window %d, %d Adam steps per event)", guide, svi_window, svi_steps)
    t0 = _cpu()
    svi = svi_posteriors(params, {f: events[f] for f in fids}, guide=guide, n_steps=svi_steps, window=svi_window,
                         progress=progress)
    us["svi"] = (_cpu() - t0) / n_events * 1e6
    log.info("5/5 deterministic engine (the thesis's tracker)")
    det, n_reports = _deterministic_engine(model, params, reports, events, n_events, us, progress)

    engines = {**{k: v for k, v in smc.items()}, "svi": svi, "deterministic": det}
    tv_full = {k: _tv_summary(v, exact) for k, v in engines.items()}
    tv = {k: v["mean"] for k, v in tv_full.items()}
    ctx_metrics = {}
    if context:
        log.info("context: every engine again with a log-linear context prior (strength %g)", context_strength)
        ctx_metrics = _context_engines(model, params, reports, events, lls, exact, particles,
                                       {"guide": guide, "n_steps": svi_steps, "window": svi_window},
                                       seed, context_strength, progress)
    metrics = {"tv_to_exact": tv, "tv_to_exact_by_marginal": tv_full, **ctx_metrics, "us_per_update": us,
               "tv_vs_particles": curve,
               "settings": {"particles": list(particles), "guide": guide, "svi_steps": svi_steps,
                            "svi_window": svi_window, "seed": seed, "max_flights": max_flights,
                            "proposal": "optimal (exact one-step)", "model": str(Path(model_path)), "data": str(data_path)},
               "counts": {"flights": len(ids), "flights_with_events": len(fids), "events": n_events,
                          "reports": n_reports}}
    gacc_events = {}
    if truth is not None and "goal" in truth.columns:
        gsel = {"exact": exact, **{k: engines[k] for k in (f"smc_{particles[0]}", f"smc_{particles[-1]}", "svi",
                                                          "deterministic")}}
        metrics["goal_accuracy"], gacc_events = _goal_accuracies(gsel, truth, params)
    metrics.update(_classifier_entry(model, reports, truth, train, seed, progress, classifier, classifier_labelled))
    metrics["wall_time_s"] = time.perf_counter() - t_start
    touchdown = _touchdown_times(truth) if truth is not None else {}
    _write_outputs(out, metrics, gacc_events, touchdown)
    return metrics


def demo_context_prior(params, strength: float = 2.0):
    """The context prior of the comparison: one feature ``x``; goal g gets log-weight
    ±``strength`` · x (+ for even goal indices, − for odd: x picks a side of the field), the
    behaviour log-odds of complying x (a :class:`hier_intent.priors.FunctionPrior`)."""
    from hier_intent.priors import FunctionPrior

    sign = np.where(np.arange(params.n_goals) % 2 == 0, 1.0, -1.0)
    return FunctionPrior(["x"], params.n_states, params.n_goals, goals=lambda X: float(strength) * X[:, :1] * sign,
                         behavior=lambda X: 1.0 * X[:, 0])


def _context_engines(model, params, reports, events: dict, lls: dict, exact0: dict, particles: tuple, svi_kw: dict,
                     seed: int, strength: float, progress: bool) -> dict:
    """The context run (module docstring): exact, SMC (``particles``, histogram and Rao–Blackwellised),
    SVI and the deterministic path with :func:`demo_context_prior`; the metrics' context keys."""
    from hier_intent.dbn import context_parameters
    from hier_intent.inference.dbn_approx import deterministic_posteriors, smc_filter, svi_posteriors
    from hier_intent.inference.dbn_exact import exact_posterior_batch, posterior_marginals

    fids = list(events)
    rng = np.random.default_rng([seed, 16])
    x = rng.standard_normal(len(fids))
    prior = demo_context_prior(params, strength)
    ctx = {f: [float(v)] for f, v in zip(fids, x)}
    per = dict(zip(fids, context_parameters(params, prior, x[:, None]), strict=True))
    exact = {}
    for f in fids:
        p = per[f]
        filt, logev = exact_posterior_batch(p, lls[f][None])
        exact[f] = posterior_marginals(p, filt[0], events[f][3], logev[0], f)
    engines = {}
    for N in particles:
        for est, key in (("histogram", f"smc_{N}"), ("rao-blackwell", f"smc_rb_{N}")):
            engines[key] = {f: posterior_marginals(per[f], smc_filter(per[f].product_initial(),
                                                                       per[f].product_transition(), lls[f], N, rng,
                                                                       estimate=est), events[f][3], None, f)
                            for f in fids}
    engines["svi"] = svi_posteriors(params, events, progress=progress, prior=prior, context=ctx, **svi_kw)
    engines["deterministic"] = deterministic_posteriors(model, params, reports, {f: v[3] for f, v in events.items()},
                                                        estimator_config="auto", progress=progress, prior=prior,
                                                        context=ctx)
    full = {k: _tv_summary(v, exact) for k, v in engines.items()}
    return {"tv_to_exact_context": {k: v["mean"] for k, v in full.items()}, "tv_to_exact_context_by_marginal": full,
            "context": {"prior": "log-linear: goal log-weight ±strength·x (even/odd goals), behaviour log-odds x",
                        "feature": "x ~ N(0, 1) per flight", "strength": float(strength), "rng": [int(seed), 16],
                        "tv_exact_context_vs_none": _tv_summary(exact, exact0)}}


def _check_options(particles, guide: str, svi_steps: int, svi_window: int, max_flights) -> tuple[int, ...]:
    """The sorted distinct particle counts; CLIError on a bad option."""
    from hier_intent.inference.dbn_approx import GUIDES

    particles = tuple(sorted(set(int(n) for n in particles)))
    if not particles or particles[0] < 1:
        raise fail("--particles must be positive integers")
    if guide not in GUIDES:
        raise fail(f"--guide must be one of {', '.join(GUIDES)}, got {guide!r}")
    if svi_steps < 1 or svi_window < 1:
        raise fail("--svi-steps and --svi-window must be ≥ 1")
    if max_flights is not None and max_flights < 1:
        raise fail("--max-flights must be ≥ 1")
    return particles


def _read_inputs(model_path, data_path, train_path):
    """(model, reports, truth or None, (train reports, train truth) or None); CLIError on bad input."""
    from hier_intent.io import read_any
    from hier_intent.navigation import NavigationModel

    mp = Path(model_path)
    if not mp.exists():
        raise fail(f"no such model file: {mp}")
    try:
        model = NavigationModel.load(mp)
    except ValueError as e:
        raise fail(str(e).splitlines()[0]) from None
    reports, truth, airport = read_any(Path(data_path), None)
    if airport is not None and airport != model.airport:
        raise fail(f"the model is for airport {model.airport!r} but the data are from {airport!r}")
    train = None
    if train_path is not None:
        tr_rep, tr_truth, _ = read_any(Path(train_path), None)
        if tr_truth is None:
            raise fail(f"--train {train_path}: needs a simulated directory with truth.parquet")
        train = (tr_rep, tr_truth)
    return model, reports, truth, train


def _events(model, params, reports, data_path, progress: bool):
    """Step 1, the estimator once per flight: (MCPs, {flight: event arrays}, {flight: product log-likelihoods})
    for the flights with at least one event (CLIError when none has)."""
    from hier_intent.dbn import product_log_likelihood
    from hier_intent.inference.dbn_exact import mcp_arrays
    from hier_intent.inference.extraction import extract_mcps

    mcps = extract_mcps(reports, model.airport, n_jobs=1, progress=progress)
    frame = mcps.frame[~mcps.frame["at_start"].to_numpy(bool)]
    events = {str(f): mcp_arrays(g) for f, g in frame.groupby("flight_id", sort=False)}
    events = {f: v for f, v in events.items() if len(v[0])}
    if not events:
        raise fail(f"no MCP events in {data_path}: nothing to compare")
    lls = {f: product_log_likelihood(params, *events[f][:3]) for f in events}
    return mcps, events, lls


def _exact_engine(params, reports, mcps, lls: dict, n_events: int, us: dict) -> dict:
    """Step 2: the exact posteriors per flight; costs ``us["exact"]`` (batched) and ``us["exact_single"]``."""
    from hier_intent.inference.dbn_exact import exact_posterior_batch, posteriors_for_tracks

    fids = list(lls)
    exact = posteriors_for_tracks(params, reports, mcps=mcps)
    exact = {f: exact[f] for f in fids}
    T = max(len(lls[f]) for f in fids)
    ll_pad = np.zeros((len(fids), T, params.n_product))
    lengths = np.array([len(lls[f]) for f in fids])
    for i, f in enumerate(fids):
        ll_pad[i, :lengths[i]] = lls[f]
    t0 = _cpu()
    exact_posterior_batch(params, ll_pad, lengths)
    us["exact"] = (_cpu() - t0) / n_events * 1e6
    t0 = _cpu()
    for f in fids:  # one flight at a time (the latency of a single track)
        exact_posterior_batch(params, lls[f][None])
    us["exact_single"] = (_cpu() - t0) / n_events * 1e6
    return exact


def _smc_engines(params, events: dict, lls: dict, exact: dict, particles: tuple, pyro_smc: bool, rng,
                 n_events: int, us: dict, progress: bool):
    """Step 3: SMC at every particle count of ``particles`` ∪ :data:`CURVE_PARTICLES` (histogram and
    Rao–Blackwellised estimates) and Pyro's SMCFilter at the largest ``particles``, drawing from
    ``rng`` in that order; returns ({engine: posteriors}, the TV-vs-particles curve) and fills ``us``."""
    from tqdm.auto import tqdm

    from hier_intent.inference.dbn_approx import smc_filter, smc_filter_pyro
    from hier_intent.inference.dbn_exact import posterior_marginals

    fids = list(events)
    init, A = params.product_initial(), params.product_transition()
    counts = tuple(sorted(set(particles) | set(CURVE_PARTICLES)))
    smc: dict[str, dict] = {}
    curve = {"particles": list(counts), "histogram": [], "rao-blackwell": []}
    log.info("3/5 SMC (vectorised: %s particles; Pyro SMCFilter: %s)", ", ".join(map(str, counts)),
             particles[-1] if pyro_smc else "skipped")
    for N in counts:
        for est in ("histogram", "rao-blackwell"):
            posts = {}
            t0 = _cpu()
            for f in tqdm(fids, desc=f"smc {N} {est}", unit="flight", disable=not progress, leave=False):
                a = smc_filter(init, A, lls[f], N, rng, proposal="optimal", estimate=est)
                posts[f] = posterior_marginals(params, a, events[f][3], None, f)
            dt = _cpu() - t0
            key = f"smc_{N}" if est == "histogram" else f"smc_rb_{N}"
            smc[key] = posts
            us[f"smc_vectorised_{N}" if est == "histogram" else f"smc_rb_{N}"] = dt / n_events * 1e6
            curve[est].append(_tv_summary(posts, exact)["mean"])
    if pyro_smc:
        N = particles[-1]
        posts = {}
        t0 = _cpu()
        for f in tqdm(fids, desc=f"pyro SMCFilter {N}", unit="flight", disable=not progress, leave=False):
            a = smc_filter_pyro(init, A, lls[f], N, rng)
            posts[f] = posterior_marginals(params, a, events[f][3], None, f)
        us[f"smc_pyro_{N}"] = (_cpu() - t0) / n_events * 1e6
        smc[f"smc_pyro_{N}"] = posts
    return smc, curve


def _deterministic_engine(model, params, reports, events: dict, n_events: int, us: dict, progress: bool):
    """Step 5, the thesis's path (the tracker): (posteriors, reports processed); fills the
    ``deterministic*`` and ``estimator_per_report`` costs (module docstring)."""
    from hier_intent.inference.dbn_approx import deterministic_posteriors

    timer: dict = {}
    w0, c0 = time.perf_counter(), _cpu()
    # "auto": the estimator _events extracted the exact engine's MCPs with (extract_mcps' default)
    det = deterministic_posteriors(model, params, reports, {f: v[3] for f, v in events.items()}, timer=timer,
                                   estimator_config="auto", progress=progress)
    busy = (_cpu() - c0) / max(time.perf_counter() - w0, 1e-9)  # CPU share of the wall time (the tracker's
    # stage timer is wall-clock: scaled by this share, it counts CPU time like the other engines)
    intent_s = busy * sum(timer.get(s, 0.0) for s in ("matching", "next_state", "classification"))
    us["deterministic"] = intent_s / max(timer["reports"], 1) * 1e6
    us["deterministic_per_event"] = intent_s / n_events * 1e6
    us["estimator_per_report"] = busy * timer.get("estimation", 0.0) / max(timer["reports"], 1) * 1e6
    return det, int(timer["reports"])


def _goal_accuracies(engines: dict, truth: pd.DataFrame, params):
    """(goal accuracy per engine, {engine: per-event DataFrame}) against the truth's goals (:func:`goal_accuracy`)."""
    tg = truth.groupby("flight_id")["goal"].first()
    truth_goal = {str(f): (None if str(g) == "none" else str(g)) for f, g in tg.items()}
    touchdown = _touchdown_times(truth)
    acc, per_event = {}, {}
    for k, posts in engines.items():
        g = goal_accuracy(posts, truth_goal, params, touchdown)
        per_event[k] = g.pop("per_event")
        acc[k] = g
    return acc, per_event


def _classifier_entry(model, reports, truth, train, seed: int, progress: bool, run: bool, labelled: bool) -> dict:
    """The metrics' classifier keys: ``classifier_split`` and ``classifier_tpr_at_fpr_0.05``, or a ``classifier_note``."""
    if not run:
        return {"classifier_note": "--no-classifier: not run"}
    if truth is None:
        return {"classifier_note": "no truth in --data: classifier comparison not run"}
    log.info("classifier comparison (Pyro behavior classifier vs threshold)")
    c = _classifier(model, reports, truth, train, seed, progress, labelled)
    return {"classifier_split": c.pop("split"), "classifier_tpr_at_fpr_0.05": c}


def _write_outputs(out: Path, metrics: dict, gacc_events: dict, touchdown: dict) -> None:
    """``figures/*.png``, ``metrics.json`` (strict JSON, NaN → null) and ``report.md``."""
    figs = {"tv_vs_particles.png": tv_figure(metrics)}
    if gacc_events:
        figs["goal_accuracy.png"] = goal_accuracy_figure(gacc_events, touchdown)
    figs["cost_per_update.png"] = cost_figure(metrics)
    for name, fig in figs.items():
        fig.savefig(out / "figures" / name, dpi=120)
    write_json(out / "metrics.json", metrics)
    write_text_atomic(out / "report.md", _report(metrics))


def _new_figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def tv_figure(metrics: dict):
    """Mean total variation to exact vs particle count (SMC histogram and Rao–Blackwellised, N^-1/2
    reference, SVI and deterministic levels); returns the :class:`matplotlib.figure.Figure`."""
    c = metrics["tv_vs_particles"]
    fig = _new_figure((5.5, 4))
    ax = fig.subplots()
    ax.loglog(c["particles"], c["histogram"], "o-", label="SMC, particle histogram")
    ax.loglog(c["particles"], c["rao-blackwell"], "s-", label="SMC, Rao–Blackwellised")
    n = np.array(c["particles"], float)
    ref = c["histogram"][0] * np.sqrt(n[0] / n)
    ax.loglog(n, ref, "k:", lw=1, label=r"$\propto N^{-1/2}$")
    for k in ("svi", "deterministic"):
        v = metrics["tv_to_exact"].get(k)
        if v is not None and v > 0:
            ax.axhline(v, ls="--", lw=1, color="C2" if k == "svi" else "C3", label=k)
    ax.axhline(0.02, color="grey", lw=0.8)
    ax.set_xlabel("particles N")
    ax.set_ylabel("mean total variation to exact")
    ax.set_title("TV to the exact posterior vs particle count")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def goal_accuracy_figure(gacc_events: dict, touchdown: dict):
    """Goal accuracy by event index (all flights) and by time to touchdown (full stops) per engine;
    returns the :class:`matplotlib.figure.Figure`."""
    fig = _new_figure((10, 4))
    axs = fig.subplots(1, 2)
    for k, d in gacc_events.items():
        if len(d) == 0:
            continue
        e = d.groupby(np.minimum(d["event"], 20))["correct"].mean()
        axs[0].plot(e.index, e.values, "o-", ms=3, label=k)
        td = d["flight_id"].map(touchdown).to_numpy(float) - d["t"].to_numpy(float)
        m = np.isfinite(td) & (td >= 0) & (d["truth"] != "none").to_numpy()
        if m.any():
            bins = np.arange(0, 1201, 100)
            b = np.digitize(td[m], bins)
            s = pd.Series(d["correct"].to_numpy()[m]).groupby(b).mean()
            axs[1].plot(bins[np.clip(s.index - 1, 0, len(bins) - 1)] + 50, s.values, "o-", ms=3, label=k)
    axs[0].set_xlabel("event index (20 = 20 or later)")
    axs[0].set_ylabel("goal accuracy (argmax vs truth)")
    axs[0].set_title("all flights")
    axs[1].set_xlabel("time to touchdown, s")
    axs[1].set_ylabel("goal accuracy")
    axs[1].set_title("full-stop landings")
    axs[1].invert_xaxis()
    for a in axs:
        a.set_ylim(-0.02, 1.02)
        a.legend(fontsize=7)
    fig.tight_layout()
    return fig


def cost_figure(metrics: dict):
    """Bar chart of ``metrics["us_per_update"]`` (log scale); returns the :class:`matplotlib.figure.Figure`."""
    u = metrics["us_per_update"]
    keys = [k for k in u if k != "estimator_per_report"]
    fig = _new_figure((7.5, 4.2))
    ax = fig.subplots()
    ax.barh(keys, [u[k] for k in keys], color=["C3" if k.startswith("deterministic") else "C0" for k in keys])
    for i, k in enumerate(keys):
        ax.text(u[k] * 1.1, i, f"{u[k]:.3g}", va="center", fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("CPU µs per update (log): per MCP event; 'deterministic': per aircraft-report")
    ax.set_title("cost per update", fontsize=10)
    fig.tight_layout()
    return fig


def _report(m: dict) -> str:
    def f(v, d=4):
        return "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"

    s = m["settings"]
    c = m["counts"]
    lines = ["# compare-inference", "",
             f"Model `{s['model']}`, data `{s['data']}`: {c['flights']} flights, {c['flights_with_events']} with MCP "
             f"events, {c['events']:,} events, {c['reports']:,} reports. SMC proposal: {s['proposal']}; SVI guide "
             f"{s['guide']}, window {s['svi_window']}, {s['svi_steps']} Adam steps per event; seed {s['seed']}.", "",
             "## Total variation to exact and cost", "",
             "| engine | TV (mean) | behavior | previous | next | goal | µs per update |",
             "|---|---|---|---|---|---|---|"]
    cost_key = {k: k for k in m["tv_to_exact"]}
    for k in m["tv_to_exact"]:
        if k.startswith("smc_") and not k.startswith(("smc_rb_", "smc_pyro_")):
            cost_key[k] = "smc_vectorised_" + k[4:]
    for k, v in m["tv_to_exact_by_marginal"].items():
        lines.append(f"| {k} | {f(v['mean'])} | {f(v['behavior'])} | {f(v['previous'])} | {f(v['next'])} | "
                     f"{f(v['goal'])} | {f(m['us_per_update'].get(cost_key[k]), 1)} |")
    u = m["us_per_update"]
    lines += [f"| exact (batched over flights) | 0 | 0 | 0 | 0 | 0 | {f(u['exact'], 2)} |",
              f"| exact (one flight at a time) | 0 | 0 | 0 | 0 | 0 | {f(u.get('exact_single'), 2)} |", "",
              "Costs: CPU µs per MCP-event update (deterministic: per aircraft-report, its update).", "",
              f"Deterministic: {f(u['deterministic'], 2)} µs per aircraft-report (its update), "
              f"{f(u['deterministic_per_event'], 1)} µs per event amortised; the estimator (shared by all "
              f"engines) {f(u['estimator_per_report'], 1)} µs per report.", ""]
    if "tv_to_exact_context" in m:
        c = m["context"]
        lines += ["## With a context prior", "",
                  f"Prior: {c['prior']}; {c['feature']}, strength {f(c['strength'], 2)}. The context moves the exact "
                  f"answer by TV {f(c['tv_exact_context_vs_none']['mean'])} (mean of the four marginals). Each engine "
                  "with context against exact with context:", "",
                  "| engine | TV without context | TV with context | behavior | previous | next | goal |",
                  "|---|---|---|---|---|---|---|"]
        for k, v in m["tv_to_exact_context_by_marginal"].items():
            lines.append(f"| {k} | {f(m['tv_to_exact'].get(k))} | {f(v['mean'])} | {f(v['behavior'])} | "
                         f"{f(v['previous'])} | {f(v['next'])} | {f(v['goal'])} |")
        lines.append("")
    if "goal_accuracy" in m:
        lines += ["## Goal accuracy against truth", "", "| engine | all events | full-stop flights | others |",
                  "|---|---|---|---|"]
        for k, v in m["goal_accuracy"].items():
            lines.append(f"| {k} | {f(v['accuracy'], 3)} | {f(v['accuracy_full_stop'], 3)} | "
                         f"{f(v['accuracy_none'], 3)} |")
        lines.append("")
    if "classifier_tpr_at_fpr_0.05" in m:
        cl = m["classifier_tpr_at_fpr_0.05"]
        lines += ["## Behavior classifier (TPR at FPR 0.05)", "",
                  f"Pyro classifier {f(cl['pyro'], 3)}, threshold classifier {f(cl['threshold'], 3)} "
                  f"({m.get('classifier_split', '')}).", ""]
    elif "classifier_note" in m:
        lines += [f"Classifier: {m['classifier_note']}.", ""]
    lines += ["Figures: `figures/tv_vs_particles.png`, `figures/goal_accuracy.png`, `figures/cost_per_update.png`.",
              f"Wall time {m['wall_time_s']:.0f} s.", ""]
    return "\n".join(lines)


def _cmd(args) -> str:
    from hier_intent.outputs import check_output

    check_output(args.out, kind="dir", inputs=[args.model, args.data, args.train],
                 overwrite=args.overwrite)  # issue #17: before any work
    m = compare_inference(args.model, args.data, args.out, particles=parse_particles(args.particles),
                          guide=args.guide, svi_steps=args.svi_steps, svi_window=args.svi_window,
                          max_flights=args.max_flights, seed=args.seed, classifier=not args.no_classifier,
                          train_path=args.train, pyro_smc=not args.no_pyro_smc,
                          classifier_labelled=not args.classifier_unlabelled, progress=not args.quiet,
                          context=not args.no_context, context_strength=args.context_strength)
    tv = m["tv_to_exact"]
    u = m["us_per_update"]
    p = m["settings"]["particles"]
    smc_s = ", ".join(f"SMC {n} {tv[f'smc_{n}']:.4f}" for n in p)
    cl = m.get("classifier_tpr_at_fpr_0.05")
    cls = f"; classifier TPR@FPR0.05 pyro {cl['pyro']:.3f} / threshold {cl['threshold']:.3f}" if cl else ""
    return (f"compared inference on {m['counts']['events']:,} MCP events of "
            f"{m['counts']['flights_with_events']} flights: "
            f"TV to exact {smc_s}, SVI {tv['svi']:.4f}, deterministic {tv['deterministic']:.4f}; µs/update exact "
            f"{u['exact']:.2f}, SMC {p[-1]} {u[f'smc_vectorised_{p[-1]}']:.0f}, SVI {u['svi']:.0f}, deterministic "
            f"{u['deterministic']:.2f}/report{cls} → {args.out}/")


def register(subparsers) -> None:
    """Add ``compare-inference`` to the ``hier-intent`` argument parser."""
    p = subparsers.add_parser("compare-inference",
                              help="exact vs SMC vs SVI vs the thesis's deterministic inference of the DBN")
    p.add_argument("--model", required=True, help="navigation model file (.json)")
    p.add_argument("--data", required=True,
                   help="simulated directory (with truth), reports parquet or TrajAir directory")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--particles", default="100,1000", help="SMC particle counts, comma-separated (default 100,1000)")
    p.add_argument("--guide", default="mean-field", help="SVI guide: mean-field (default) or structured")
    p.add_argument("--svi-steps", type=int, default=100, help="Adam steps per event (default 100)")
    p.add_argument("--svi-window", type=int, default=2, help="events refitted per SVI update (default 2)")
    p.add_argument("--max-flights", type=int, default=None, help="at most this many flights (spread over the ids)")
    p.add_argument("--seed", type=int, default=0, help="seed of the SMC draws and the classifier split (default 0)")
    p.add_argument("--train", default=None, help="training set of the Pyro behavior classifier (simulated directory); "
                   "default: half of --data")
    p.add_argument("--no-classifier", action="store_true", help="skip the behavior-classifier comparison")
    p.add_argument("--classifier-unlabelled", action="store_true",
                   help="fit the Pyro behavior classifier without the training labels (default: with them)")
    p.add_argument("--no-pyro-smc", action="store_true", help="skip the Pyro SMCFilter engine")
    p.add_argument("--no-context", action="store_true",
                   help="skip the run with a context prior (metrics key tv_to_exact_context)")
    p.add_argument("--context-strength", type=float, default=2.0,
                   help="goal log-weight per unit of the context feature in that run (default 2.0)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output (default: refuse)")
    p.set_defaults(func=_cmd)
