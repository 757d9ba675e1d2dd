"""The ``hier-intent`` data and model commands: ``simulate``, ``plot``, ``learn``, ``predict``.

Registered with the dispatcher :mod:`hier_intent.cli` through the ``hier_intent.commands``
entry point (``pyproject.toml``). Each command function takes the parsed arguments and returns
its one-line summary, or raises :class:`hier_intent.cli.CLIError` (or ``ValueError``) with a
one-line reason for bad input (exit status 2).

* ``simulate --airport NAME --ops N --random N --seed S --out DIR [--traffic thesis|windy|daily]
  [--start UTC_ISO] [--days N]``: airport operations and random flights with ADS-B reports
  (:func:`hier_intent.simulator.core.simulate_dataset`; ``daily``:
  :func:`hier_intent.simulator.daily.simulate_daily`).
* ``plot --data PATH --out FILE.png``: ground track and altitude profile of chosen flights.
* ``learn --data PATH --airport NAME --out MODEL.json [--method em|pyro-map|pyro-vi]``: a
  navigation model (:class:`hier_intent.learning.navigation_learner.NavigationModelLearner`).
* ``predict --model MODEL.json --data PATH --out FILE.parquet``: the streaming intent inference
  (:func:`hier_intent.inference.tracker.predict_reports`) over every report of every flight.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from hier_intent.cli import CLIError
from hier_intent.io import DEFAULT_RADIUS_M, far_flights, read_any
from hier_intent.outputs import atomic_directory, atomic_path, check_output
from hier_intent.parallel import SCHEDULER_HELP, scheduler

__all__ = ["register", "parse_k", "report_validation", "read_checked"]

log = logging.getLogger(__name__)

#: Seed of ``learn`` when ``--seed`` is not given (recorded in the model file).
DEFAULT_SEED = 0
#: Image formats ``plot --out`` and ``learn --figure`` write (from the suffix).
PLOT_FORMATS = (".png", ".pdf", ".svg")
OVERWRITE_HELP = "replace an existing output (default: refuse)"


def _cmd_simulate(args) -> str:
    import numpy as np

    from hier_intent.airports import load_airport
    from hier_intent.io import write_dataset
    from hier_intent.model import ADSBErrorModel

    if args.ops < 0 or args.random < 0:
        raise CLIError("--ops and --random must be non-negative")
    if args.ops + args.random == 0:
        raise CLIError("nothing to simulate: --ops and --random are both 0")
    from hier_intent.model import NACP_R95_M, NACV_R95_MPS

    for flag, v, table in (("--nacp", args.nacp, NACP_R95_M), ("--nacv", args.nacv, NACV_R95_MPS)):
        if v not in table:
            raise CLIError(f"{flag} must be an integer in {min(table)}..{max(table)}, got {v}")
    out = check_output(args.out, kind="dir", overwrite=args.overwrite)
    airport = load_airport(args.airport)
    model = ADSBErrorModel(nacp=args.nacp, nacv=args.nacv, has_velocity=not args.position_only)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    ds = _simulated(args, airport, rng, model)
    ds.meta["seed"] = args.seed
    ds.meta["command"] = " ".join(sys.argv)
    with atomic_directory(out) as tmp:  # --overwrite: the earlier data set is replaced whole
        write_dataset(tmp, ds.reports, ds.truth, ds.meta)
    dt = time.perf_counter() - t0
    n_fl = ds.reports["flight_id"].nunique()
    n_days = ds.meta.get("days", 0)
    when = f" over {n_days} day{'s' if n_days != 1 else ''} from {ds.meta['start']}" if "start" in ds.meta else ""
    return (f"simulated {n_fl} flights ({args.ops} airport operations, {args.random} random) at "
            f"{args.airport}{when}: {len(ds.reports):,} reports, "
            f"{len(ds.reports) / 3600.0:.1f} flight-hours, in {dt:.1f} s → {out}/")


def _simulated(args, airport, rng, model):
    """The data set of ``simulate``: ``daily`` traffic, or a named traffic (with ``--start``: UTC
    timestamps spread over ``--days``; without, ``t`` in seconds as before)."""
    from hier_intent.simulator.core import simulate_dataset
    from hier_intent.simulator.daily import DEFAULT_DAYS, DEFAULT_START, simulate_daily, spread_start_times

    days = DEFAULT_DAYS if args.days is None else args.days
    if days < 1:
        raise CLIError(f"--days must be >= 1, got {days}")
    if args.start is not None:
        import pandas as pd
        try:
            pd.Timestamp(args.start)
        except ValueError:
            raise CLIError(f"--start must be a UTC ISO 8601 time such as 2026-06-01T00:00Z, got {args.start!r}") from None
    if args.traffic == "daily":
        return simulate_daily(airport, args.ops, args.random, rng, start=args.start or DEFAULT_START, days=days,
                              error_model=model, progress=not args.quiet)
    ds = simulate_dataset(airport, args.ops, args.random, rng, error_model=model,
                          progress=not args.quiet, traffic=args.traffic)
    return ds if args.start is None else spread_start_times(ds, args.start, days, rng)


def report_validation(reports, source, *, strict: bool = False) -> None:
    """Print (as a warning) what :func:`hier_intent.io.validate_reports` dropped or repaired in the
    data read from ``source``, counted by reason; raise :class:`CLIError` when it kept no row (saying
    why, e.g. "timestamps look like milliseconds") or, with ``strict``, when it dropped any."""
    v = reports.attrs.get("validation")
    if v is None:
        return
    if v.n_rows_in and v.n_rows_out == 0:
        raise CLIError(f"{source}: no usable reports ({v.one_line()})")
    if v.issues:
        log.warning("%s: validation: %s", source, v.one_line())
    if strict and v.n_dropped:
        raise CLIError(f"{source}: --strict: validation dropped {v.n_dropped:,} of {v.n_rows_in:,} rows "
                       f"({', '.join(f'{k} {n:,}' for k, n in v.counts()['dropped'].items())})")


def read_checked(args):
    """``read_any(args.data, args.airport)`` with the validation shown (:func:`report_validation`,
    ``args.strict``) and the airport required: (reports, truth, airport name)."""
    reports, truth, airport = read_any(Path(args.data), args.airport)
    report_validation(reports, args.data, strict=bool(getattr(args, "strict", False)))
    if airport is None:
        raise CLIError(f"{args.data}: the data do not name their airport: pass --airport")
    return reports, truth, airport


def _far_message(ids: list, dmax: float, radius_km: float, airport: str) -> str:
    shown = ", ".join(ids[:3]) + (" …" if len(ids) > 3 else "")
    return (f"{len(ids)} flights reach beyond {radius_km:g} km of {airport} (up to {dmax / 1000:,.0f} km: {shown}); "
            f"wrong --airport or units? (--radius-km sets the limit)")


def _cmd_plot(args) -> str:
    from hier_intent.airports import load_airport
    from hier_intent.plotting import plot_flights

    out = check_output(args.out, inputs=[args.data], overwrite=args.overwrite)
    if out.suffix.lower() not in PLOT_FORMATS:
        raise CLIError(f"--out must be an image file ({', '.join(PLOT_FORMATS)}), got {out}")
    reports, truth, airport_name = read_checked(args)
    airport = load_airport(airport_name)
    ids = args.flights.split(",") if args.flights else None
    if ids:
        missing = sorted(set(ids) - set(reports["flight_id"].unique()))
        if missing:
            raise CLIError(f"flights not in the data: {', '.join(missing[:5])}")
    with atomic_path(out) as tmp:
        plot_flights(reports, airport, flight_ids=ids, truth=truth, path=tmp, max_flights=args.max)
    n = len(ids) if ids else min(args.max, reports["flight_id"].nunique())
    return f"plotted {n} flights at {airport_name} → {out}"


def parse_k(text: str):
    """``--k``: ``"thesis"``, ``"auto"`` or three integers ``"CT,CD,CH"`` (turn starts, climb/descent
    starts, level-offs), returned as what ``NavigationModelLearner(n_clusters=...)`` takes."""
    from hier_intent.model import TCPKind

    if text in ("thesis", "auto"):
        return text
    parts = text.split(",")
    try:
        ks = [int(p) for p in parts]
    except ValueError:
        ks = []
    if len(ks) != 3 or any(k < 1 for k in ks):
        raise CLIError(f"--k must be 'thesis', 'auto' or three positive integers CT,CD,CH; got {text!r}")
    return dict(zip((TCPKind.TURN_START, TCPKind.CLIMB_DESCENT_START, TCPKind.CLIMB_DESCENT_END), ks))


def _cmd_learn(args) -> str:
    from hier_intent.airports import load_airport
    from hier_intent.parallel import available_cores

    from ..navigation_learner import NavigationModelLearner
    from ..partitioned import data_files

    t0 = time.perf_counter()
    k_kw = {} if args.k is None else {"n_clusters": parse_k(args.k)}  # default: the preset's
    if args.n_jobs is not None and args.n_jobs < 1:
        raise CLIError("--n-jobs must be ≥ 1")
    n_jobs = args.n_jobs if args.n_jobs is not None else available_cores()
    data = Path(args.data)
    out = check_output(args.out, inputs=[data], overwrite=args.overwrite)
    if out.suffix.lower() != ".json":
        raise CLIError(f"--out must be a .json model file, got {out}")
    if args.figure:
        fig_out = check_output(args.figure, inputs=[data, out], overwrite=args.overwrite, flag="--figure")
        if fig_out.suffix.lower() not in PLOT_FORMATS:
            raise CLIError(f"--figure must be an image file ({', '.join(PLOT_FORMATS)}), got {fig_out}")
    if not args.radius_km > 0:
        raise CLIError(f"--radius-km must be > 0, got {args.radius_km}")
    from .context import check_context_names, learn_context_names, learn_context_prior

    names = learn_context_names(args.context)  # one line CLIError/ValueError on a bad --context
    files = data_files(args.data)  # many parquet files: each worker reads its own (docs/scale.md)
    if files is not None:
        if names:
            raise CLIError("--context needs one data set (a directory or a parquet file), not many parquet files")
        return _learn_files(args, files, out, n_jobs, k_kw, t0)
    reports, _truth, airport_name = read_checked(args)
    airport = load_airport(airport_name)
    if len(reports) == 0:
        raise CLIError(f"no reports in {data}")
    if names:
        check_context_names(reports, _truth, airport, names)  # before any work
    far, dmax = far_flights(reports, args.radius_km * 1000.0)
    if far:
        raise CLIError(f"{data}: " + _far_message(far, dmax, args.radius_km, airport.name))
    # pyro-map fits both phases by Pyro (the pruned, structurally sparse one too) unless --map-pruned em
    learner = NavigationModelLearner(airport, rng=args.seed, preset=args.preset, method=args.method,
                                     map_pruned=args.map_pruned, n_jobs=n_jobs, progress=not args.quiet, **k_kw)
    with scheduler(args.scheduler, n_jobs):
        learner.fit(reports, description=str(data))
    ctx = learn_context_prior(learner, reports, _truth, airport, names, seed=args.seed) if names else ""
    return _save_learned(args, learner, airport, out, reports, t0) + ctx


def _learn_files(args, files, out, n_jobs, k_kw, t0) -> str:
    """``learn`` over many parquet files (:func:`hier_intent.learning.partitioned.learn_from_files`)."""
    from hier_intent.airports import load_airport

    from ..navigation_learner import NavigationModelLearner
    from ..partitioned import learn_from_files, probe_files

    with scheduler(args.scheduler, n_jobs):
        airport_name, cfg = probe_files(files, args.airport)
        if airport_name is None:
            raise CLIError(f"{files[0]}: the data do not name their airport: pass --airport")
        airport = load_airport(airport_name)
        learner = NavigationModelLearner(airport, rng=args.seed, preset=args.preset, method=args.method,
                                         map_pruned=args.map_pruned, n_jobs=n_jobs, progress=not args.quiet,
                                         estimator_config=cfg, **k_kw)
        learn_from_files(learner, files, description=str(args.data), n_jobs=n_jobs)
    return _save_learned(args, learner, airport, out, None, t0)


def _save_learned(args, learner, airport, out, reports, t0) -> str:
    """Save the model (and its figure) of ``learn``; the one-line summary."""
    out.parent.mkdir(parents=True, exist_ok=True)
    learner.model_.save(out)  # atomic (hier_intent.jsonio.write_text_atomic)
    fig = ""
    if args.figure:
        from hier_intent.plotting import plot_navigation_model

        with atomic_path(args.figure) as tmp:
            plot_navigation_model(learner.model_, airport, tmp, tracks=reports)
        fig = f", figure → {Path(args.figure)}"
    m = learner.metrics()
    ds = learner.model_.data_summary
    dt = time.perf_counter() - t0
    return (f"learned a navigation model at {airport.name} ({args.method}) from {ds['flights']} flights "
            f"({ds['hours']:.1f} h, {ds['observations']} observations): {m['n_states']} states, branching "
            f"factor {m['branching_factor']:.2f}, {m['em_iterations']} iterations, log-likelihood full "
            f"{m['log_likelihood_full']:.2f} → pruned {m['log_likelihood_pruned']:.2f}, in {dt:.1f} s → {out}{fig}")


def _cmd_predict(args) -> str:
    from hier_intent.navigation import NavigationModel

    from hier_intent.inference.tracker import predict_reports

    model_path = Path(args.model)
    if not model_path.is_file():
        raise CLIError(f"no such model file: {model_path}")
    dest = check_output(args.out, inputs=[model_path, args.data], overwrite=args.overwrite)
    if not args.radius_km > 0:
        raise CLIError(f"--radius-km must be > 0, got {args.radius_km}")
    model = NavigationModel.load(model_path)
    reports, _truth, airport = read_checked(args)
    if airport != model.airport:
        raise CLIError(f"the model {model_path.name} is for airport {model.airport!r} but the data are from "
                       f"{airport!r}")
    if args.goal is not None:
        goals = {model.states[g].name for g in model.goal_states}
        if args.goal not in goals:
            raise CLIError(f"unknown goal {args.goal!r}; the model's goal states: {', '.join(sorted(goals))}")
    if not (0.0 < args.p_min <= 1.0):
        raise CLIError(f"--p-min must lie in (0, 1], got {args.p_min}")
    if not args.horizon > 0:
        raise CLIError(f"--horizon must be > 0 s, got {args.horizon}")
    if args.every < 1:
        raise CLIError(f"--every must be ≥ 1, got {args.every}")
    if args.conflicts is not None and args.forecast_errors is None:
        raise CLIError("--conflicts needs --forecast-errors (the σ and dead-reckoning share of the mixtures)")
    if len(reports) == 0:
        raise CLIError(f"{args.data}: no reports (empty track)")
    far, dmax = far_flights(reports, args.radius_km * 1000.0)
    if far:  # reported, not refused: the prediction of the other flights is still wanted
        log.warning("%s: %s", args.data, _far_message(far, dmax, args.radius_km, airport))
    t0 = time.perf_counter()
    from .context import model_context

    prior, context = model_context(model, reports, _truth)  # the model file's context prior and encoder
    out = predict_reports(model, reports, p_min=args.p_min, horizon_s=args.horizon, lookahead_s=args.lookahead,
                          goal=args.goal, every=args.every, p_cl_min=args.p_cl_min, tau_cl=args.tau_cl,
                          airport=airport, progress=not args.quiet, prior=prior, context=context)
    s = dict(out.attrs.pop("summary"))
    out.attrs.clear()
    if args.forecast_errors is not None:  # issue 19: each path point's s.d. (docs/forecast.md)
        from hier_intent.learning.forecast_errors import load_forecast_errors, sigma_columns

        try:
            out = sigma_columns(out, load_forecast_errors(args.forecast_errors))
        except (OSError, ValueError, KeyError) as e:
            raise CLIError(f"--forecast-errors {args.forecast_errors}: {e}")
    if args.conflicts is not None:  # issue 19: pairwise P(loss of separation within 120 s)
        from .conflicts import write_conflicts_table

        write_conflicts_table(args, out, reports, check_output(args.conflicts, inputs=[model_path, args.data, dest],
                                                              overwrite=args.overwrite))
    with atomic_path(dest) as tmp:
        out.to_parquet(tmp, index=False)
    dt = time.perf_counter() - t0
    comp = s["complying_reports"] / max(s["reports_with_estimate"], 1)
    return (f"predicted {s['flights']} flights, {s['reports']:,} reports ({comp:.0%} complying) at "
            f"{model.airport} with p_min {args.p_min:g}, horizon {args.horizon:g} s"
            f"{', goal ' + args.goal if args.goal else ''}: {len(out):,} rows in {dt:.1f} s → {dest}")


def register(subparsers) -> None:
    """Add ``simulate``, ``plot``, ``learn`` and ``predict`` to the ``hier-intent`` argument parser."""
    sub = subparsers
    s = sub.add_parser("simulate", help="simulate airport operations and random flights with ADS-B reports")
    s.add_argument("--airport", default="thesis", help="airport name (thesis, KBTP, YJLC)")
    s.add_argument("--ops", type=int, default=50, help="number of airport-operations flights")
    s.add_argument("--random", type=int, default=50, help="number of randomly maneuvering flights")
    s.add_argument("--seed", type=int, required=True, help="random seed (required: no hidden default)")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--nacp", type=int, default=9, help="ADS-B NACp (default 9: 30 m)")
    s.add_argument("--nacv", type=int, default=2, help="ADS-B NACv (default 2: 3 m/s)")
    s.add_argument("--position-only", action="store_true", help="reports without velocity")
    s.add_argument("--traffic", default="thesis", choices=("thesis", "windy", "daily"),
                   help="thesis (default: appendix A as written — runway 09, no wind, constant look-ahead), "
                        "windy (the earlier default: Weibull wind, two landing directions) or daily (several days "
                        "with UTC timestamps, an operation mix by local time and day of week, hourly wind)")
    s.add_argument("--start", default=None,
                   help="UTC ISO 8601 start (e.g. 2026-06-01T00:00Z): t becomes UTC timestamps, flight starts "
                        "spread over --days (daily: default 2026-06-01T00:00Z; others: without it t stays seconds)")
    s.add_argument("--days", type=int, default=None, help="number of days from --start (default 7)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--overwrite", action="store_true", help="replace an existing data set as a whole (default: refuse)")
    s.set_defaults(func=_cmd_simulate)

    pl = sub.add_parser("plot", help="ground track and altitude profile PNG of chosen flights")
    pl.add_argument("--data", required=True, help="simulated directory, reports parquet or TrajAir directory")
    pl.add_argument("--airport", default=None, help="airport name (default: from the data)")
    pl.add_argument("--flights", default=None, help="comma-separated flight ids (default: the first --max)")
    pl.add_argument("--max", type=int, default=12, help="at most this many flights")
    pl.add_argument("--out", required=True, help="output PNG path")
    pl.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    pl.add_argument("--strict", action="store_true", help="refuse data that validation had to drop rows from")
    pl.set_defaults(func=_cmd_plot)
    p = subparsers.add_parser("learn", help="learn a navigation model from tracks (MCPs → k-means → Baum–Welch)")
    p.add_argument("--data", required=True, help="simulated directory, reports parquet, TrajAir directory, or many "
                   "reports parquet files: a directory of them or a quoted glob ('days/*.parquet')")
    p.add_argument("--airport", default=None, help="airport name (default: from the data; TrajAir: KBTP)")
    p.add_argument("--out", required=True, help="output model file (.json)")
    p.add_argument("--method", choices=("em", "pyro-map", "pyro-vi"), default="em",
                   help="HMM fit: Baum–Welch (default), Pyro MAP, or Pyro variational Bayes")
    p.add_argument("--map-pruned", choices=("pyro", "em"), default="pyro",
                   help="with --method pyro-map: fit the pruned phase by Pyro MAP (default) or by EM")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"seed of k-means and VI (default {DEFAULT_SEED}; stored in the model file)")
    p.add_argument("--n-jobs", type=int, default=None, help="worker processes for the MCP extraction "
                   "(default: every available core)")
    p.add_argument("--preset", default="recommended", choices=("recommended", "thesis"),
                   help="learner settings: recommended (default: k 11/20/20, exit states, entry points, the "
                        "recommended inference settings) or thesis (the thesis's configuration)")
    p.add_argument("--k", default=None,
                   help="clusters per kind: thesis (11/7/6), auto (knee of the curve) or CT,CD,CH "
                        "(default: the preset's)")
    p.add_argument("--figure", default=None, help="also write the navigation-model figure (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    p.add_argument("--strict", action="store_true", help="refuse data that validation had to drop rows from")
    p.add_argument("--radius-km", type=float, default=DEFAULT_RADIUS_M / 1000.0,
                   help="flights farther from the airport are refused (default %(default)g km)")
    p.add_argument("--scheduler", default="local", help=SCHEDULER_HELP)
    p.add_argument("--context", default="none", help="context prior learned with the model and recorded in its file: "
                   "none (default) or a comma-separated list of wind, time_of_day, day_of_week, season, runway "
                   "or report columns (docs/context.md)")
    p.set_defaults(func=_cmd_learn)

    p = subparsers.add_parser("predict", help="streaming intent inference and trajectory prediction over a data set")
    p.add_argument("--model", required=True, help="navigation model file (JSON)")
    p.add_argument("--data", required=True, help="simulated directory, reports parquet or TrajAir directory")
    p.add_argument("--out", required=True, help="output parquet file")
    p.add_argument("--p-min", type=float, default=0.05, help="minimum path probability (default 0.05)")
    p.add_argument("--horizon", type=float, default=300.0, help="maximum path time t_max, s (default 300)")
    p.add_argument("--goal", default=None, help="known goal state for every flight (e.g. threshold_27)")
    p.add_argument("--every", type=int, default=1, help="write predictions for every N-th report (default 1)")
    p.add_argument("--lookahead", default="10:300:10",
                   help="look-ahead times, start:stop:step or a,b,c in s (default 10:300:10)")
    p.add_argument("--p-cl-min", type=float, default=None,
                   help="classifier threshold floor (default: the IntentConfig default, 1e-4)")
    p.add_argument("--tau-cl", type=float, default=None,
                   help="classifier time constant, reports (default: the IntentConfig default, 10)")
    p.add_argument("--airport", default=None, help="airport of the data (default: from the data)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    p.add_argument("--strict", action="store_true", help="refuse data that validation had to drop rows from")
    p.add_argument("--radius-km", type=float, default=DEFAULT_RADIUS_M / 1000.0,
                   help="flights farther from the airport are reported (default %(default)g km)")
    p.add_argument("--forecast-errors", default=None,
                   help="forecast-errors file (docs/forecast.md): adds sigma_along_m, sigma_cross_m, sigma_vertical_m")
    p.add_argument("--conflicts", default=None,
                   help="also write a parquet table of pairwise P(loss of separation within 120 s) (needs "
                        "--forecast-errors; docs/forecast.md)")
    p.set_defaults(func=_cmd_predict)
