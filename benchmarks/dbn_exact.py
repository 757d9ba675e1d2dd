"""Exact DBN inference: agreement of the engines, cost per update, behaviour posteriors (issue 9).

    python benchmarks/dbn_exact.py --model MODEL.json --data SIM_DIR [--json PATH] [--seed S] [--figure PNG]

MODEL is a navigation model file (``hier-intent learn``); SIM_DIR a simulated data set
(``hier-intent simulate``, flights ``ops-*`` complying and ``rnd-*`` random). Measures, with
``DBNParameters.from_navigation_model(model)`` (stickiness 0.99, p_C = 0.5):

1. max |exact − Pyro enumeration| and |exact − brute force| over every marginal on two tiny
   models (S = 4, T = 5), and |exact − enumeration| on up to 8 flights of SIM_DIR (≤ 12 events each);
2. cost per update of the exact engine on 50-event sequences sampled from the discrete layers:
   one flight (emission likelihoods + forward pass) and 200 flights batched;
3. p(complying) per MCP event on SIM_DIR (operations vs random) and on flights sampled from the
   DBN itself (``sample_flights``, complying with ``min_events=6`` vs non-complying).
"""

from __future__ import annotations

import argparse
import json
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
from hier_intent.io import read_dataset  # noqa: E402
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


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--json", default=None)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--n-sampled", type=int, default=40)
    ap.add_argument("--figure", default=None,
                    help="also write the sampled-flights figure (docs/figures/dbn_samples.png: 6 complying "
                         "flights, seed 11, and 2 non-complying ones, seed 12)")
    args = ap.parse_args(argv)
    from test_dbn_exact import tiny_params, two_goal_params

    out: dict = {"python": platform.python_version()}
    # 1. agreement
    d_enum = d_bf = 0.0
    for make in (tiny_params, two_goal_params):
        p = make()
        ev = sample_events(p, 4, 5, np.random.default_rng(args.seed))
        for i in range(4):
            y = (ev["pos"][i], ev["cov"][i], ev["kind"][i])
            a = exact_posterior(p, *y)
            d_enum = max(d_enum, _maxdiff(a, enumerate_posterior(p, *y)))
            d_bf = max(d_bf, _maxdiff(a, brute_force_posterior(p, *y)))
    out["tiny_max_abs_exact_vs_enumeration"] = d_enum
    out["tiny_max_abs_exact_vs_brute_force"] = d_bf
    model = NavigationModel.load(args.model)
    params = DBNParameters.from_navigation_model(model)
    out["n_states"] = params.n_states
    reports, _, _ = read_dataset(args.data)
    mcps = extract_mcps(reports, params.airport, n_jobs=1)
    post = posteriors_for_tracks(params, reports, mcps=mcps)
    f = mcps.frame[~mcps.frame["at_start"].to_numpy(bool)]
    d, n_ev, t0 = 0.0, 0, time.perf_counter()
    for fid in [k for k, v in post.items() if len(v)][:8]:
        pos, cov, kind, t = (a[:12] for a in mcp_arrays(f[f["flight_id"] == fid]))
        d = max(d, _maxdiff(exact_posterior(params, pos, cov, kind, t), enumerate_posterior(params, pos, cov, kind, t)))
        n_ev += len(pos)
    out["model_max_abs_exact_vs_enumeration"] = d
    out["model_enumeration_events"] = n_ev
    out["model_enumeration_s_per_event"] = (time.perf_counter() - t0) / max(n_ev, 1)
    # 2. cost per update
    T, N = 50, 200
    ev = sample_events(params, N, T, np.random.default_rng(args.seed + 1))
    ll = np.stack([product_log_likelihood(params, ev["pos"][i], ev["cov"][i], ev["kind"][i]) for i in range(N)])
    out["exact_one_flight_us_per_event"] = 1e6 * _per_call(
        lambda: exact_posterior(params, ev["pos"][0], ev["cov"][0], ev["kind"][0]), 50) / T
    out["emission_one_flight_us_per_event"] = 1e6 * _per_call(
        lambda: product_log_likelihood(params, ev["pos"][0], ev["cov"][0], ev["kind"][0]), 50) / T
    out["forward_one_flight_us_per_event"] = 1e6 * _per_call(lambda: exact_posterior_batch(params, ll[:1]), 50) / T
    out[f"forward_{N}_flights_us_per_event_per_flight"] = 1e6 * _per_call(
        lambda: exact_posterior_batch(params, ll), 5) / (T * N)
    # 3. behaviour posteriors
    out["simulated_operations"] = _summary(post, "ops")
    out["simulated_random"] = _summary(post, "rnd")
    rc, _ = sample_flights(params, args.n_sampled, np.random.default_rng(args.seed), behavior="complying",
                           options=FullModelOptions(min_events=6), id_prefix="c")
    rn, _ = sample_flights(params, args.n_sampled, np.random.default_rng(args.seed + 1),
                           behavior="non-complying", id_prefix="n")
    ps = posteriors_for_tracks(params, pd.concat([rc, rn], ignore_index=True))
    out["sampled_complying"] = _summary(ps, "c")
    out["sampled_noncomplying"] = _summary(ps, "n")
    if args.figure:
        from hier_intent.plotting import plot_dbn_samples

        fc, tc = sample_flights(params, 6, np.random.default_rng(11), options=FullModelOptions(min_events=6),
                                behavior="complying", id_prefix="c")
        fn, tn = sample_flights(params, 2, np.random.default_rng(12), behavior="non-complying", id_prefix="n")
        plot_dbn_samples(params, pd.concat([fc, fn], ignore_index=True), pd.concat([tc, tn], ignore_index=True),
                         args.figure, title=f"{params.airport} airport: 6 complying + 2 non-complying flights "
                                            f"sampled from the DBN (learned model, {params.n_states} states)")
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return out


if __name__ == "__main__":
    main()
