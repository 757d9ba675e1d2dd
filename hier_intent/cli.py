"""The ``hier-intent`` command line (INTERFACES.md). Also ``python -m hier_intent``.

Every command prints a short human summary, shows progress on long work, and exits non-zero
with a one-line reason on bad input.

The model-layer commands (``simulate``, ``plot``) live here. Commands that need the inference or
learning layers are registered by those packages (``inference/commands.py``,
``learning/commands.py``, each with ``register(subparsers)``); this module finds them by name
with :func:`importlib.import_module`, so that ``hier_intent`` never imports them statically
(imports flow ``hier_intent`` ← ``inference`` ← ``learning``). A command's function returns its
one-line summary, or raises :class:`CLIError` / ``ValueError`` for bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

__all__ = ["main", "build_parser"]


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


#: Packages that add sub-commands (each module has ``register(subparsers)``).
COMMAND_MODULES = ("hier_intent.inference.commands", "hier_intent.learning.commands", "hier_intent.learning.experiments", "hier_intent.learning.trajair",
                   "hier_intent.learning.compare_inference")


def _cmd_simulate(args) -> str:
    import numpy as np

    from .airports import load_airport
    from .io import write_dataset
    from .model import ADSBErrorModel
    from .simulator.core import simulate_dataset

    if args.ops < 0 or args.random < 0:
        raise CLIError("--ops and --random must be non-negative")
    if args.ops + args.random == 0:
        raise CLIError("nothing to simulate: --ops and --random are both 0")
    airport = load_airport(args.airport)
    model = ADSBErrorModel(nacp=args.nacp, nacv=args.nacv, has_velocity=not args.position_only)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    ds = simulate_dataset(airport, args.ops, args.random, rng, error_model=model,
                          progress=not args.quiet)
    ds.meta["seed"] = args.seed
    ds.meta["command"] = " ".join(sys.argv)
    out = Path(args.out)
    write_dataset(out, ds.reports, ds.truth, ds.meta)
    dt = time.perf_counter() - t0
    n_fl = ds.reports["flight_id"].nunique()
    return (f"simulated {n_fl} flights ({args.ops} airport operations, {args.random} random) at "
            f"{args.airport}: {len(ds.reports):,} reports, "
            f"{len(ds.reports) / 3600.0:.1f} flight-hours, in {dt:.1f} s → {out}/")


def _load_any(path: Path, airport_name: str | None):
    """Reports (and truth, if any) from a simulated directory, a parquet file or a TrajAir dir."""
    from .io import read_dataset, read_reports, read_trajair

    if not path.exists():
        raise CLIError(f"no such file or directory: {path}")
    if path.is_dir() and (path / "reports.parquet").exists():
        reports, truth, meta = read_dataset(path)
        return reports, truth, airport_name or meta.get("airport")
    if path.is_file() and path.suffix == ".parquet":
        reports = read_reports(path)
        return reports, None, airport_name or reports.attrs.get("airport")
    if path.is_dir():
        reports = read_trajair(path, airport=airport_name or "KBTP")
        return reports, None, airport_name or "KBTP"
    raise CLIError(f"cannot read {path}: expected a simulated directory, a .parquet file or a TrajAir directory")


def _cmd_plot(args) -> str:
    from .airports import load_airport
    from .plotting import plot_flights

    reports, truth, airport_name = _load_any(Path(args.data), args.airport)
    if airport_name is None:
        raise CLIError("the data do not name their airport: pass --airport")
    airport = load_airport(airport_name)
    ids = args.flights.split(",") if args.flights else None
    if ids:
        missing = sorted(set(ids) - set(reports["flight_id"].unique()))
        if missing:
            raise CLIError(f"flights not in the data: {', '.join(missing[:5])}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_flights(reports, airport, flight_ids=ids, truth=truth, path=out, max_flights=args.max)
    n = len(ids) if ids else min(args.max, reports["flight_id"].nunique())
    return f"plotted {n} flights at {airport_name} → {out}"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    p = argparse.ArgumentParser(prog="hier-intent", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="store_true", help="print the version and exit")
    sub = p.add_subparsers(dest="command")

    s = sub.add_parser("simulate", help="simulate airport operations and random flights with ADS-B reports")
    s.add_argument("--airport", default="thesis", help="airport name (thesis, KBTP, YJLC)")
    s.add_argument("--ops", type=int, default=50, help="number of airport-operations flights")
    s.add_argument("--random", type=int, default=50, help="number of randomly maneuvering flights")
    s.add_argument("--seed", type=int, required=True, help="random seed (required: no hidden default)")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--nacp", type=int, default=9, help="ADS-B NACp (default 9: 30 m)")
    s.add_argument("--nacv", type=int, default=2, help="ADS-B NACv (default 2: 3 m/s)")
    s.add_argument("--position-only", action="store_true", help="reports without velocity")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_simulate)

    pl = sub.add_parser("plot", help="ground track and altitude profile PNG of chosen flights")
    pl.add_argument("--data", required=True, help="simulated directory, reports parquet or TrajAir directory")
    pl.add_argument("--airport", default=None, help="airport name (default: from the data)")
    pl.add_argument("--flights", default=None, help="comma-separated flight ids (default: the first --max)")
    pl.add_argument("--max", type=int, default=12, help="at most this many flights")
    pl.add_argument("--out", required=True, help="output PNG path")
    pl.set_defaults(func=_cmd_plot)
    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hier-intent``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from . import __version__

        print(f"hier-intent {__version__}")
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        summary = args.func(args)
    except (CLIError, KeyError, ValueError, FileNotFoundError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"hier-intent {args.command}: error: {msg}", file=sys.stderr)
        return 2
    print(summary)
    return 0
