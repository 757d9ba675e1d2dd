"""Cost and accuracy of learning a context prior (MAP vs SVI) next to learning the navigation model.

    python benchmarks/context_prior_fit.py [--quick | --smoke] [--json PATH] [--seed S]

1. **Cost on the same flights.** Simulates N complying flights (thesis traffic), learns the
   navigation model (``NavigationModelLearner``, extraction included: the cost of learning
   without context), takes its training transitions with F = 4 per-flight context features
   (``transition_examples``) and fits the log-linear prior by MAP and by SVI
   (``LogLinearPriorLearner``) with every feature entering (``select_alpha=None``: the cost
   when all are fitted; these features carry no information, and with the default selection
   none enters, ``n_selected_no_dependence``). Reports the seconds of each and the ratio
   (learning with context) / (learning without) = (t_nav + t_prior) / t_nav.
2. **Recovery at 20k transitions × 4 features.** Transitions drawn from the learned P tilted by
   a known W (entries N(0, 0.5²)), sources drawn from the training transitions' sources,
   contexts N(0, 1). Fits by MAP and SVI: seconds, RMS error of W on the states with at least
   200 arrivals (W is identified up to a constant per feature over the states: both centred
   there), mean total variation between the true and the fitted P_x rows on held-out
   contexts, and the held-out log-likelihood gain per transition over the context-free P.

Sizes (:data:`SIZES`): full, ``--quick``, ``--smoke`` (seconds, for tests/test_benchmark_scripts.py;
the figures mean little). The two fits run on one torch thread; the machine may be shared, so
compare the ratios measured in one run. Prints a table; ``--json`` writes every figure.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from hier_intent.airports import load_airport
from hier_intent.jsonio import dumps, write_json
from hier_intent.priors import LogLinearPrior, tilt_rows, transition_log_likelihood
from hier_intent.simulator.core import simulate_dataset
from hier_intent.learning.context_prior import LogLinearPriorLearner
from hier_intent.learning.navigation_learner import NavigationModelLearner

#: Flights simulated, synthetic transitions, SVI steps and the learner's preset per size.
SIZES = {"full": {"flights": 600, "transitions": 20000, "svi_steps": 1000, "preset": "recommended"},
         "quick": {"flights": 150, "transitions": 20000, "svi_steps": 500, "preset": "recommended"},
         "smoke": {"flights": 6, "transitions": 600, "svi_steps": 20, "preset": "thesis"}}
N_FEATURES = 4


def warm_up() -> None:
    """One tiny fit of each method, untimed (torch's first-call set-up is not the fit's cost); every
    feature enters (``select_alpha=None``), else the score test keeps Pyro from running at all."""
    P = np.full((2, 2), 0.5)
    x = np.array([[0.0], [1.0], [2.0]])
    for method in ("map", "svi"):
        LogLinearPriorLearner(method=method, svi_steps=2, n_samples=2, select_alpha=None).fit(
            x, [0, 1, 0], [1, 1, 0], P)


def fit_both(X, src, dst, P, svi_steps: int, seed: int, select_alpha=0.01) -> dict:
    """MAP and SVI fits: {"map": learner, "svi": learner, "map_s": s, "svi_s": s}."""
    warm_up()
    out = {}
    for method in ("map", "svi"):
        t0 = time.perf_counter()
        out[method] = LogLinearPriorLearner(method=method, svi_steps=svi_steps, rng=seed,
                                            select_alpha=select_alpha).fit(X, src, dst, P)
        out[f"{method}_s"] = time.perf_counter() - t0
    return out


def same_flights(size: dict, seed: int) -> tuple[dict, NavigationModelLearner]:
    """Part 1: learning cost without and with a 4-feature context on the same flights."""
    ap = load_airport("thesis")
    reports = simulate_dataset(ap, size["flights"], 0, np.random.default_rng(seed)).reports
    t0 = time.perf_counter()
    learner = NavigationModelLearner(ap, rng=seed, n_jobs=1, preset=size["preset"]).fit(reports)
    t_nav = time.perf_counter() - t0
    flights = sorted(set(reports["flight_id"].astype(str)))
    Xf = np.random.default_rng(seed + 1).normal(size=(len(flights), N_FEATURES))
    t0 = time.perf_counter()
    src, dst, X = learner.transition_examples(Xf, flight_ids=flights)
    t_ex = time.perf_counter() - t0
    fits = fit_both(X, src, dst, learner.model_.transitions, size["svi_steps"], seed, select_alpha=None)
    default = LogLinearPriorLearner().fit(X, src, dst, learner.model_.transitions)
    res = {"preset": size["preset"], "n_flights": len(flights), "n_transitions": int(len(src)),
           "n_states": int(learner.model_.n_states),
           "navigation_fit_s": t_nav, "examples_s": t_ex, "map_fit_s": fits["map_s"], "svi_fit_s": fits["svi_s"],
           "ratio_with_over_without": {"map": (t_nav + t_ex + fits["map_s"]) / t_nav,
                                       "svi": (t_nav + t_ex + fits["svi_s"]) / t_nav},
           "max_abs_w_no_dependence": {m: float(np.abs(fits[m].W_).max()) for m in ("map", "svi")},
           "n_selected_no_dependence": int(default.selected_.sum())}
    return res, learner


def recovery(learner: NavigationModelLearner, size: dict, seed: int) -> dict:
    """Part 2: fit time and recovery error on synthetic transitions from a known W."""
    rng = np.random.default_rng(seed + 2)
    P = learner.model_.transitions.toarray()
    S = P.shape[0]
    src_pool = np.concatenate([s[:-1] for s in learner.sequences_])
    W = rng.normal(0.0, 0.5, (S, N_FEATURES))
    truth = LogLinearPrior([f"x{k}" for k in range(N_FEATURES)], S, W=W)
    M = int(size["transitions"])
    n_test = max(M // 4, 100)
    X = rng.normal(size=(M + n_test, N_FEATURES))
    src = rng.choice(src_pool, M + n_test)
    Px = tilt_rows(P, src, truth.state_log_weights(X))
    dst = (Px.cumsum(axis=1) > rng.random(len(src))[:, None]).argmax(axis=1)
    tr, te = slice(0, M), slice(M, None)
    fits = fit_both(X[tr], src[tr], dst[tr], P, size["svi_steps"], seed)
    seen = np.bincount(dst[tr], minlength=S) >= 200
    ll0 = transition_log_likelihood(P, src[te], dst[te], np.zeros((n_test, S))).mean()
    out = {"n_transitions": M, "n_features": N_FEATURES, "n_states": S, "n_states_with_200_arrivals": int(seen.sum())}
    for m in ("map", "svi"):
        est = fits[m].prior_
        d = (fits[m].W_ - W)[seen]
        d = d - d.mean(axis=0) if seen.any() else d
        tv = 0.5 * np.abs(tilt_rows(P, src[te], est.state_log_weights(X[te])) - Px[te]).sum(axis=1).mean()
        ll = transition_log_likelihood(P, src[te], dst[te], est.state_log_weights(X[te])).mean()
        out[m] = {"fit_s": fits[f"{m}_s"], "w_rms_error": float(np.sqrt((d ** 2).mean())) if seen.any() else 0.0,
                  "mean_tv_to_truth": float(tv), "held_out_loglik_gain_per_transition": float(ll - ll0)}
    out["svi_over_map_time"] = fits["svi_s"] / fits["map_s"]
    return out


def print_table(out: dict) -> None:
    a, b = out["same_flights"], out["recovery"]
    print(f"same flights: {a['n_flights']} flights, {a['n_transitions']} transitions, S = {a['n_states']}, "
          f"F = {N_FEATURES}")
    print(f"{'':28}{'seconds':>10}{'with/without':>14}")
    print(f"{'navigation model':28}{a['navigation_fit_s']:>10.2f}{1.0:>14.2f}")
    for m in ("map", "svi"):
        print(f"{'+ context prior, ' + m:28}{a[f'{m}_fit_s']:>10.2f}{a['ratio_with_over_without'][m]:>14.2f}")
    print(f"\nrecovery: {b['n_transitions']} transitions × {b['n_features']} features, S = {b['n_states']}")
    print(f"{'':8}{'seconds':>10}{'W RMS err':>12}{'mean TV':>10}{'Δ loglik/tr':>13}")
    for m in ("map", "svi"):
        r = b[m]
        print(f"{m:8}{r['fit_s']:>10.2f}{r['w_rms_error']:>12.4f}{r['mean_tv_to_truth']:>10.4f}"
              f"{r['held_out_loglik_gain_per_transition']:>13.4f}")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="fewer flights and SVI steps")
    size.add_argument("--smoke", action="store_true", help="the smallest run (seconds; tests)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    name = "smoke" if args.smoke else "quick" if args.quick else "full"
    sz = SIZES[name]
    part1, learner = same_flights(sz, args.seed)
    out = {"python": platform.python_version(), "size": name, "seed": args.seed, "same_flights": part1,
           "recovery": recovery(learner, sz, args.seed)}
    print_table(out)
    if args.json:
        write_json(args.json, out)
        print(f"wrote {args.json}")
    else:
        print(dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
