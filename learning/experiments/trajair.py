"""Real ADS-B data at Butler (KBTP) from TrajAir: ``hier-intent trajair`` (issue 7, ``docs/trajair.md``).

``hier-intent trajair --data DIR --out OUT [--stride S] [--n-jobs N] [--seed S]`` learns a
navigation model on ``DIR/train`` and evaluates it on ``DIR/test`` of any TrajAir-format split
(nothing here depends on file names or counts), writing ``OUT/report.md``, ``OUT/metrics.json``
and ``OUT/figures/*.png``. Pipeline (the same code as simulation):

1. :func:`hier_intent.io.read_trajair` (ENU, altitude above the field from aircraft on the
   ground) → :func:`hier_intent.inference.extraction.estimator_config_for` (position-only, white noise,
   σ fitted from second differences of the 1-s positions; :func:`.trajair_labels.noise_by_axis` gives the same
   estimate per axis) → :class:`hier_intent.learning.navigation_learner.NavigationModelLearner` (MCPs →
   k-means → Baum–Welch).
2. :func:`.trajair_labels.runway_in_use` (runway flown, from take-off / landing rolls) and
   :func:`runway_from_wind` (:func:`runway_state_from_wind`: into the day's first non-calm wind,
   kept up to a 5-kt tailwind; calm before that → the most common runway of the training split)
   → ``runway_from_wind_accuracy``.
3. :func:`.trajair_protocol.protocol_windows` + :func:`.trajair_protocol.trajairnet_protocol`: observe 11 s, predict 120 s at 10 s,
   3-D km, ADE over 12 points, FDE at 120 s, best of 5 paths — headline: the 5 most probable
   distinct paths of a predictive mixture over intent, FAA-pattern, mode-only and manoeuvre
   candidates (:mod:`hier_intent.learning.experiments.trajair_predict`; weights and the resolution fitted on the training
   windows by :func:`.trajair_protocol.fit_protocol_weights`); also 5 chosen for coverage from that mixture and the
   tracker's own 5 most probable intent paths — beside constant velocity on the same windows.
4. RMS vs look-ahead (:func:`hier_intent.learning.experiments.evaluation.run_prediction`, truth = the test reports).
5. :func:`.trajair_labels.track_labels` (pattern / arrival / departure / transit / ground) and classifier rates
   (:func:`hier_intent.learning.experiments.evaluation.classifier_metrics`).

This module is the pipeline and the command; the pieces live beside it:
:mod:`.trajair_labels` (reading a split, noise, runway in use, labels), :mod:`.trajair_protocol`
(windows, strict predictions, path sets), :mod:`.trajair_predict` (the predictive mixture) and
:mod:`.trajair_report` (figures and ``report.md``). Progress goes to the module's logger.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from hier_intent.jsonio import write_json, write_text_atomic
from hier_intent.parallel import SCHEDULER_HELP, scheduler

from .trajair_labels import (noise_by_axis, read_split, runway_configuration, runway_in_use, runway_wind_accuracy,
                             track_labels)
from .trajair_protocol import FIT_STRIDE_S, protocol_training, protocol_windows, trajairnet_protocol
from .trajair_report import protocol_figures, report_markdown, targets

__all__ = ["register", "require_protocol_windows", "run_trajair"]

log = logging.getLogger(__name__)


def require_protocol_windows(reports, split: str, data, stride: int = 1) -> None:
    """Raise a one-line ``ValueError`` naming the split when it holds no protocol window (an
    aircraft reported every second for 131 s, :func:`.trajair_protocol.protocol_windows`), before
    any work: the protocol could score nothing (test) or fit no path-set weights (train)."""
    if protocol_windows(reports, stride).empty:
        raise ValueError(f"--data {data}: the {split} split has no 131-s window (an aircraft reported every "
                         f"second for 131 s), so the TrajAirNet protocol has nothing to "
                         f"{'score' if split == 'test' else 'fit its path-set weights on'}")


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
                 t_start, fit_stride=FIT_STRIDE_S, headline="most_probable_distinct", shapes=False) -> dict:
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
        learner = NavigationModelLearner(airport, rng=seed, preset="thesis", n_clusters=n_clusters, n_jobs=jobs,
                                         progress=progress)
        try:
            learner.fit(tr, description=f"TrajAir train, runway configuration {rw}")
        except ValueError as e:  # too few flights of this configuration: recorded, its windows not scored
            out["models"][rw] = {"skipped": str(e), "train_flights": int(len(ids_tr)), "test_flights": int(len(ids_te))}
            log.info("conditioned model %s skipped: %s", rw, e)
            continue
        mdl = with_shapes(learner.model_, tr) if shapes else learner.model_
        out["models"][rw] = {"n_states": int(learner.metrics()["n_states"]), "train_flights": int(len(ids_tr))}
        te_s = te[te["flight_id"].isin(labels.index[labels["operation"] != "ground"])]
        if len(te_s):
            truth = te_s[["flight_id", "t", "east_m", "north_m", "alt_m"]]
            sums.add(run_prediction(mdl, te_s, truth, labels, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                                    unlearned=faa_pattern_model("KBTP"), settings=settings, config=cfg,
                                    n_jobs=jobs, progress=progress))
        faa = faa_pattern_model(airport, runway=rw)
        pt = _fit_weights(mdl, faa, tr, cfg, fit_stride, ch, jobs)
        tp, _ = trajairnet_protocol(mdl, te, cfg, stride=stride, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                                    faa_model=faa, source_weights=pt.weights if pt is not None else None,
                                    streaming=False, n_jobs=jobs, headline=headline)
        parts.append(tp["trajair_protocol"])
        out["models"][rw]["protocol"] = {k: v for k, v in tp["trajair_protocol"].items() if k != "per_lookahead_km"}
        log.info("conditioned model %s: %d states, %d windows (%.0f s)", rw, out["models"][rw]["n_states"],
                 tp["trajair_protocol"]["n_windows"], time.perf_counter() - t_start)
    out["trajair_protocol"] = _combine_protocol(parts)
    out["prediction"] = prediction_metrics(sums, settings)
    return out


def _fit_weights(model, faa, train, cfg, fit_stride, ch, n_jobs=1):
    """Path-set weights on the training windows, with the training pool
    (:func:`.trajair_protocol.protocol_training`); None (most-probable set only) when the training
    split has no 131-s window (logged)."""
    try:
        return protocol_training(model, faa, train, cfg, stride=fit_stride, p_cl_min=ch["p_cl_min"],
                                 tau_cl=ch["tau_cl_s"], n_jobs=n_jobs)
    except ValueError as e:
        log.info("path-set weights not fitted (%s): most-probable path set only", e)
        return None


def run_trajair(data, out, *, stride: int = 1, rms_stride: int = 10, n_jobs=None, seed: int = 0, n_clusters="thesis",
                conditioned: bool = True, fit_stride: int = FIT_STRIDE_S, progress: bool = False,
                headline: str = "most_probable_distinct", shapes: bool = False, calibration: bool = False) -> dict:
    """The whole ``hier-intent trajair`` run (module docstring); returns the metrics dict.

    ``calibration``: also the ``calibration`` entry (:func:`.calibration.calibration_metrics`, issue 19;
    two more tracker runs over both splits) and its figures.

    Writes ``out/model.json``, ``out/metrics.json`` (strict JSON, NaN → null), ``out/report.md``
    and ``out/figures/*.png``. ``headline``: the path set behind ``minADE5_km``
    (:func:`hier_intent.learning.experiments.trajair_protocol.trajairnet_protocol`); ``shapes``:
    the learned models carry their transition shapes (:func:`with_shapes`; the trajectory
    generator's loop limit then applies; default False: as learned, without). Progress is logged (``logging.getLogger(__name__)``).
    """
    from hier_intent.airports import load_airport
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.inference.extraction import estimator_config_for
    from hier_intent.parallel import available_cores

    from .evaluation import EvaluationSettings

    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    airport = load_airport("KBTP")
    jobs = available_cores() if n_jobs is None else int(n_jobs)
    train, test = read_split(data, "train"), read_split(data, "test")
    log.info("read %d train / %d test flights", train["flight_id"].nunique(), test["flight_id"].nunique())
    require_protocol_windows(train, "train", data, fit_stride)
    require_protocol_windows(test, "test", data, stride)
    m: dict = {"data": {"directory": str(data), "train_flights": int(train["flight_id"].nunique()),
                        "test_flights": int(test["flight_id"].nunique()), "train_reports": int(len(train)),
                        "test_reports": int(len(test))}}
    # 1. noise and model
    cfg = estimator_config_for(train)
    m["noise"] = _noise(train, cfg)
    model, m["navigation_model"], learner = _learn(train, airport, data, seed, n_clusters, jobs, progress, shapes)
    model.save(out / "model.json")
    log.info("model: %d states (%.0f s)", m["navigation_model"]["n_states"], time.perf_counter() - t_start)
    # 2. runway from wind
    used_train = runway_in_use(train, airport)
    calm = str(used_train.value_counts().idxmax()) if len(used_train) else airport.runway_ends[0].name
    m["runway"] = {"train": runway_wind_accuracy(train, airport, calm),
                   "test": runway_wind_accuracy(test, airport, calm)}
    m["runway_from_wind_accuracy"] = m["runway"]["test"]["accuracy"]
    log.info("runway from wind: %.3f", m["runway_from_wind_accuracy"])
    if conditioned:  # --context wind: the runway rule as a prior of the single model (hier_intent.priors)
        m["context"] = wind_prior_summary(learner, train, test, airport, calm)
    # 5. labels and classifier
    labels = track_labels(test, airport)
    m["labels"] = {"test": {k: int(v) for k, v in labels["operation"].value_counts().items()},
                   "train": {k: int(v) for k, v in track_labels(train, airport)["operation"].value_counts().items()}}
    test_s = test[test["flight_id"].isin(labels.index[labels["operation"] != "ground"])]
    settings = EvaluationSettings(stride=rms_stride, prediction_p_min=(0.05, 0.2), search_p_min=(0.05,),
                                  duration_p_min=(0.05,))
    m["classifier"] = _classifier(model, test_s, labels, cfg, settings, jobs, progress)
    log.info("classifier: TPR@FPR0.05 %.3f (%.0f s)", m["classifier"]["tpr_at_fpr_0.05"],
             time.perf_counter() - t_start)
    # 4. RMS vs look-ahead
    ch = m["classifier"]["chosen"]
    m["prediction"], m["informed"] = _prediction(model, test_s, labels, ch, cfg, settings, jobs, progress)
    log.info("prediction done (%.0f s)", time.perf_counter() - t_start)
    # 3. protocol
    clock = _Clock()
    faa = faa_pattern_model(airport)
    pt = _fit_weights(model, faa, train, cfg, fit_stride, ch, jobs)
    tp, raw = trajairnet_protocol(model, test, cfg, stride=stride, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                                  faa_model=faa, training=pt, labels=labels, n_jobs=jobs, headline=headline)
    m.update(tp)
    protocol_time = clock.read()
    tp0 = m["trajair_protocol"]
    log.info("protocol: %d windows, minADE5 %.3f km (%s; coverage %.3f) (%.0f s)", tp0["n_windows"],
             tp0["minADE5_km"], tp0["path_set"], tp0.get("coverage_minADE5_km", float("nan")),
             time.perf_counter() - t_start)
    # issue item 5: runway-configuration prior from the wind → one navigation model per configuration
    if conditioned:
        m["runway_conditioned"] = _conditioned(train, test, airport, calm, cfg, settings, labels, ch, stride, seed,
                                               n_clusters, jobs, progress, t_start, fit_stride, headline, shapes)
    if calibration:  # issue 19: proper scores of the predictive mixtures
        from .calibration import calibration_figures, calibration_metrics

        m["calibration"], _ = calibration_metrics(model, faa, train, test, n_jobs=jobs)
        (out / "figures").mkdir(parents=True, exist_ok=True)
        for name, fig in calibration_figures(m["calibration"], "(TrajAir test)").items():
            fig.savefig(out / "figures" / name, dpi=110)
    # 6. outputs
    figs = _write_figures(out, model, airport, train, m, raw)
    m["targets"] = targets(m)
    m["run_time_s"] = time.perf_counter() - t_start
    m["run"] = {"seconds": m["run_time_s"], "n_jobs": int(jobs), "cpu_seconds": _Clock.cpu(),
                "protocol_seconds": protocol_time[0], "protocol_cpu_seconds": protocol_time[1],
                "note": "wall and CPU time (this process and its finished workers) of the whole run; protocol_*: "
                        "the TrajAirNet protocol (training-window weights, the test windows' path sets, ablation)"}
    write_json(out / "metrics.json", m)
    write_text_atomic(out / "report.md", report_markdown(data, m, figs, m["run_time_s"]))
    return m


class _Clock:
    """Wall and CPU seconds (this process and its finished workers) since creation."""

    def __init__(self):
        self.wall, self.cpu0 = time.perf_counter(), self.cpu()

    @staticmethod
    def cpu() -> float:
        return float(sum(os.times()[:4]))

    def read(self) -> tuple[float, float]:
        return time.perf_counter() - self.wall, self.cpu() - self.cpu0


def _noise(train, cfg) -> dict:
    """The ``noise`` entry: σ per axis (:func:`.trajair_labels.noise_by_axis`) and the estimator's σ_p, σ_z."""
    nz = noise_by_axis(train)
    nz["estimator_sd_h_m"] = float(np.sqrt(np.mean(cfg.h_meas.white_var)))
    nz["estimator_sd_v_m"] = float(np.sqrt(cfg.v_meas.white_var_m2))
    nz["method"] = "second differences of 1-s positions, var = mean((Δ²x)²)/6, top 1% trimmed (train split)"
    return nz


def _learn(train, airport, data, seed, n_clusters, jobs, progress, shapes=False):
    """The navigation model learned on the training split (with its transition shapes,
    :func:`with_shapes`), and its learner's metrics."""
    from ..navigation_learner import NavigationModelLearner

    learner = NavigationModelLearner(airport, rng=seed, preset="thesis", n_clusters=n_clusters, n_jobs=jobs,
                                     progress=progress)
    learner.fit(train, description=f"TrajAir {data}/train")
    met = learner.metrics()
    model = with_shapes(learner.model_, train) if shapes else learner.model_
    met["transition_shapes"] = _shapes_summary(model)
    return model, met, learner


def wind_prior_summary(learner, train, test, airport, calm: str) -> dict:
    """``--context wind`` through the generic interface: the runway-from-wind rule as a
    :class:`hier_intent.priors.RunwayRulePrior` of the single learned model (states labelled by
    the runway the training flights rolled on, confidence fitted on the training transitions,
    :func:`.context.fit_runway_rule`), and how often the runway it favours from each test
    flight's wind is the runway the flight rolled on (calm winds favour none: counted as misses).

    Returns
    -------
    dict
        ``name``, ``prior`` (its record), ``confidence``, ``state_runways`` (count per label),
        ``runway_from_wind_accuracy``, ``n_flights``, ``n_calm``.
    """
    from .context import fit_runway_rule

    conf = runway_configuration(train, airport, calm, use_rolls=True)
    rule, enc = fit_runway_rule(learner, train.assign(runway=train["flight_id"].astype(str).map(conf).fillna("")),
                                airport)
    ctx = enc.transform(test, per="flight")
    fav = np.array(list(rule.runways) + [""], dtype=object)[rule.favoured_runway(ctx.X)]
    flown = runway_in_use(test, airport).reindex(ctx.index.astype(str)).to_numpy()
    known = np.array([f is not None and f == f for f in flown])
    labels = {str(k) or "shared": int(v) for k, v in zip(*np.unique(rule.state_runways, return_counts=True))}
    return {"name": "wind", "prior": rule.to_dict(), "confidence": rule.confidence, "state_runways": labels,
            "runway_from_wind_accuracy": float(np.mean(fav[known] == flown[known])) if known.any() else float("nan"),
            "n_flights": int(known.sum()), "n_calm": int(np.sum(fav[known] == ""))}


def with_shapes(model, train):
    """``model`` with the transition shapes learned from its training tracks
    (:class:`hier_intent.learning.transition_shapes.TransitionShapes`, kept in the model file)."""
    from ..transition_shapes import TransitionShapes, attach_shapes

    return attach_shapes(model, TransitionShapes().fit(model, train))


def _shapes_summary(model) -> dict | None:
    """Counts of the model's transition shapes (None: the model carries none)."""
    from hier_intent.inference.trajectory import SHAPES_KEY

    rec = model.learner.get(SHAPES_KEY)
    if rec is None:
        return None
    return {"transitions_with_shape": len(rec["transitions"]), "flown_transitions": int(rec["n_transitions"]),
            "states_with_shape": len(rec["states"]),
            "transitions_turning_over_300_deg": sum(v["max_abs_turn_deg"] > 300.0
                                                    for v in rec["transitions"].values())}


def _classifier(model, test_s, labels, cfg, settings, jobs, progress) -> dict:
    """Classifier rates on the scored (airborne) test flights against the derived labels."""
    from .evaluation import classifier_metrics, record_classification

    rec = record_classification(model, test_s, config=cfg, n_jobs=jobs, progress=progress)
    cl = classifier_metrics(rec, labels, settings)
    cl.pop("roc_full", None)
    return cl


def _prediction(model, test_s, labels, ch, cfg, settings, jobs, progress):
    """RMS vs look-ahead (truth = the test reports) at the chosen operating point: (prediction, informed) metrics."""
    from hier_intent.faa_pattern import faa_pattern_model

    from .evaluation import informed_metrics, prediction_metrics, run_prediction

    truth = test_s[["flight_id", "t", "east_m", "north_m", "alt_m"]]
    sums = run_prediction(model, test_s, truth, labels, p_cl_min=ch["p_cl_min"], tau_cl=ch["tau_cl_s"],
                          unlearned=faa_pattern_model("KBTP"), settings=settings, config=cfg, n_jobs=jobs,
                          progress=progress)
    return prediction_metrics(sums, settings), informed_metrics(sums)


def _write_figures(out: Path, model, airport, train, m: dict, raw: dict) -> list[str]:
    """Draw and save the run's figures under ``out/figures``; returns their file names."""
    from hier_intent.plotting import plot_navigation_model

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    plot_navigation_model(model, airport, fig_dir / "navigation_model.png", tracks=train,
                          title="Navigation states learned from TrajAir 7days1/train (KBTP)")
    names = ["navigation_model.png"]
    for name, fig in protocol_figures(m, raw, airport).items():
        fig.savefig(fig_dir / name, dpi=110)
        names.append(name)
    return names


def _cmd_trajair(args) -> str:
    from hier_intent.outputs import atomic_directory, check_output

    check_output(args.out, kind="dir", inputs=[args.data], overwrite=args.overwrite)  # issue #17: before any work
    from hier_intent.cli import fail

    from .commands import parse_k

    if args.stride < 1 or args.rms_stride < 1:
        raise fail("--stride and --rms-stride must be ≥ 1")
    if args.context not in ("wind", "none"):
        raise fail(f"--context must be wind or none for TrajAir (it has no absolute time), got {args.context!r}")
    if args.unconditioned:  # deprecated alias of --context none
        log.warning("--unconditioned is deprecated: use --context none")
        args.context = "none"
    with scheduler(args.scheduler, args.n_jobs), atomic_directory(args.out) as tmp:  # all or nothing
        m = run_trajair(args.data, tmp, stride=args.stride, rms_stride=args.rms_stride, n_jobs=args.n_jobs,
                        seed=args.seed, n_clusters=parse_k(args.k), conditioned=args.context == "wind",
                        progress=not args.quiet,
                        headline="coverage" if args.path_set == "coverage" else "most_probable_distinct",
                        shapes=args.shapes, calibration=args.calibration)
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
    p.add_argument("--context", default="wind",
                   help="wind (default): the runway-from-wind prior; none: the context-free model only")
    p.add_argument("--unconditioned", action="store_true", help="deprecated: --context none")
    p.add_argument("--path-set", choices=("most-probable", "coverage"), default="most-probable",
                   help="path set behind minADE5: the 5 most probable distinct paths of the predictive mixture "
                        "(default, the protocol) or the 5 chosen for coverage; both are always reported")
    p.add_argument("--shapes", action="store_true",
                   help="learned models carry their transition shapes, and the trajectory generator's loop limit "
                        "applies (issue 22; default off)")
    p.add_argument("--calibration", action="store_true",
                   help="also score the predictive mixtures: NLL, region coverage, reliability (issue 19)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output (default: refuse)")
    p.add_argument("--scheduler", default="local", help=SCHEDULER_HELP)
    p.set_defaults(func=_cmd_trajair)
