"""Exact DBN inference: agreement of the engines, cost per update, behaviour posteriors (issue 9).

    python benchmarks/dbn_exact.py [--quick | --smoke] [--model MODEL.json] [--data SIM_DIR] [--json PATH]
                                   [--seed S] [--figure PNG]

MODEL is a navigation model file (``hier-intent learn``; default: the FAA-pattern model of the thesis
airport); SIM_DIR a simulated data set (``hier-intent simulate``, flights ``ops-*`` complying and
``rnd-*`` random; default: :data:`SIZES` ``simulated`` flights of each kind simulated here, seed
``--seed``). Measures, with ``DBNParameters.from_navigation_model(model)`` (stickiness 0.99, p_C = 0.5):

1. max |exact − Pyro enumeration| and |exact − brute force| over every marginal on two tiny
   models (S = 4, T = 5), and |exact − enumeration| on up to 8 flights of SIM_DIR (≤ 12 events each);
2. cost per update of the exact engine on 50-event sequences sampled from the discrete layers:
   one flight (emission likelihoods + forward pass) and 200 flights batched;
3. p(complying) per MCP event on SIM_DIR (operations vs random) and on flights sampled from the
   DBN itself (``sample_flights``, complying with ``min_events=6`` vs non-complying).

Sizes (:data:`SIZES`): the default full run, ``--quick``, ``--smoke`` (seconds, for
tests/test_benchmark_scripts.py: every part runs, the figures mean little). Prints a table;
``--json`` writes every figure (strict JSON).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hier_intent.dbn import (  # noqa: E402
    DBNParameters,
    FullModelOptions,
    product_log_likelihood,
    sample_events,
    sample_flights,
)
from hier_intent.airports import load_airport  # noqa: E402
from hier_intent.faa_pattern import faa_pattern_model  # noqa: E402
from hier_intent.io import read_dataset  # noqa: E402
from hier_intent.jsonio import dumps, write_json  # noqa: E402
from hier_intent.navigation import NavigationModel  # noqa: E402
from hier_intent.inference.dbn_exact import (  # noqa: E402
    brute_force_posterior,
    enumerate_posterior,
    exact_posterior,
    exact_posterior_batch,
    mcp_arrays,
    posteriors_for_tracks,
)
from hier_intent.inference.extraction import extract_mcps  # noqa: E402

_MARGINALS = ("behavior", "previous", "next", "goal")

#: Per size: sequences per tiny model, data flights (and events per flight) compared with Pyro's
#: enumeration, flights of each kind simulated when no ``--data`` is given, flights sampled from the
#: DBN of each behaviour, events per cost sequence T, batched flights N, and timing calls.
SIZES = {"full": {"tiny_sequences": 4, "enum_flights": 8, "enum_events": 12, "simulated": 20, "n_sampled": 40,
                  "T": 50, "N": 200, "calls": 50, "batch_calls": 5},
         "quick": {"tiny_sequences": 4, "enum_flights": 8, "enum_events": 12, "simulated": 8, "n_sampled": 20,
                   "T": 50, "N": 200, "calls": 20, "batch_calls": 3},
         "smoke": {"tiny_sequences": 1, "enum_flights": 2, "enum_events": 5, "simulated": 1, "n_sampled": 2,
                   "T": 20, "N": 10, "calls": 3, "batch_calls": 1}}


def _maxdiff(a, b) -> float:
    return max(float(np.abs(getattr(a, n) - getattr(b, n)).max()) for n in _MARGINALS)


def _summary(post, prefix) -> dict:
    pc = [p.p_complying for f, p in post.items() if f.startswith(prefix) and len(p)]
    if not pc:
        return {"flights": 0}
    allp = np.concatenate(pc)
    return {"flights": len(pc), "events": int(allp.size), "mean_p_complying": float(allp.mean()),
            "mean_final_p_complying": float(np.mean([x[-1] for x in pc])),
            "frac_events_p_complying_gt_half": float((allp > 0.5).mean())}


def _per_call(fn, n) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def engine_agreement(seed: int, n_seq: int = 4) -> dict:
    """Part 1 on the two tiny models of tests/test_dbn_exact.py (``n_seq`` sequences of 5 events each):
    max |exact − enumeration| and |exact − brute force|."""
    from test_dbn_exact import tiny_params, two_goal_params

    d_enum = d_bf = 0.0
    for make in (tiny_params, two_goal_params):
        p = make()
        ev = sample_events(p, 4, 5, np.random.default_rng(seed))
        for i in range(n_seq):
            y = (ev["pos"][i], ev["cov"][i], ev["kind"][i])
            a = exact_posterior(p, *y)
            d_enum = max(d_enum, _maxdiff(a, enumerate_posterior(p, *y)))
            d_bf = max(d_bf, _maxdiff(a, brute_force_posterior(p, *y)))
    return {"tiny_max_abs_exact_vs_enumeration": d_enum, "tiny_max_abs_exact_vs_brute_force": d_bf}


def model_agreement(params: DBNParameters, reports: pd.DataFrame, n_flights: int = 8,
                    n_events: int = 12) -> tuple[dict, dict]:
    """Part 1 on the data set's flights (≤ ``n_flights``, ≤ ``n_events`` each); also every flight's posterior."""
    mcps = extract_mcps(reports, params.airport, n_jobs=1)
    post = posteriors_for_tracks(params, reports, mcps=mcps)
    f = mcps.frame[~mcps.frame["at_start"].to_numpy(bool)]
    d, n_ev, t0 = 0.0, 0, time.perf_counter()
    for fid in [k for k, v in post.items() if len(v)][:n_flights]:
        pos, cov, kind, t = (a[:n_events] for a in mcp_arrays(f[f["flight_id"] == fid]))
        d = max(d, _maxdiff(exact_posterior(params, pos, cov, kind, t), enumerate_posterior(params, pos, cov, kind, t)))
        n_ev += len(pos)
    return {"model_max_abs_exact_vs_enumeration": d, "model_enumeration_events": n_ev,
            "model_enumeration_s_per_event": (time.perf_counter() - t0) / max(n_ev, 1)}, post


def update_cost(params: DBNParameters, seed: int, sz: dict) -> dict:
    """Part 2: µs per event of the exact engine, one flight and ``N`` flights batched."""
    T, N = sz["T"], sz["N"]
    ev = sample_events(params, N, T, np.random.default_rng(seed + 1))
    ll = np.stack([product_log_likelihood(params, ev["pos"][i], ev["cov"][i], ev["kind"][i]) for i in range(N)])
    y0 = (ev["pos"][0], ev["cov"][0], ev["kind"][0])
    return {
        "exact_one_flight_us_per_event": 1e6 * _per_call(lambda: exact_posterior(params, *y0), sz["calls"]) / T,
        "emission_one_flight_us_per_event": 1e6 * _per_call(lambda: product_log_likelihood(params, *y0),
                                                            sz["calls"]) / T,
        "forward_one_flight_us_per_event": 1e6 * _per_call(lambda: exact_posterior_batch(params, ll[:1]),
                                                           sz["calls"]) / T,
        f"forward_{N}_flights_us_per_event_per_flight": 1e6 * _per_call(lambda: exact_posterior_batch(params, ll),
                                                                         sz["batch_calls"]) / (T * N),
        "cost_events_per_sequence": T, "cost_batched_flights": N}


def sampled_posteriors(params: DBNParameters, seed: int, n_sampled: int) -> dict:
    """Part 3 on flights sampled from the DBN itself (complying with ≥ 6 events vs non-complying)."""
    rc, _ = sample_flights(params, n_sampled, np.random.default_rng(seed), behavior="complying",
                           options=FullModelOptions(min_events=6), id_prefix="c")
    rn, _ = sample_flights(params, n_sampled, np.random.default_rng(seed + 1),
                           behavior="non-complying", id_prefix="n")
    ps = posteriors_for_tracks(params, pd.concat([rc, rn], ignore_index=True))
    return {"sampled_complying": _summary(ps, "c"), "sampled_noncomplying": _summary(ps, "n")}


def write_figure(params: DBNParameters, path: str) -> None:
    """docs/figures/dbn_samples.png: 6 complying flights (seed 11) and 2 non-complying ones (seed 12)."""
    from hier_intent.plotting import plot_dbn_samples

    fc, tc = sample_flights(params, 6, np.random.default_rng(11), options=FullModelOptions(min_events=6),
                            behavior="complying", id_prefix="c")
    fn, tn = sample_flights(params, 2, np.random.default_rng(12), behavior="non-complying", id_prefix="n")
    plot_dbn_samples(params, pd.concat([fc, fn], ignore_index=True), pd.concat([tc, tn], ignore_index=True),
                     path, title=f"{params.airport} airport: 6 complying + 2 non-complying flights "
                                 f"sampled from the DBN (learned model, {params.n_states} states)")


def print_table(out: dict) -> None:
    """Agreement, cost and the behaviour posteriors, one line each."""
    print(f"exact DBN inference ({out['size']} run, model {out['model']}, {out['n_states']} states)")
    print(f"agreement, max |Δ marginal|: tiny models vs enumeration {out['tiny_max_abs_exact_vs_enumeration']:.1e}, "
          f"vs brute force {out['tiny_max_abs_exact_vs_brute_force']:.1e}; data flights vs enumeration "
          f"{out['model_max_abs_exact_vs_enumeration']:.1e} ({out['model_enumeration_events']} events)")
    n = out["cost_batched_flights"]
    print(f"cost per event: exact one flight {out['exact_one_flight_us_per_event']:.1f} µs (emissions "
          f"{out['emission_one_flight_us_per_event']:.1f}, forward {out['forward_one_flight_us_per_event']:.1f}); "
          f"forward batched over {n} flights "
          f"{out[f'forward_{n}_flights_us_per_event_per_flight']:.2f} µs per flight")
    print(f"{'p(complying) per event':28s}{'flights':>8s}{'events':>8s}{'mean':>8s}{'final':>8s}{'> 0.5':>8s}")
    for k in ("simulated_operations", "simulated_random", "sampled_complying", "sampled_noncomplying"):
        v = out[k]
        if v["flights"]:
            print(f"{k:28s}{v['flights']:>8d}{v['events']:>8d}{v['mean_p_complying']:>8.3f}"
                  f"{v['mean_final_p_complying']:>8.3f}{v['frac_events_p_complying_gt_half']:>8.3f}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="fewer flights and timing calls")
    size.add_argument("--smoke", action="store_true", help="the smallest run (seconds; tests)")
    ap.add_argument("--model", default=None, help="navigation model file (default: the FAA-pattern model)")
    ap.add_argument("--data", default=None, help="simulated data set (default: simulated here)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--n-sampled", type=int, default=None, help="flights sampled from the DBN per behaviour")
    ap.add_argument("--figure", default=None,
                    help="also write the sampled-flights figure (docs/figures/dbn_samples.png: 6 complying "
                         "flights, seed 11, and 2 non-complying ones, seed 12)")
    args = ap.parse_args(argv)
    size = "smoke" if args.smoke else "quick" if args.quick else "full"
    sz = SIZES[size]
    model = NavigationModel.load(args.model) if args.model else faa_pattern_model(load_airport("thesis"))
    params = DBNParameters.from_navigation_model(model)
    if args.data:
        reports, _, _ = read_dataset(args.data)
    else:
        from hier_intent.simulator.core import simulate_dataset

        airport = load_airport(params.airport)
        reports = simulate_dataset(airport, sz["simulated"], sz["simulated"], np.random.default_rng(args.seed)).reports
    out: dict = {"python": platform.python_version(), "size": size, "model": args.model or "faa-pattern (thesis)",
                 "data": args.data or f"simulated here ({sz['simulated']} + {sz['simulated']} flights)",
                 "n_states": params.n_states, **engine_agreement(args.seed, sz["tiny_sequences"])}
    agree, post = model_agreement(params, reports, sz["enum_flights"], sz["enum_events"])
    out.update(agree)
    out.update(update_cost(params, args.seed, sz))
    out["simulated_operations"] = _summary(post, "ops")
    out["simulated_random"] = _summary(post, "rnd")
    out.update(sampled_posteriors(params, args.seed, args.n_sampled or sz["n_sampled"]))
    if args.figure:
        write_figure(params, args.figure)
    print_table(out)
    if args.json:
        write_json(args.json, out)
        print(f"wrote {args.json}")
    else:
        print(dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
