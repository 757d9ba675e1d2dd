"""Sub-commands of ``hier-intent`` provided by the ``inference`` package (see ``hier_intent.cli``).

* ``predict --model MODEL.json --data PATH --out FILE.parquet [--p-min P] [--horizon S]
  [--goal NAME] [--every N] [--lookahead SPEC] [--p-cl-min P] [--tau-cl S] [--airport NAME]``:
  the streaming intent inference (:func:`hier_intent.inference.tracker.predict_reports`) over every report
  of every flight; one row per (flight, report time, path, look-ahead time).
"""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["register"]


def _cmd_predict(args) -> str:
    from hier_intent.cli import CLIError, _load_any
    from hier_intent.navigation import NavigationModel

    from .tracker import predict_reports

    model_path = Path(args.model)
    if not model_path.is_file():
        raise CLIError(f"no such model file: {model_path}")
    model = NavigationModel.load(model_path)
    reports, _truth, airport = _load_any(Path(args.data), args.airport)
    if airport is not None and airport != model.airport:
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
    if len(reports) == 0:
        raise CLIError(f"{args.data}: no reports (empty track)")
    t0 = time.perf_counter()
    out = predict_reports(model, reports, p_min=args.p_min, horizon_s=args.horizon, lookahead_s=args.lookahead,
                          goal=args.goal, every=args.every, p_cl_min=args.p_cl_min, tau_cl=args.tau_cl,
                          airport=airport, progress=not args.quiet)
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    s = dict(out.attrs.pop("summary"))
    out.attrs.clear()
    out.to_parquet(dest, index=False)
    dt = time.perf_counter() - t0
    comp = s["complying_reports"] / max(s["reports_with_estimate"], 1)
    return (f"predicted {s['flights']} flights, {s['reports']:,} reports ({comp:.0%} complying) at "
            f"{model.airport} with p_min {args.p_min:g}, horizon {args.horizon:g} s"
            f"{', goal ' + args.goal if args.goal else ''}: {len(out):,} rows in {dt:.1f} s → {dest}")


def register(subparsers) -> None:
    """Add this package's sub-commands to the ``hier-intent`` argument parser."""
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
    p.add_argument("--p-cl-min", type=float, default=1e-4, help="classifier threshold floor (default 1e-4)")
    p.add_argument("--tau-cl", type=float, default=10.0, help="classifier time constant, reports (default 10)")
    p.add_argument("--airport", default=None, help="airport of the data (default: from the data)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_predict)
