"""Sub-commands of ``hier-intent`` provided by the ``learning`` package (see ``hier_intent.cli``).

``hier-intent learn --data PATH --airport NAME --out MODEL.json [--method em|pyro-map|pyro-vi]
[--seed S] [--n-jobs N] [--k thesis|auto|CT,CD,CH] [--figure PNG]`` (INTERFACES.md): learns a
navigation model (:class:`hier_intent.learning.navigation_learner.NavigationModelLearner`) from a simulated
directory, a canonical reports parquet or a TrajAir directory (read by the same loader as
``hier-intent plot``, :func:`hier_intent.cli._load_any`), writes the model file and optionally
the navigation-model figure (:func:`hier_intent.plotting.plot_navigation_model`).
"""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["register", "parse_k"]

#: Seed of ``learn`` when ``--seed`` is not given (recorded in the model file).
DEFAULT_SEED = 0


def parse_k(text: str):
    """``--k``: ``"thesis"``, ``"auto"`` or three integers ``"CT,CD,CH"`` (turn starts, climb/descent
    starts, level-offs), returned as what ``NavigationModelLearner(n_clusters=...)`` takes."""
    from hier_intent.cli import CLIError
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
    from hier_intent.cli import CLIError, _load_any
    from hier_intent.inference.extraction import available_cores

    from .navigation_learner import NavigationModelLearner

    t0 = time.perf_counter()
    n_clusters = parse_k(args.k)
    if args.n_jobs is not None and args.n_jobs < 1:
        raise CLIError("--n-jobs must be ≥ 1")
    n_jobs = args.n_jobs if args.n_jobs is not None else available_cores()
    data = Path(args.data)
    reports, _truth, airport_name = _load_any(data, args.airport)
    if airport_name is None:
        raise CLIError("the data do not name their airport: pass --airport")
    airport = load_airport(airport_name)
    if len(reports) == 0:
        raise CLIError(f"no reports in {data}")
    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise CLIError(f"--out must be a .json model file, got {out}")
    # pyro-map fits both phases by Pyro (the pruned, structurally sparse one too) unless --map-pruned em
    learner = NavigationModelLearner(airport, rng=args.seed, n_clusters=n_clusters, method=args.method,
                                     map_pruned=args.map_pruned, n_jobs=n_jobs, progress=not args.quiet)
    learner.fit(reports, description=str(data))
    out.parent.mkdir(parents=True, exist_ok=True)
    learner.model_.save(out)
    fig = ""
    if args.figure:
        from hier_intent.plotting import plot_navigation_model

        p = plot_navigation_model(learner.model_, airport, args.figure, tracks=reports)
        fig = f", figure → {p}"
    m = learner.metrics()
    ds = learner.model_.data_summary
    dt = time.perf_counter() - t0
    return (f"learned a navigation model at {airport.name} ({args.method}) from {ds['flights']} flights "
            f"({ds['hours']:.1f} h, {ds['observations']} observations): {m['n_states']} states, branching "
            f"factor {m['branching_factor']:.2f}, {m['em_iterations']} iterations, log-likelihood full "
            f"{m['log_likelihood_full']:.2f} → pruned {m['log_likelihood_pruned']:.2f}, in {dt:.1f} s → {out}{fig}")


def register(subparsers) -> None:
    """Add this package's sub-commands to the ``hier-intent`` argument parser."""
    p = subparsers.add_parser("learn", help="learn a navigation model from tracks (MCPs → k-means → Baum–Welch)")
    p.add_argument("--data", required=True, help="simulated directory, reports parquet or TrajAir directory")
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
    p.add_argument("--k", default="thesis",
                   help="clusters per kind: thesis (11/7/6), auto (knee of the curve) or CT,CD,CH")
    p.add_argument("--figure", default=None, help="also write the navigation-model figure (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_learn)
