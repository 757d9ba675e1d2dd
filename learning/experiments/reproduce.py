"""The thesis's experiments end to end: ``hier-intent reproduce`` and ``hier-intent evaluate``.

``hier-intent reproduce --out DIR [--size small|thesis] [--seed S] [--n-jobs N] [--cache DIR]``
(docs/interfaces.md; docs/thesis.md §7, thesis ch. 6):

1. **simulate** a training set and a different test set at the ``thesis`` airport, half airport
   operations, half random maneuvering (chunks of :data:`SIM_CHUNK` = 25 + 25 flights, each
   with its own seed from ``numpy.random.SeedSequence(seed)``, run in the process pool — the
   data depend on the seed and the size only, not on ``--n-jobs``), and, in the same pool, the
   **mode-detection Monte Carlo** (:func:`hier_intent.learning.experiments.mode_detection.run_mode_detection`, its quick
   variant for ``small``);
2. **learn** the navigation model from the training set's complying (airport-operations)
   flights (:func:`complying_reports`: the model describes complying traffic) with
   :class:`hier_intent.learning.navigation_learner.NavigationModelLearner` with its defaults — the
   recommended preset (Baum–Welch; k = 11 / 20 / 20, exit states, entry points and the recommended
   online-inference settings), or the thesis's configuration with ``--preset thesis``
   (:func:`learner_settings`; the preset is named in ``metrics.json`` and the report) — and draw it
   (:func:`hier_intent.plotting.plot_navigation_model`);
3. **evaluate** on the test set (:func:`hier_intent.learning.experiments.evaluation.evaluate_dataset`): the classifier sweep
   on every report of every test flight, the prediction evaluation, the informed-vs-uninformed
   comparison and the search cost;
4. write ``DIR/metrics.json`` (docs/interfaces.md keys), ``DIR/figures/*.png`` and ``DIR/report.md``
   (:mod:`hier_intent.learning.experiments.report`), plus ``DIR/model.json`` and the data sets ``DIR/data/train``,
   ``DIR/data/test`` (so ``hier-intent evaluate`` can be re-run on them).

Sizes (:data:`SIZES`): ``thesis`` — 1,500 + 1,500 training and 1,000 + 1,000 test flights, the full
Monte Carlo, prediction scored every 5th report; ``small`` (default) — 150 + 150 and 100 + 100, the
quick Monte Carlo, every 10th report (1–8 minutes on 2 cores, idle to busy); ``tiny`` — a few dozen flights, for
the tests. Nothing is cached unless ``--cache DIR`` is given: then the simulated data sets and the
learned model are stored under ``DIR/<size>-seed<S>-<hash>/`` and reused (each reuse is printed).

``hier-intent evaluate --model MODEL.json --data DIR --json FILE [--figures DIR]`` runs step 3 on
any simulated directory (with ``truth.parquet``) and writes the metrics (and figures).
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hier_intent.cli import fail
from hier_intent.jsonio import write_json
from hier_intent.model import TCPKind
from hier_intent.parallel import SCHEDULER_HELP, map_tasks, scheduler

__all__ = ["register", "SIZES", "reproduce", "evaluate", "navigation_metrics",
           "DEFAULT_SEED", "SIM_CHUNK", "learner_settings", "complying_reports"]

log = logging.getLogger(__name__)

#: Seed of ``reproduce`` when ``--seed`` is not given (recorded in the metrics and the report).
DEFAULT_SEED = 2014

#: Flights of each kind per simulation job (fixed, so the data do not depend on ``--n-jobs``).
SIM_CHUNK = 25

#: Names of the navigation-state kinds in ``navigation_model.states_per_kind`` (the thesis's model:
#: 11 turn, 7 climb/descent, 6 level-off, 1 goal = 25 states, branching factor 5.2; docs/thesis.md §5).
STATE_KINDS = {"turn": TCPKind.TURN_START, "climb_descent": TCPKind.CLIMB_DESCENT_START,
               "level_off": TCPKind.CLIMB_DESCENT_END, "goal": TCPKind.GOAL}

#: Experiment sizes: flights (airport operations / random) of the training and test sets, the
#: prediction stride, and the Monte Carlo variant (``quick`` and ``sizes`` of
#: :func:`hier_intent.learning.experiments.mode_detection.run_mode_detection`).
SIZES = {
    "thesis": {"train_ops": 1500, "train_random": 1500, "test_ops": 1000, "test_random": 1000, "stride": 5,
               "md_quick": False, "md_sizes": None},
    "small": {"train_ops": 150, "train_random": 150, "test_ops": 100, "test_random": 100, "stride": 10,
              "md_quick": True, "md_sizes": None},
    "tiny": {"train_ops": 20, "train_random": 20, "test_ops": 6, "test_random": 6, "stride": 20,
             "md_quick": True,
             "md_sizes": {"n_runs": 16, "turn_rates": (1.0, 2.0, 3.0, 4.0), "climb_rates": (100, 200, 500),
                          "steady_runs": 1, "steady_s": 600.0, "steady_turn_rates": (0.0, 2.0),
                          "steady_climb_rates": (0, 300), "accel_runs": 2, "nees_runs": 4, "nees_s": 600.0,
                          "terminal": False}},
}


def learner_settings(preset: str = "recommended") -> dict:
    """The :class:`hier_intent.learning.navigation_learner.NavigationModelLearner` settings ``reproduce`` learns
    with: the learner's defaults of ``preset`` (:data:`~hier_intent.learning.navigation_learner.LEARNER_PRESETS`;
    the recommended settings, or the thesis's with ``--preset thesis``), resolved."""
    from ..navigation_learner import NavigationModelLearner

    return NavigationModelLearner("thesis", 0, preset=preset).resolved_settings()


def complying_reports(reports: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """The reports of the complying (airport-operations) flights, by the simulation's truth labels.

    The navigation model is the model of complying traffic (docs/thesis.md §6: non-complying behaviour
    is what the classifier rejects), so ``reproduce`` learns it from the training set's airport
    operations, whose labels the simulation knows. (Unlabelled data: the learner's
    ``behavior_filter="self-training"``.)

    Raises
    ------
    ValueError
        No truth labels, or no complying flight.
    """
    out = _complying_rows(reports, truth)
    if out.empty:
        raise ValueError("the training set has no complying flight to learn the navigation model from")
    return out


def _complying_rows(frame: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``frame`` (reports or truth) of the flights ``truth`` labels complying (may be empty)."""
    from .evaluation import flight_labels

    lab = flight_labels(truth)
    keep = set(lab.index[lab["positive"].to_numpy(bool)])
    return frame[frame["flight_id"].astype(str).isin(keep)].reset_index(drop=True)


def _check_writable(path: Path, what: str) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".hier-intent-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise fail(f"cannot write the {what} {path}: {exc.strerror or exc}") from None


# ====================================================================== simulation
def _sim_task(task):
    from threadpoolctl import threadpool_limits

    from hier_intent.airports import load_airport
    from hier_intent.simulator.core import simulate_dataset

    airport, n_ops, n_random, seed_seq, ops0, rnd0, traffic = task
    with threadpool_limits(limits=1):
        ds = simulate_dataset(load_airport(airport), n_ops, n_random, np.random.default_rng(seed_seq),
                              traffic=traffic)
    ren = {f"ops-{k:04d}": f"ops-{ops0 + k:04d}" for k in range(n_ops)}
    ren.update({f"rnd-{k:04d}": f"rnd-{rnd0 + k:04d}" for k in range(n_random)})
    rep = ds.reports.assign(flight_id=ds.reports["flight_id"].map(ren))
    tru = ds.truth.assign(flight_id=ds.truth["flight_id"].map(ren))
    if rep["flight_id"].isna().any() or tru["flight_id"].isna().any():
        raise RuntimeError("unexpected flight ids from simulate_dataset")
    return rep, tru, ds.meta


def _sim_tasks(airport: str, n_ops: int, n_random: int, seed_seq: np.random.SeedSequence, traffic: str):
    n_chunks = max(1, int(np.ceil(max(n_ops, n_random) / SIM_CHUNK)))
    seeds = seed_seq.spawn(n_chunks)
    tasks = []
    for c in range(n_chunks):
        o = min(SIM_CHUNK, max(0, n_ops - c * SIM_CHUNK))
        r = min(SIM_CHUNK, max(0, n_random - c * SIM_CHUNK))
        if o + r:
            tasks.append((airport, o, r, seeds[c], c * SIM_CHUNK, c * SIM_CHUNK, traffic))
    return tasks


def _merge_sim(parts, airport: str, seed_info: dict):
    from collections import Counter

    reports = pd.concat([p[0] for p in parts], ignore_index=True)
    truth = pd.concat([p[1] for p in parts], ignore_index=True)
    meta = dict(parts[0][2])
    ops, rwy = Counter(), Counter()
    for p in parts:
        ops.update(p[2].get("operations", {}))
        rwy.update(p[2].get("runways_in_use", {}))
    meta.update({"airport": airport, "n_ops": int(sum(p[2]["n_ops"] for p in parts)),
                 "n_random": int(sum(p[2]["n_random"] for p in parts)),
                 "n_flights": int(reports["flight_id"].nunique()), "n_reports": int(len(reports)),
                 "operations": dict(ops), "runways_in_use": dict(rwy),
                 "truncated_flights": sorted(f for p in parts for f in p[2].get("truncated_flights", [])),
                 "simulation_chunks": len(parts), "chunk_flights": SIM_CHUNK, **seed_info})
    return reports, truth, meta


def _md_task(task):
    from threadpoolctl import threadpool_limits

    from hier_intent.learning.experiments.mode_detection import run_mode_detection

    seed_seq, quick, figures_dir, sizes = task
    with threadpool_limits(limits=1):
        res = run_mode_detection(np.random.default_rng(seed_seq), quick=quick, figures_dir=figures_dir, sizes=sizes)
    return {"mode_detection": res["mode_detection"], "imm": res["imm"], "figures": res.get("figures", [])}


# ====================================================================== model summary
def navigation_metrics(model) -> dict:
    """The ``navigation_model`` entry from a model file's learner record (plus state spreads).

    Returns
    -------
    dict
        ``n_states``, ``branching_factor``, ``em_iterations``, ``log_likelihood_full``,
        ``log_likelihood_pruned`` (docs/interfaces.md; iterations of both phases), ``em_iterations_full``,
        ``em_iterations_pruned``, ``n_tcp_states``, ``state_sd_h_m_median``,
        ``share_states_beyond_5km`` (TCP states whose mean lies > 5 km from the field),
        ``state_sd_h_m_mean``, ``state_distance_m_mean``, ``training_flights``, ``source``, and the
        recorded inference settings ``match_gate_sigma``, ``no_history_resets``, ``start_state_min``,
        ``q_dist_sd_max_m`` (:mod:`hier_intent.inference.matching`), ``states_per_kind`` (:data:`STATE_KINDS`).
    """
    from hier_intent.inference.config import IntentConfig

    rec = model.learner if isinstance(model.learner, dict) else {}
    inf = IntentConfig.from_model(model).matching
    it = rec.get("iterations", {}) or {}
    tcp = [s for s in model.states if s.kind != TCPKind.GOAL]
    sd = np.sqrt([s.var_h for s in tcp]) if tcp else np.zeros(0)
    far = [np.hypot(s.mean[0], s.mean[1]) > 5000.0 for s in tcp]
    return {"n_states": int(model.n_states), "branching_factor": float(model.branching_factor),
            "em_iterations": int(sum(int(v) for k, v in it.items() if k in ("full", "pruned")))
            if it else None,
            "log_likelihood_full": rec.get("log_likelihood_full"),
            "log_likelihood_pruned": rec.get("log_likelihood_pruned"),
            "em_iterations_full": int(it["full"]) if "full" in it else None,
            "em_iterations_pruned": int(it["pruned"]) if "pruned" in it else None,
            "n_tcp_states": len(tcp), "state_sd_h_m_median": float(np.median(sd)) if len(sd) else None,
            "share_states_beyond_5km": float(np.mean(far)) if far else None,
            "state_sd_h_m_mean": float(np.mean(sd)) if len(sd) else None,
            "state_distance_m_mean": float(np.mean([np.hypot(s.mean[0], s.mean[1]) for s in tcp])) if tcp else None,
            "training_flights": (model.data_summary or {}).get("training_flights"),
            "source": (model.data_summary or {}).get("source"),
            "match_gate_sigma": inf.match_gate_sigma, "no_history_resets": inf.no_history_resets,
            "start_state_min": inf.start_state_min, "q_dist_sd_max_m": inf.q_dist_sd_max_m,
            "method": rec.get("method"), "n_clusters": rec.get("n_clusters"),
            "states_per_kind": {k: int(sum(s.kind == kind for s in model.states)) for k, kind in STATE_KINDS.items()}}


# ====================================================================== reproduce
def _cache_dir(cache: Path, size: str, seed: int, spec: dict) -> Path:
    from hier_intent import __version__

    key = json.dumps({"size": spec, "seed": seed, "version": __version__, "chunk": SIM_CHUNK}, sort_keys=True,
                     default=str)
    return cache / f"{size}-seed{seed}-{hashlib.sha256(key.encode()).hexdigest()[:12]}"


def _model_cache(cdir: Path, preset: str = "recommended") -> Path:
    """Cached model of a data cache: keyed by the learner settings too (the data do not depend on them)."""
    key = json.dumps({str(k): str(v) for k, v in learner_settings(preset).items()}, sort_keys=True, default=str)
    return cdir / f"model-{hashlib.sha256(key.encode()).hexdigest()[:12]}.json"


def reproduce(out, size: str = "small", seed: int = DEFAULT_SEED, n_jobs: int | None = None, cache=None,
              progress: bool = True, command: str = "", stride: int | None = None,
              preset: str = "recommended", traffic: str = "thesis") -> dict:
    """The whole experiment (module docstring); returns the metrics dict (also written to disk).

    Parameters
    ----------
    out : path-like
        Output directory (created).
    size : {"small", "thesis", "tiny"}
    seed : int
    n_jobs : int, optional
        Worker processes (default: every available core).
    cache : path-like, optional
        Explicit cache of the data sets and the model.
    progress : bool
        Progress bars on stderr (stage messages go to the module's logger).
    command : str
        The command line (recorded).
    stride : int, optional
        Override the size's prediction stride.
    preset : {"recommended", "thesis"}
        The learner's preset (:func:`learner_settings`), recorded as ``metrics["preset"]``.
    traffic : {"thesis", "windy"}
        The simulated traffic (:func:`hier_intent.simulator.traffic.traffic_settings`), recorded as
        ``metrics["traffic"]``.

    Raises
    ------
    CLIError
        Unknown size, preset or traffic, bad n_jobs / stride, an output or cache directory that cannot be written.
    """
    from hier_intent.airports import load_airport
    from hier_intent.simulator.traffic import TRAFFIC_NAMES
    from hier_intent.inference.config import PRESETS

    from .report import experiment_figures, write_report

    if preset not in PRESETS:
        raise fail(f"unknown --preset {preset!r}: choose {' or '.join(PRESETS)}")
    if traffic not in TRAFFIC_NAMES:
        raise fail(f"unknown --traffic {traffic!r}: choose {' or '.join(TRAFFIC_NAMES)}")
    jobs, spec, out, fig_dir, cdir = _check_run(out, size, seed, n_jobs, cache, stride, traffic)
    airport = load_airport("thesis")
    timings: dict[str, float] = {}
    notes: list[str] = []
    root = np.random.SeedSequence(int(seed))
    ss_train, ss_test, ss_learn, ss_md = root.spawn(4)
    learn_seed = int(ss_learn.generate_state(1)[0])

    # ---- 1. data sets and the mode-detection Monte Carlo (one pool)
    t0 = time.perf_counter()
    data, md = _simulate(out, spec, seed, {"train": ss_train, "test": ss_test}, ss_md, jobs, cdir, fig_dir,
                         progress, notes)
    timings["simulation + Monte Carlo"] = time.perf_counter() - t0

    # ---- 2. learn
    t0 = time.perf_counter()
    model, learn_rep = _learn(out, airport, data, size, seed, learn_seed, jobs, cdir, progress, notes, preset)
    _plot_model(model, airport, learn_rep, fig_dir, size)
    timings["learning"] = time.perf_counter() - t0

    # ---- 3. evaluate
    t0 = time.perf_counter()
    metrics, settings = _evaluate_test(model, data, spec["stride"], jobs, progress)
    timings["evaluation"] = time.perf_counter() - t0

    # ---- 4. write
    t0 = time.perf_counter()
    log.info("4/4 writing metrics, figures and the report")
    full = {"mode_detection": md["mode_detection"], "imm": md["imm"], "navigation_model": navigation_metrics(model),
            **metrics}
    figures = list(md.get("figures", [])) + ["navigation_model.png"] + experiment_figures(full, fig_dir)
    timings["report"] = time.perf_counter() - t0
    run = _run_record(out, size, seed, jobs, command, settings.stride, data, timings, notes, spec, md)
    run["preset"] = preset
    full["preset"] = preset
    run["traffic"] = traffic
    full["traffic"] = traffic
    full["run"] = run
    total = sum(timings.values())
    run["timings_s"]["total"] = total
    write_json(out / "metrics.json", full)
    write_report(out / "report.md", full, run, figures)
    return full


def _check_run(out, size: str, seed: int, n_jobs, cache, stride, traffic: str = "thesis"):
    """Validate ``reproduce``'s options and create its directories.

    Returns
    -------
    jobs : int
    spec : dict
        The size's :data:`SIZES` entry (with ``stride`` overridden).
    out, fig_dir : Path
    cdir : Path or None
        This run's cache directory.
    """
    from hier_intent.parallel import available_cores

    if size not in SIZES:
        raise fail(f"unknown --size {size!r}: choose small (default, < 10 min), thesis (full size) or tiny "
                   f"(tests)")
    jobs = available_cores() if n_jobs is None else int(n_jobs)
    if jobs < 1:
        raise fail(f"--n-jobs must be ≥ 1, got {n_jobs}")
    spec = dict(SIZES[size], traffic=traffic)
    if stride is not None:
        if int(stride) < 1:
            raise fail(f"--stride must be ≥ 1, got {stride}")
        spec["stride"] = int(stride)
    out = Path(out)
    _check_writable(out, "output directory")
    fig_dir = out / "figures"
    _check_writable(fig_dir, "figures directory")
    cdir = None
    if cache is not None:
        cdir = _cache_dir(Path(cache), size, seed, {k: v for k, v in spec.items() if k != "stride"})
        _check_writable(cdir, "cache directory")
    return jobs, spec, out, fig_dir, cdir


def _stage1_task(task):
    """One task of step 1's pool: ``("md", ...)`` the Monte Carlo, ``("sim", ...)`` a simulation chunk."""
    kind, payload = task
    return _md_task(payload) if kind == "md" else _sim_task(payload)


def _simulate(out: Path, spec: dict, seed: int, seeds: dict, ss_md, jobs: int, cdir, fig_dir: Path,
              progress: bool, notes: list) -> tuple[dict, dict]:
    """Step 1: the training and test sets (read from the cache where present) and the mode-detection
    Monte Carlo, in one pool (:func:`hier_intent.parallel.map_tasks`, the Monte Carlo first);
    writes ``out/data/{train,test}``. Returns ({"train", "test"}: (reports, truth, meta), Monte Carlo result)."""
    from tqdm.auto import tqdm

    from hier_intent.io import read_dataset, write_dataset

    log.info("1/4 simulating %s training and %s test flights at the thesis airport (%s traffic); mode-detection "
             "Monte Carlo (%s) — %d worker processes", f"{spec['train_ops'] + spec['train_random']:,}",
             f"{spec['test_ops'] + spec['test_random']:,}", spec["traffic"], "quick" if spec["md_quick"] else "full",
             jobs)
    data, need = {}, []
    for name, n_o, n_r in (("train", spec["train_ops"], spec["train_random"]),
                           ("test", spec["test_ops"], spec["test_random"])):
        if cdir is not None and all((cdir / name / f).is_file() for f in ("reports.parquet", "truth.parquet",
                                                                           "meta.json")):
            rep, tru, meta = read_dataset(cdir / name)
            data[name] = (rep, tru, meta)
            log.info("   %s set: cached → %s", name, cdir / name)
            notes.append(f"{name} set read from the cache {cdir / name}")
        else:
            need.append((name, seeds[name], n_o, n_r))
    sims = [(name, t) for name, ss, n_o, n_r in need for t in _sim_tasks("thesis", n_o, n_r, ss, spec["traffic"])]
    tasks = [("md", (ss_md, spec["md_quick"], str(fig_dir), spec["md_sizes"]))] + [("sim", t) for _, t in sims]
    with tqdm(total=sum(t[1] + t[2] for _, t in sims), desc="simulate", unit="flight", disable=not progress) as bar:
        def done(i, _res):
            if i > 0:
                bar.update(sims[i - 1][1][1] + sims[i - 1][1][2])
        res = map_tasks(_stage1_task, tasks, jobs, on_done=done)
    md = res[0]
    for name, ss, _, _ in need:
        parts = [r for (nm, _), r in zip(sims, res[1:]) if nm == name]
        rep, tru, meta = _merge_sim(parts, "thesis", {"seed_entropy": str(ss.entropy),
                                                      "seed_spawn_key": list(ss.spawn_key)})
        meta["seed"] = int(seed)
        meta["set"] = name
        data[name] = (rep, tru, meta)
        if cdir is not None:  # atomically: an interrupted entry is never taken as complete (issue #17)
            from hier_intent.outputs import atomic_directory

            with atomic_directory(cdir / name) as tmp:
                write_dataset(tmp, rep, tru, meta)
    for name in ("train", "test"):
        write_dataset(out / "data" / name, *data[name])
    return data, md


def _learn(out: Path, airport, data: dict, size: str, seed: int, learn_seed: int, jobs: int, cdir, progress: bool,
           notes: list, preset: str = "recommended"):
    """Step 2: the navigation model of the training set's complying flights (or the cached one);
    writes ``out/model.json``. Returns (model, the complying training reports)."""
    from hier_intent.navigation import NavigationModel

    from ..navigation_learner import NavigationModelLearner

    train_rep = data["train"][0]
    learn_rep = complying_reports(train_rep, data["train"][1])
    mcache = _model_cache(cdir, preset) if cdir is not None else None
    if mcache is not None and mcache.exists():
        model = NavigationModel.load(mcache)
        log.info("2/4 navigation model: cached → %s", mcache)
        notes.append(f"navigation model read from the cache {mcache}")
    else:
        log.info("2/4 learning the navigation model from the %s complying (airport-operations) flights of the %s "
                 "training flights", f"{learn_rep['flight_id'].nunique():,}", f"{train_rep['flight_id'].nunique():,}")
        learner = NavigationModelLearner(airport, rng=learn_seed, preset=preset, n_jobs=jobs, progress=progress)
        learner.fit(learn_rep, description=f"hier-intent reproduce --size {size} --seed {seed} --preset {preset}: "
                                           f"the training set's complying flights")
        model = learner.model_
        if mcache is not None:
            model.save(mcache)
    model.save(out / "model.json")
    return model, learn_rep


def _plot_model(model, airport, learn_rep, fig_dir: Path, size: str) -> None:
    """``figures/navigation_model.png`` (:func:`hier_intent.plotting.plot_navigation_model`)."""
    from hier_intent.plotting import plot_navigation_model

    plot_navigation_model(model, airport, fig_dir / "navigation_model.png", tracks=learn_rep,
                          title=f"Learned navigation model ({size} run, {learn_rep['flight_id'].nunique():,} "
                                f"complying training flights)")


def _evaluate_test(model, data: dict, stride: int, jobs: int, progress: bool):
    """Step 3: :func:`hier_intent.learning.experiments.evaluation.evaluate_dataset` on the test set, with the
    analog forecast fitted on the complying training flights' truth and the predictability bound.
    Returns (metrics, EvaluationSettings)."""
    from ..analog import AnalogForecaster
    from .evaluation import EvaluationSettings, evaluate_dataset

    settings = EvaluationSettings(stride=stride)
    test_rep, test_tru, _ = data["test"]
    log.info("3/4 evaluating on %s test flights (%s reports; prediction scored every %dth report)",
             f"{test_rep['flight_id'].nunique():,}", f"{len(test_rep):,}", settings.stride)
    # the analog (nearest-neighbour) forecast from the complying training flights' truth: a data-driven
    # comparison scored from the estimated state, and how predictable the test traffic is at all
    train_ops = _complying_truth(data["train"][1])
    analog = (AnalogForecaster(lookahead_s=settings.lookahead_s, stride=10).fit(train_ops)
              if not train_ops.empty else None)
    metrics, _raw = evaluate_dataset(model, test_rep, test_tru, settings=settings, n_jobs=jobs, progress=progress,
                                     analog=analog)
    metrics["prediction"]["analog_bound"] = _analog_bound(train_ops, test_tru, settings.stride)
    return metrics, settings


def _run_record(out: Path, size: str, seed: int, jobs: int, command: str, stride: int, data: dict, timings: dict,
                notes: list, spec: dict, md: dict) -> dict:
    """The metrics' ``run`` entry: title, command, sizes, seed, timings and notes."""
    count = lambda d, k: int((d[2].get(k, 0)))  # noqa: E731
    return {"title": f"hier-intent reproduce — the thesis's experiments ({size} size)",
            "command": command or f"hier-intent reproduce --out {out} --size {size} --seed {seed}",
            "size": size, "seed": int(seed), "n_jobs": jobs, "stride": stride,
            "n_train": {"ops": count(data["train"], "n_ops"), "random": count(data["train"], "n_random"),
                        "reports": int(len(data["train"][0]))},
            "n_test": {"ops": count(data["test"], "n_ops"), "random": count(data["test"], "n_random"),
                       "reports": int(len(data["test"][0]))},
            "timings_s": timings, "notes": notes + [
                f"mode-detection Monte Carlo: {'quick' if spec['md_quick'] else 'full'} variant "
                f"({md['mode_detection'].get('runs_per_rate', '?')} runs per rate)",
                f"prediction scored every {stride}th report of each test flight; classifier on every report",
                "model: `model.json`; data: `data/train`, `data/test` (re-score with `hier-intent evaluate --model "
                "model.json --data data/test --json m.json`)"]}


def _complying_truth(truth: pd.DataFrame) -> pd.DataFrame:
    """The truth rows of the complying (airport-operations) flights."""
    return _complying_rows(truth, truth)


def _analog_bound(train_ops: pd.DataFrame, test_truth: pd.DataFrame, stride: int) -> dict:
    """:func:`hier_intent.learning.analog.predictability_bound` on the complying flights (the population the
    prediction RMS is scored on): training ``train_ops``, test the complying flights of ``test_truth``."""
    from ..analog import predictability_bound

    te = _complying_truth(test_truth)
    if train_ops.empty or te.empty:
        return {}
    return predictability_bound(train_ops, te, lookahead_s=(40.0, 100.0, 200.0, 300.0), stride=stride)


# ====================================================================== evaluate
def evaluate(model_path, data_dir, json_path, figures_dir=None, *, n_jobs=None, stride: int = 10,
             p_cl_min: float | None = None, tau_cl: float | None = None, progress: bool = True,
             calibration_train=None) -> dict:
    """``hier-intent evaluate``: score a model on a simulated directory (with truth).

    ``calibration_train``: a simulated training directory; adds ``calibration`` (issue 19,
    :func:`.calibration.calibration_metrics`: the forecast errors learned there, scored on ``data_dir``).

    Returns
    -------
    dict
        The metrics written to ``json_path`` (``navigation_model``, ``classifier``, ``prediction``,
        ``informed``, ``search_cost``).

    Raises
    ------
    CLIError
        Missing files, data without truth, a model of another airport, bad options.
    """
    from hier_intent.io import check_truth_matches, read_dataset
    from hier_intent.navigation import NavigationModel
    from hier_intent.parallel import available_cores

    from .evaluation import EvaluationSettings, evaluate_dataset
    from .report import experiment_figures

    mp, dp, jp = Path(model_path), Path(data_dir), Path(json_path)
    if not mp.is_file():
        raise fail(f"no such model file: {mp}")
    if not (dp / "reports.parquet").is_file():
        raise fail(f"{dp} is not a simulated directory (no reports.parquet)")
    if not (dp / "truth.parquet").is_file():
        raise fail(f"{dp} has no truth.parquet: evaluate needs simulated data with truth")
    if (p_cl_min is None) != (tau_cl is None):
        raise fail("give both --p-cl-min and --tau-cl (a fixed operating point) or neither")
    if p_cl_min is not None and not (0.0 <= p_cl_min <= 1.0 and tau_cl >= 0):
        raise fail("--p-cl-min must lie in [0, 1] and --tau-cl must be ≥ 0")
    if int(stride) < 1:
        raise fail(f"--stride must be ≥ 1, got {stride}")
    jobs = available_cores() if n_jobs is None else int(n_jobs)
    if jobs < 1:
        raise fail(f"--n-jobs must be ≥ 1, got {n_jobs}")
    _check_writable(jp.parent if str(jp.parent) else Path("."), "JSON directory")
    if figures_dir is not None:
        _check_writable(Path(figures_dir), "figures directory")
    model = NavigationModel.load(mp)
    reports, truth, meta = read_dataset(dp)
    check_truth_matches(reports, truth, str(dp / "truth.parquet"))  # issue #17: the same flights and times
    if meta.get("airport") != model.airport:
        raise fail(f"the model {mp.name} is for airport {model.airport!r} but the data are from "
                         f"{meta.get('airport')!r}")
    chosen = None if p_cl_min is None else {"p_cl_min": float(p_cl_min), "tau_cl_s": float(tau_cl)}
    metrics, _ = evaluate_dataset(model, reports, truth, settings=EvaluationSettings(stride=int(stride)),
                                  chosen=chosen, n_jobs=jobs, progress=progress)
    full = {"navigation_model": navigation_metrics(model), **metrics}
    if calibration_train is not None:  # issue 19
        from .calibration import calibration_metrics
        from .evaluation import unlearned_model

        tr_rep, tr_tru, _ = read_dataset(Path(calibration_train))
        full["calibration"], _ = calibration_metrics(model, unlearned_model(model), tr_rep, reports, train_truth=tr_tru,
                                                     test_truth=truth, n_jobs=jobs)
    if figures_dir is not None:
        full["figures"] = experiment_figures(full, figures_dir)
    write_json(jp, full)
    return full


# ====================================================================== CLI
def _summary(m: dict) -> str:
    from .report import fmt

    cl, pr, inf = m.get("classifier", {}), m.get("prediction", {}), m.get("informed", {})
    ch = cl.get("chosen", {})
    la = pr.get("lookahead_s", [])
    rms = pr.get("rms_error_m", {})

    def at(k, t):
        v = rms.get(k)
        return v[la.index(t)] if v and t in la else None

    parts = [f"classifier: TPR {fmt(cl.get('tpr_at_fpr_0.05'))} at FPR ≤ 0.05 (τ_cl 0); chosen (p_cl_min "
             f"{fmt(ch.get('p_cl_min'))}, τ_cl {fmt(ch.get('tau_cl_s'))} s) TPR {fmt(ch.get('tpr'))} / FPR "
             f"{fmt(ch.get('fpr'))}",
             f"RMS at 200 / 300 s: learned {fmt(at('learned_pmin_0.05', 200.0))} / {fmt(at('learned_pmin_0.05', 300.0))} m, "
             f"state-only {fmt(at('state_only', 200.0))} / {fmt(at('state_only', 300.0))} m, mode-only "
             f"{fmt(at('mode_only', 200.0))} / {fmt(at('mode_only', 300.0))} m, unlearned "
             f"{fmt(at('unlearned', 200.0))} / {fmt(at('unlearned', 300.0))} m"]
    if inf.get("n_reports"):
        parts.append(f"informed / uninformed: paths {fmt(inf.get('paths_ratio'))}, states sampled "
                     f"{fmt(inf.get('states_sampled_ratio'))}, peak RMS {fmt(inf.get('peak_rms_ratio'))}")
    return "; ".join(parts)


def _cmd_reproduce(args) -> str:
    from hier_intent.outputs import check_output

    check_output(args.out, kind="dir", overwrite=args.overwrite)  # issue #17
    t0 = time.perf_counter()
    with scheduler(args.scheduler, args.n_jobs):  # every parallel step on it (docs/scale.md)
        m = reproduce(args.out, size=args.size, seed=args.seed, n_jobs=args.n_jobs, cache=args.cache,
                      progress=not args.quiet, command="hier-intent " + " ".join(sys.argv[1:]), stride=args.stride,
                      preset=args.preset, traffic=args.traffic)
    dt = time.perf_counter() - t0
    return (f"reproduced the thesis experiments ({args.size}, seed {args.seed}, preset {args.preset}, traffic "
            f"{args.traffic}) in "
            f"{dt / 60:.1f} min → "
            f"{Path(args.out) / 'report.md'}, metrics.json, figures/\n{_summary(m)}")


def _cmd_evaluate(args) -> str:
    from hier_intent.outputs import check_output

    check_output(args.json, inputs=[args.model, args.data], overwrite=args.overwrite, flag="--json")  # issue #17
    if args.figures:
        check_output(args.figures, kind="dir", inputs=[args.model, args.data], overwrite=args.overwrite,
                     flag="--figures")
    t0 = time.perf_counter()
    with scheduler(args.scheduler, args.n_jobs):
        m = evaluate(args.model, args.data, args.json, args.figures, n_jobs=args.n_jobs, stride=args.stride,
                     p_cl_min=args.p_cl_min, tau_cl=args.tau_cl, progress=not args.quiet,
                     calibration_train=args.calibration_train)
    dt = time.perf_counter() - t0
    fig = f", {len(m.get('figures', []))} figures → {args.figures}" if args.figures else ""
    return f"evaluated {args.model} on {args.data} in {dt:.0f} s → {args.json}{fig}\n{_summary(m)}"


def register(subparsers) -> None:
    """Add ``reproduce`` and ``evaluate`` to the ``hier-intent`` argument parser."""
    p = subparsers.add_parser("reproduce", help="the thesis's experiments end to end: report.md, metrics.json, figures")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--size", default="small",
                   help="small (default: ≈ 300 training / 200 test flights, < 10 min on 2 cores), thesis "
                        "(3,000 / 2,000, the full Monte Carlo) or tiny (a few dozen flights, for tests)")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"seed of everything (default {DEFAULT_SEED})")
    p.add_argument("--n-jobs", type=int, default=None, help="worker processes (default: every available core)")
    p.add_argument("--cache", default=None, help="cache the simulated data sets and the model here (explicit only)")
    p.add_argument("--stride", type=int, default=None,
                   help="score prediction every N-th report (default: 10 small, 5 thesis)")
    p.add_argument("--preset", default="recommended", choices=("recommended", "thesis"),
                   help="learner and inference settings: recommended (default, the project's) or thesis (the "
                        "thesis's configuration)")
    p.add_argument("--traffic", default="thesis", choices=("thesis", "windy"),
                   help="simulated traffic: thesis (default: appendix A as written — runway 09, no wind, constant "
                        "look-ahead) or windy (the earlier default: Weibull wind, two landing directions)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output (default: refuse)")
    p.add_argument("--scheduler", default="local", help=SCHEDULER_HELP)
    p.set_defaults(func=_cmd_reproduce)

    e = subparsers.add_parser("evaluate", help="score classification and prediction against a simulated directory")
    e.add_argument("--model", required=True, help="navigation model file (JSON)")
    e.add_argument("--data", required=True, help="simulated directory (reports.parquet, truth.parquet, meta.json)")
    e.add_argument("--json", required=True, help="output metrics JSON")
    e.add_argument("--figures", default=None, help="also write the figures (PNG) to this directory")
    e.add_argument("--stride", type=int, default=10, help="score prediction every N-th report (default 10)")
    e.add_argument("--p-cl-min", type=float, default=None, help="fixed classifier p_cl_min (with --tau-cl)")
    e.add_argument("--tau-cl", type=float, default=None, help="fixed classifier τ_cl, s (with --p-cl-min)")
    e.add_argument("--n-jobs", type=int, default=None, help="worker processes (default: every available core)")
    e.add_argument("--quiet", action="store_true", help="no progress output")
    e.add_argument("--overwrite", action="store_true", help="replace an existing output (default: refuse)")
    e.add_argument("--scheduler", default="local", help=SCHEDULER_HELP)
    e.add_argument("--calibration-train", default=None,
                   help="simulated training directory: also score the predictive mixtures (key calibration, issue 19)")
    e.set_defaults(func=_cmd_evaluate)

