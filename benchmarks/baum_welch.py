"""Baum–Welch benchmark: ours vs hmmlearn vs Pyro MAP on the same synthetic data (issue 4).

    python benchmarks/baum_welch.py [--quick | --smoke] [--json PATH] [--seed S]

Data: a 25-state sparse HMM (5 successors per state, the thesis's model size and branching
factor ≈ 5), labels = states observed with 15% confusion to two other labels, 3,000 sequences
of lengths 8–15 (``--quick``: 600 sequences, fewer Pyro steps; ``--smoke``: 150 sequences,
15 Pyro loss evaluations, one timing repeat — seconds, for tests/test_benchmark_scripts.py: every
code path runs, the times and the Pyro figures mean little).

1. Ours (``hier_intent.learning.baum_welch.BaumWelchHMM``) and hmmlearn's ``CategoricalHMM``
   (``implementation="scaling"``), the same start (uniform π0, fully connected uniform Π,
   0.9-diagonal Φ), exactly 25 EM iterations each: wall time (best of ``--repeats``) and the
   log-likelihood histories (hmmlearn's ``monitor_.history`` holds log p(Y | λ_k), k = 0..24,
   as ours ``loglik_history_[:25]``).
2. Ours run to convergence, then pruned and re-estimated (the thesis procedure, §4.4):
   iterations, log-likelihood full vs pruned, branching factor.
3. Pyro MAP (``hier_intent.learning.pyro_hmm.PyroMAPHMM``, scaled-forward likelihood, ``AutoDelta``
   guide, L-BFGS, float32) from the same start, the thesis procedure too (full → prune π < 1e-6
   → re-fit by Pyro on the sparse structure): its exact log-likelihoods against our converged
   EM's, full and pruned. Also Pyro MAP re-fitting EM's own pruned structure from EM's full
   estimate (the same sparse problem EM's pruned phase solves).

Writes JSON with ``speedup_vs_hmmlearn`` (hmmlearn time / ours), ``max_rel_loglik_diff_vs_hmmlearn``
(max over the 25 iterations of |ours − hmmlearn| / |hmmlearn|) and ``pyro_map_rel_loglik_diff``
(|Pyro − EM| / |EM|, fully connected phase), ``pyro_map_rel_loglik_diff_pruned`` (Pyro's
pruned phase vs EM's) and ``pyro_map_rel_loglik_diff_em_structure`` (Pyro on EM's pruned
structure vs EM's pruned phase), plus the details. The table puts ours and hmmlearn side by side;
the speed-up is a measurement of this machine at this moment (tests/test_baum_welch.py asserts
only that the numbers equal hmmlearn's, never a time).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time

import numpy as np

from hier_intent.inference.hmm import sample_sequences
from hier_intent.jsonio import write_json
from hier_intent.learning.baum_welch import BaumWelchHMM, initial_parameters, prune_transitions
from hier_intent.learning.pyro_hmm import PyroMAPHMM

N_STATES = 25
BRANCHING = 5
N_ITER = 25

#: (sequences, Pyro L-BFGS loss evaluations, timing repeats) of each size.
SIZES = {"full": (3000, 150, 3), "quick": (600, 100, 2), "smoke": (150, 15, 1)}


def make_model(rng):
    """The generating 25-state sparse HMM."""
    S = N_STATES
    P = np.zeros((S, S))
    B = np.zeros((S, S))
    for i in range(S):
        P[i, rng.choice(S, size=BRANCHING, replace=False)] = rng.dirichlet(np.full(BRANCHING, 1.5))
        others = rng.choice(np.delete(np.arange(S), i), size=2, replace=False)
        B[i, i] = 0.85
        B[i, others] = 0.075
    return rng.dirichlet(np.ones(S)), P, B


def start_parameters():
    """Our fits' default start (π0, Π, Φ) — uniform, uniform, 0.9 diagonal — given to hmmlearn and Pyro too."""
    pi0, P, B, _ = initial_parameters(N_STATES, None, None, None, None, N_STATES)
    return pi0, P, B


def run_ours(seqs, repeats):
    times, model = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        model = BaumWelchHMM(N_STATES, tol=None, max_iter=N_ITER, prune_threshold=None).fit(seqs)
        times.append(time.perf_counter() - t0)
    return min(times), model


def run_hmmlearn(seqs, repeats):
    from hmmlearn.hmm import CategoricalHMM

    X = np.concatenate(seqs)[:, None]
    lengths = np.array([len(s) for s in seqs])
    pi0, P, B = start_parameters()
    times, model = [], None
    for _ in range(repeats):
        model = CategoricalHMM(N_STATES, n_iter=N_ITER, tol=-np.inf, init_params="", params="ste",
                               implementation="scaling", n_features=N_STATES)
        model.startprob_, model.transmat_, model.emissionprob_ = pi0.copy(), P.copy(), B.copy()
        t0 = time.perf_counter()
        model.fit(X, lengths)
        times.append(time.perf_counter() - t0)
    return min(times), model


def vs_hmmlearn(seqs, repeats: int) -> dict:
    """Part 1: ours and hmmlearn, 25 EM iterations from the same start — times and log-likelihoods."""
    t_ours, ours = run_ours(seqs, repeats)
    try:
        t_ref, ref = run_hmmlearn(seqs, repeats)
    except ImportError:
        sys.exit("hmmlearn is not installed: pip install -e '.[bench]'")
    h_ours = ours.loglik_history_[:N_ITER]
    h_ref = np.array(ref.monitor_.history)
    rel = np.abs(h_ours - h_ref) / np.abs(h_ref)
    return {"speedup_vs_hmmlearn": t_ref / t_ours, "max_rel_loglik_diff_vs_hmmlearn": float(rel.max()),
            "time_s": {"ours": t_ours, "hmmlearn": t_ref},
            "loglik_history": {"ours": h_ours.tolist(), "hmmlearn": h_ref.tolist()}}


def thesis_procedure(seqs) -> tuple[dict, BaumWelchHMM]:
    """Part 2: EM to convergence fully connected, prune π < 1e-6, re-estimate (§4.4)."""
    t0 = time.perf_counter()
    thesis = BaumWelchHMM(N_STATES, tol=1e-5, max_iter=500, prune_threshold=1e-6).fit(seqs)
    return {"n_iter_full": thesis.n_iter_full_, "n_iter_pruned": thesis.n_iter_pruned_,
            "loglik_full": thesis.loglik_full_, "loglik_pruned": thesis.loglik_, "n_pruned": thesis.n_pruned_,
            "branching_factor": thesis.branching_factor_, "history": thesis.loglik_history_.tolist(),
            "time_s": time.perf_counter() - t0}, thesis


def pyro_map(seqs, pyro_steps: int, thesis: BaumWelchHMM) -> dict:
    """Part 3: Pyro MAP, the thesis procedure from the same start, and on EM's own pruned structure."""
    em_ll = thesis.loglik_full_
    pi0, P, B = start_parameters()
    t0 = time.perf_counter()
    pm = PyroMAPHMM(N_STATES, optimizer="lbfgs", n_steps=pyro_steps, dtype="float32", prune_threshold=1e-6,
                    init_startprob=pi0, init_transmat=P, init_emissionprob=B).fit(seqs)
    t_pyro = time.perf_counter() - t0
    # the same sparse problem as EM's pruned phase: EM's full estimate, pruned and renormalised
    full = BaumWelchHMM(N_STATES, tol=1e-5, max_iter=500, prune_threshold=None).fit(seqs)
    t0 = time.perf_counter()
    pe = PyroMAPHMM(N_STATES, optimizer="lbfgs", n_steps=pyro_steps, dtype="float32",
                    init_startprob=full.startprob_, init_transmat=prune_transitions(full.transmat_full_, 1e-6),
                    init_emissionprob=full.emissionprob_).fit(seqs)
    t_pyro_em = time.perf_counter() - t0
    return {
        "pyro_map_rel_loglik_diff": abs(pm.loglik_full_ - em_ll) / abs(em_ll),
        "pyro_map_rel_loglik_diff_pruned": abs(pm.loglik_ - thesis.loglik_) / abs(thesis.loglik_),
        "pyro_map_rel_loglik_diff_em_structure": abs(pe.loglik_ - thesis.loglik_) / abs(thesis.loglik_),
        "time_s": {"pyro_map": t_pyro, "pyro_map_em_structure": t_pyro_em},
        "pyro_map": {"loglik": pm.loglik_full_, "em_loglik": em_ll, "loglik_pruned": pm.loglik_,
                     "em_loglik_pruned": thesis.loglik_, "n_eval_full": pm.n_eval_full_,
                     "n_eval_pruned": pm.n_eval_pruned_, "n_pruned": pm.n_pruned_,
                     "branching_factor": pm.branching_factor_,
                     "loss_history": pm.loss_history_[:: max(1, pyro_steps // 50)].tolist()},
        "pyro_map_em_structure": {"loglik": pe.loglik_, "n_eval": len(pe.loss_history_), "nnz": int(pe.transmat_.nnz),
                                  "zeros_kept": bool(np.all(pe.transmat_.toarray()[full.transmat_full_ < 1e-6] == 0))},
    }


def print_table(out: dict) -> None:
    """Ours and hmmlearn side by side (time, log-likelihood), then the thesis procedure and Pyro."""
    t, h, th = out["time_s"], out["loglik_history"], out["thesis_procedure"]
    pm, pe = out["pyro_map"], out["pyro_map_em_structure"]
    speedup = out["speedup_vs_hmmlearn"]
    rows = [
        ("ours (numpy, batched)", f"{t['ours']:.3f}", f"{h['ours'][-1]:.4f}", ""),
        ("hmmlearn CategoricalHMM", f"{t['hmmlearn']:.3f}", f"{h['hmmlearn'][-1]:.4f}", f"{speedup:.1f}x slower"),
        (f"Pyro MAP full (L-BFGS, {pm['n_eval_full']} evals)", "", f"{pm['loglik']:.4f}",
         f"rel. diff to converged EM {out['pyro_map_rel_loglik_diff']:.2e}"),
    ]
    print(f"\n{N_ITER} EM iterations, same start (wall time: best of {out['config']['repeats']})")
    print(f"{'method':32s} {'time [s]':>10s} {'log-lik':>16s}  note")
    for r in rows:
        print(f"{r[0]:32s} {r[1]:>10s} {r[2]:>16s}  {r[3]}")
    print(f"\nspeed-up vs hmmlearn: {speedup:.2f}x; max rel. log-lik diff over the history: "
          f"{out['max_rel_loglik_diff_vs_hmmlearn']:.2e}")
    print(f"thesis procedure: {th['n_iter_full']} + {th['n_iter_pruned']} iterations, "
          f"log-lik full {th['loglik_full']:.3f} → pruned {th['loglik_pruned']:.3f}, "
          f"{th['n_pruned']} transitions pruned, branching factor {th['branching_factor']:.2f} "
          f"(true {BRANCHING}), {t['thesis_procedure']:.2f} s")
    print(f"Pyro MAP log-lik {pm['loglik']:.3f} vs converged EM {pm['em_loglik']:.3f}: "
          f"rel. diff {out['pyro_map_rel_loglik_diff']:.2e}")
    print(f"Pyro thesis procedure: {pm['n_eval_full']} + {pm['n_eval_pruned']} loss evaluations, log-lik full "
          f"{pm['loglik']:.3f} → pruned {pm['loglik_pruned']:.3f} ({pm['n_pruned']} pruned, branching factor "
          f"{pm['branching_factor']:.2f}), {t['pyro_map']:.1f} s; pruned vs EM pruned {pm['em_loglik_pruned']:.3f}: "
          f"rel. diff {out['pyro_map_rel_loglik_diff_pruned']:.2e}")
    print(f"Pyro MAP on EM's pruned structure ({pe['nnz']} transitions): {pe['n_eval']} loss evaluations, "
          f"log-lik {pe['loglik']:.3f}, rel. diff to EM pruned {out['pyro_map_rel_loglik_diff_em_structure']:.2e}, "
          f"{t['pyro_map_em_structure']:.1f} s, zeros kept: {pe['zeros_kept']}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="600 sequences, fewer Pyro steps")
    size.add_argument("--smoke", action="store_true", help="150 sequences, 15 Pyro steps (seconds; tests)")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--seed", type=int, default=2014, help="data seed")
    ap.add_argument("--repeats", type=int, default=None, help="timing repeats (best kept)")
    args = ap.parse_args(argv)

    size = "smoke" if args.smoke else "quick" if args.quick else "full"
    n_seq, pyro_steps, repeats = SIZES[size]  # pyro_steps: L-BFGS loss evaluations
    repeats = args.repeats or repeats
    rng = np.random.default_rng(args.seed)
    pi0_true, P_true, B_true = make_model(rng)
    lengths = rng.integers(8, 16, size=n_seq)  # 8–15
    seqs, _ = sample_sequences(pi0_true, P_true, B_true, lengths, rng)
    n_obs = int(lengths.sum())
    print(f"data: {N_STATES} states, {n_seq} sequences, {n_obs} observations, seed {args.seed}")

    out = vs_hmmlearn(seqs, repeats)
    th, thesis = thesis_procedure(seqs)
    out["time_s"]["thesis_procedure"] = th.pop("time_s")
    out["thesis_procedure"] = th
    pyro = pyro_map(seqs, pyro_steps, thesis)
    out["time_s"].update(pyro.pop("time_s"))
    out.update(pyro)
    out["config"] = {"n_states": N_STATES, "n_sequences": n_seq, "n_observations": n_obs, "lengths": [8, 15],
                     "n_iter": N_ITER, "seed": args.seed, "quick": args.quick, "size": size, "repeats": repeats,
                     "pyro_steps": pyro_steps, "python": platform.python_version()}
    print_table(out)
    if args.json:
        write_json(args.json, out)
        print(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
