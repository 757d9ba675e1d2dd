"""Throughput of the whole intent chain per aircraft-update, by fleet size and by stage (issue 5).

One ``IntentTracker.update`` per report of every aircraft runs: IMM estimation and CUSUM MCPs,
navigation-state matching and goal events with the previous-state filter, the next-state
likelihood, the behavior classifier, the path search (p_min 0.05, t_max 300 s) and the
closed-form trajectories of every path at 10 s steps to 300 s (30 look-ahead times), plus the
two propagation baselines.

Fleet: simulated flights at the thesis airport (half airport operations, half random
maneuvering); aircraft i replays flight i mod F from a random start report, so every aircraft
is live for the whole run. The first ``warmup`` reports are not timed (the classifier's k_man
needs tens of reports before complying aircraft are recognised, and with them the search and
trajectory stages start to cost). Timing per stage comes from the tracker's own timer (one
``perf_counter`` pair per stage and update). All on one core (BLAS limited to one thread).

The same code is also run unbatched — one aircraft per ``update`` call — on the same fleet;
``batched_vs_unbatched`` is the ratio of aircraft-updates per second.

With ``--context`` the fleets of 100 and 1,000 aircraft also run with a log-linear context prior
(issue #16; one feature x ~ N(0, 1) per aircraft, destination log-weights x · c_s and goal
log-weights x · c_g with c ~ N(0, 1) fixed by the seed: :func:`context_prior`) next to the same
fleet without one (alternated, best of three runs each, aircraft-updates per CPU second);
``context`` holds both rates and their ratio.

Usage: ``python benchmarks/intent_throughput.py [--quick | --smoke] [--json PATH] [--model MODEL.json] [--context]``
(``--smoke``: :data:`SIZES` ``smoke``, the same fleet sizes over a few reports — seconds, for
tests/test_benchmark_scripts.py; every stage runs, the rates mean little).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from hier_intent.airports import load_airport
from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.jsonio import write_json
from hier_intent.navigation import NavigationModel
from hier_intent.simulator.core import simulate_dataset
from hier_intent.inference.tracker import STAGES, IntentTracker

COLS = ("t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")

#: Simulated flights, warm-up reports, timed reports and the unbatched fleets of each size.
SIZES = {"full": {"n_flights": 100, "warmup": 90, "steps": 60, "unbatched": (100, 1000)},
         "quick": {"n_flights": 40, "warmup": 60, "steps": 30, "unbatched": (100,)},
         "smoke": {"n_flights": 10, "warmup": 12, "steps": 2, "unbatched": (100,)}}


def fleet_arrays(reports, n_aircraft: int, n_steps: int, rng: np.random.Generator) -> dict:
    """(N, n_steps) arrays of N aircraft replaying simulated flights from random start reports."""
    groups = [g for _, g in reports.groupby("flight_id", sort=True) if len(g) >= n_steps]
    if not groups:
        raise ValueError(f"no simulated flight has {n_steps} reports; simulate more or run fewer steps")
    out = {c: np.empty((n_aircraft, n_steps)) for c in COLS}
    for i in range(n_aircraft):
        g = groups[i % len(groups)]
        o = int(rng.integers(0, len(g) - n_steps + 1))
        for c in COLS:
            out[c][i] = g[c].to_numpy(float)[o:o + n_steps]
    out["t"] = out["t"] - out["t"][:, :1]  # each aircraft's clock starts at 0
    return out


def context_prior(model, rng: np.random.Generator):
    """The ``--context`` prior: destination log-weights x · c_s and goal log-weights x · c_g of one
    feature x, c ~ N(0, 1) drawn from ``rng`` (a log-linear tilt)."""
    from hier_intent.priors import FunctionPrior

    c_s, c_g = rng.standard_normal(model.n_states), rng.standard_normal(len(model.goal_states))
    return FunctionPrior(["x"], model.n_states, len(model.goal_states), states=lambda X: X[:, :1] * c_s,
                         goals=lambda X: X[:, :1] * c_g)


def run(model, X, n_aircraft: int, warmup: int, steps: int, batched: bool = True, p_min: float = 0.05,
        prior=None, context=None) -> dict:
    """Updates per second and stage seconds of one fleet run (``prior`` with ``context`` (N, F): the
    aircraft's context, given before the first update)."""
    ids = [f"ac{i:05d}" for i in range(n_aircraft)]
    trk = IntentTracker(model, p_min=p_min, capacity=n_aircraft, prior=prior)
    if prior is not None:
        trk.set_context(ids, context)
    cost = {"paths": 0, "complying": 0, "tested": 0, "added": 0, "searched": 0}

    def step(k, timed):
        nonlocal cost
        args = [X[c][:, k] for c in COLS]
        if batched:
            outs = [trk.update(ids, *args)]
        else:
            outs = [trk.update([ids[i]], *(a[i:i + 1] for a in args)) for i in range(n_aircraft)]
        if timed:
            for o in outs:
                comp = o.behavior.behavior == 1
                cost["complying"] += int(comp.sum())
                cost["paths"] += int(o.paths.n_paths.sum())
                cost["tested"] += int(o.paths.n_tested[comp].sum())
                cost["added"] += int(o.paths.n_added[comp].sum())
                cost["searched"] += int(comp.sum())

    for k in range(warmup):
        step(k, False)
    trk.timer = {}
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(warmup, warmup + steps):
        step(k, True)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    n = n_aircraft * steps
    stage = {s: trk.timer.get(s, 0.0) for s in STAGES}
    tot = sum(stage.values())
    return {"updates_per_s": n / wall, "us_per_update": 1e6 * wall / n, "wall_s": wall,
            "updates_per_cpu_s": n / max(cpu, 1e-9),
            "stage_share": {s: v / tot for s, v in stage.items()},
            "stage_us_per_update": {s: 1e6 * v / n for s, v in stage.items()},
            "complying_fraction": cost["complying"] / n,
            "paths_per_complying_update": cost["paths"] / max(cost["complying"], 1),
            "states_tested": cost["tested"] / max(cost["searched"], 1),
            "states_added": cost["added"] / max(cost["searched"], 1)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a run of a minute or two")
    size.add_argument("--smoke", action="store_true", help="the smallest run (seconds; tests)")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--model", default=None, help="navigation model file (default: the FAA-pattern model)")
    ap.add_argument("--seed", type=int, default=2014)
    ap.add_argument("--context", action="store_true",
                    help="also run the fleets of 100 and 1,000 with a log-linear context prior (key context)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    airport = load_airport("thesis")
    model = NavigationModel.load(args.model) if args.model else faa_pattern_model(airport)
    size = "smoke" if args.smoke else "quick" if args.quick else "full"
    sz = SIZES[size]
    n_flights, warmup, steps = sz["n_flights"], sz["warmup"], sz["steps"]
    t0 = time.perf_counter()
    ds = simulate_dataset(airport, n_flights // 2, n_flights // 2, rng)
    t_sim = time.perf_counter() - t0
    fleets = (1, 100, 1000)
    steps_of = {1: 4 * steps, 100: steps, 1000: steps}
    res, unb = {}, {}
    with threadpool_limits(limits=1):
        for n in fleets:
            X = fleet_arrays(ds.reports, n, warmup + steps_of[n], rng)
            res[n] = run(model, X, n, warmup, steps_of[n])
        for n in sz["unbatched"]:
            u_steps = 10 if n == 1000 else max(1, steps // 2)
            X = fleet_arrays(ds.reports, n, warmup + u_steps, rng)
            # the unbatched warm-up runs batched (same state evolution), then the timed steps one by one
            trk_res = run_unbatched_after_batched_warmup(model, X, n, warmup, u_steps)
            unb[n] = trk_res
        cost = []
        X = fleet_arrays(ds.reports, 100, warmup + steps, rng)
        for p in (0.01, 0.05, 0.2):
            r = run(model, X, 100, warmup, steps, p_min=p)
            cost.append({"p_min": p, "states_tested": r["states_tested"], "states_added": r["states_added"],
                         "paths_per_complying_update": r["paths_per_complying_update"]})
    out = {
        "updates_per_s": {str(n): res[n]["updates_per_s"] for n in fleets},
        "stage_share": res[1000]["stage_share"],
        "stage_share_by_fleet": {str(n): res[n]["stage_share"] for n in fleets},
        "stage_us_per_update": {str(n): res[n]["stage_us_per_update"] for n in fleets},
        "us_per_update": {str(n): res[n]["us_per_update"] for n in fleets},
        "unbatched_updates_per_s": {str(n): unb[n]["updates_per_s"] for n in unb},
        "batched_vs_unbatched": {str(n): res[n]["updates_per_s"] / unb[n]["updates_per_s"] for n in unb},
        "complying_fraction": {str(n): res[n]["complying_fraction"] for n in fleets},
        "paths_per_complying_update": {str(n): res[n]["paths_per_complying_update"] for n in fleets},
        "search_cost": cost,
        "config": {"model": args.model or "faa-pattern (thesis airport, both runway ends)",
                   "n_states": model.n_states, "p_min": 0.05, "t_max_s": 300.0, "lookahead_s": "10:300:10",
                   "warmup_reports": warmup, "timed_reports": steps_of, "simulated_flights": n_flights,
                   "simulation_s": t_sim, "quick": bool(args.quick), "size": size, "threads": 1, "seed": args.seed},
    }
    if args.context:
        with threadpool_limits(limits=1):
            out["context"] = context_comparison(model, ds.reports, warmup, steps, rng)
    print_table(out)
    if args.json:
        write_json(args.json, out)
        print(f"→ {args.json}")
    return out


def context_comparison(model, reports, warmup: int, steps: int, rng: np.random.Generator) -> dict:
    """``--context``: the same fleets without and with :func:`context_prior`, in one run."""
    prior = context_prior(model, rng)
    res = {"updates_per_s_no_context": {}, "updates_per_s_context": {}, "context_vs_no_context": {}}
    for n in (100, 1000):
        X = fleet_arrays(reports, n, warmup + steps, rng)
        x = rng.standard_normal((n, 1))
        a = b = 0.0
        for _ in range(3):  # alternated, best of three each, CPU time: robust to other jobs on a shared machine
            a = max(a, run(model, X, n, warmup, steps)["updates_per_cpu_s"])
            b = max(b, run(model, X, n, warmup, steps, prior=prior, context=x)["updates_per_cpu_s"])
        res["updates_per_s_no_context"][str(n)] = a
        res["updates_per_s_context"][str(n)] = b
        res["context_vs_no_context"][str(n)] = b / a
    res["prior"] = "log-linear: destination log-weights x·c_s, goal log-weights x·c_g, x ~ N(0, 1) per aircraft"
    return res


def print_table(out: dict) -> None:
    """Updates per second and stage shares by fleet size; batched vs unbatched; the search cost."""
    cfg = out["config"]
    print(f"intent chain throughput (model: {cfg['model']}, {cfg['n_states']} states, p_min 0.05, "
          f"30 look-aheads to 300 s, 1 thread)")
    print(f"{'aircraft':>9} {'updates/s':>12} {'µs/update':>10} {'complying':>10} {'paths':>6}  "
          + " ".join(f"{s[:10]:>10}" for s in STAGES))
    for n in out["updates_per_s"]:
        share = out["stage_share_by_fleet"][n]
        print(f"{n:>9} {out['updates_per_s'][n]:>12,.0f} {out['us_per_update'][n]:>10.1f} "
              f"{out['complying_fraction'][n]:>10.2f} {out['paths_per_complying_update'][n]:>6.2f}  "
              + " ".join(f"{100 * share[s]:>9.1f}%" for s in STAGES))
    for n, r in out["unbatched_updates_per_s"].items():
        print(f"unbatched {n:>5} aircraft: {r:>10,.0f} updates/s → batched is "
              f"{out['batched_vs_unbatched'][n]:.0f}× faster")
    print("search cost per complying update: " + ", ".join(
        f"p_min {c['p_min']:g}: {c['states_tested']:.1f} tested / {c['states_added']:.1f} added"
        for c in out["search_cost"]))
    if "context" in out:
        c = out["context"]
        for n, r in c["context_vs_no_context"].items():
            print(f"context prior, {n:>5} aircraft: {c['updates_per_s_context'][n]:>10,.0f} updates/CPU-s vs "
                  f"{c['updates_per_s_no_context'][n]:,.0f} without ({r:.2f}×)")


def run_unbatched_after_batched_warmup(model, X, n_aircraft: int, warmup: int, steps: int) -> dict:
    """Per-aircraft calls (one aircraft per update) for the timed steps, after a batched warm-up."""
    ids = [f"ac{i:05d}" for i in range(n_aircraft)]
    trk = IntentTracker(model, capacity=n_aircraft)
    for k in range(warmup):
        trk.update(ids, *(X[c][:, k] for c in COLS))
    t0 = time.perf_counter()
    for k in range(warmup, warmup + steps):
        cols = [X[c][:, k] for c in COLS]
        for i in range(n_aircraft):
            trk.update([ids[i]], *(c[i:i + 1] for c in cols))
    wall = time.perf_counter() - t0
    return {"updates_per_s": n_aircraft * steps / wall}


if __name__ == "__main__":
    main()
