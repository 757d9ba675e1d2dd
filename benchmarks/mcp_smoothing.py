"""Benchmark: filtered vs GTSAM-smoothed mode change points (issue 8).

    python benchmarks/mcp_smoothing.py [--quick | --smoke] [--json PATH] [--seed S] [--only all|mcp|prediction]
                                       [--learn-from complying|all]

Data (all simulated, so the true maneuver starts are known):

1. scenarios (:mod:`hier_intent.learning.experiments.mode_detection`): CV–CT–CV turns at 2, 3 and 5 °/s and CH–CD–CH
   climbs/descents at 300, 500 and 1,000 ft/min, 50 kt, 20 s phases, thesis ADS-B errors;
2. airport flights at the thesis airport (``hier_intent.simulator.core.simulate_dataset``, half
   airport operations, half random maneuvering flights, as the thesis's test set).

True changes per plane come from the true rates by the documented thresholds
(``hier_intent.model.mode_from_rates``, 1.5 °/s and 200 ft/min). An MCP's change time is the last
state of the old mode (x(k_c) is where the maneuver starts), so the true change time is the last
report before the maneuver moves the aircraft:

* scenarios — the rate of report k holds over [t_k, t_{k+1}) (:func:`hier_intent.learning.experiments.mode_detection.kinematics`),
  so the true change is the first report k in the new mode (t = 20 s for 20 s phases);
* simulated flights — the recorded rate of report k is the one *reached* at t_k after ramping
  over (t_{k−1}, t_k] (``hier_intent.dynamics.step``), so the true change is report k − 1, one
  before the first report in the new mode (``TrueTrajectory.maneuver_starts`` marks k).

A second definition, ``onset``, moves the true change back to the start of the rate ramp that
leads to the threshold crossing (while the rate moves toward the new mode by more than 0.05 °/s or
10 ft/min per report): the simulator's guidance ramps slowly, and the thresholds then fall in the
middle of a ramp. Each CUSUM MCP is matched to the nearest true change of the same plane and new
mode within ``--match-tol`` s of its (filtered) change time; the same MCPs are then compared
filtered vs smoothed:

* position error — the MCP's 3-D position (its plane's coordinates from the MCP state, the other
  plane's from the filtered estimate at its change time, as the navigation states are learned:
  ``hier_intent.inference.smoothing.mcp_position_3d``) against the true position at the true change time;
  also the in-plane part alone (horizontal MCPs: 2-D (ξ, η) distance; vertical: |z − z_true|,
  which includes the per-flight Laplace altitude bias that no estimator removes);
* change-time error — t_change − t_true;
* the 3-D error split along the true ground track (what a change-time error moves), across it and
  vertically (``position_error_split_rmse_m``).

Reported (JSON): ``position_rmse_m`` and ``change_time_error_s`` (RMS) {filtered, smoothed} on the
airport flights' TCP MCPs (turn start, climb/descent start and end), with breakdowns by plane and
kind, the scenarios, variants (the filter's artificial 0.6 m/s velocity noise in the graph;
the earlier default — horizontal change time by the graph evidence, vertical MCPs at k_c; the
evidence score in both planes),
``cost_per_mcp_ms``, and the exact hybrid check (``hybrid``): GTSAM hybrid MAP mode sequences on
short windows against the IMM argmax and the CUSUM segmentation.

Learning and prediction both ways (its own random stream, so ``--only prediction`` draws the same
flights): navigation models learned (``NavigationModelLearner``, EM; by default from the training
set's complying flights with the learner's recommended preset, as ``hier-intent reproduce``, less
the settings the learner reads from the reports themselves — exit states and entry points need
each flight's last and first report, and the learner refuses them for an MCP table, which is what
both runs here learn from; ``--learn-from all``: every flight, the thesis preset)
from the filtered MCP table of a training set and from the same table smoothed
(``hier_intent.inference.smoothing.smoothed_mcp_table``);
``nav_state_spread`` (mean s.d. of the learned states) and ``prediction_rmse_m_120s`` /
``prediction_rmse_m_200s`` (``hier_intent.learning.experiments.evaluation.run_prediction`` on a separate test set,
probability-weighted paths at p_min 0.05, fixed operating point p_cl_min 1e-4, τ_cl 10 s; the
online tracker itself uses the filtered MCPs in both runs).

Sizes (:data:`SIZES`): the default full run, ``--quick`` (minutes), ``--smoke`` (the smallest run
that still exercises every part, for tests/test_benchmark_scripts.py; its figures mean nothing).
Prints the filtered-vs-smoothed table; ``--json`` writes everything (strict JSON).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from dataclasses import asdict, is_dataclass, replace

import numpy as np

from hier_intent.airports import load_airport
from hier_intent.jsonio import dumps, to_jsonable, write_json
from hier_intent.model import TCPKind, mode_from_rates
from hier_intent.units import DEG, FPM
from hier_intent.learning.experiments import mode_detection as sc
from hier_intent.inference.estimation import estimate_track
from hier_intent.inference.smoothing import SmootherConfig, hybrid_mode_check, mcp_position_3d, smooth_track_mcps

KIND_NAMES = {("horizontal", 1): "turn_start", ("horizontal", 0): "turn_end",
              ("vertical", 1): "climb_descent_start", ("vertical", 0): "climb_descent_end"}
TCP = ("turn_start", "climb_descent_start", "climb_descent_end")

#: Per size: scenario runs per rate, airport flights (operations, random), hybrid-check runs per
#: scenario and its leaf budget, the (training, test) flights of each kind of the learning/prediction
#: part, and learner overrides (smoke: k = 4 / 3 / 3 per kind, as a few training flights have too
#: few MCPs for the recommended 11 / 20 / 20).
SIZES = {"full": {"n_runs": 100, "airport": (60, 60), "n_hybrid": 40, "max_leaves": 64, "prediction": (150, 40),
                  "learner": {}},
         "quick": {"n_runs": 20, "airport": (10, 10), "n_hybrid": 5, "max_leaves": 64, "prediction": (40, 10),
                   "learner": {}},
         "smoke": {"n_runs": 2, "airport": (2, 2), "n_hybrid": 1, "max_leaves": 16, "prediction": (3, 2),
                   "learner": {"n_clusters": {TCPKind.TURN_START: 4, TCPKind.CLIMB_DESCENT_START: 3,
                                              TCPKind.CLIMB_DESCENT_END: 3}}}}

#: Learner settings of the recommended preset that need the reports (each flight's first and last
#: report), not an MCP table: switched off for the filtered-vs-smoothed comparison.
WITHOUT_REPORT_ONLY_SETTINGS = {"exit_states": None, "entry_points": None}


RAMP_DELTA = {"horizontal": 0.05 * DEG, "vertical": 10.0 * FPM}  # onset: rate still moving by more than this


def true_changes(t, turn_rate, v_up, convention, onset=False):
    """{plane: [(t_change, new_mode, k)]} from the true rates (k: report index of the change).

    ``convention``: ``"interval"`` (the rate of report k holds over [t_k, t_{k+1}): change at the
    first report in the new mode) or ``"end"`` (the rate of report k is reached at t_k: change at
    the report before it). ``onset``: back to the start of the ramp leading to the crossing."""
    m_h, m_v = mode_from_rates(turn_rate, v_up)
    out = {}
    for plane, m, r in (("horizontal", m_h, turn_rate), ("vertical", m_v, v_up)):
        ks = np.flatnonzero(m[1:] != m[:-1]) + 1
        lst = []
        for k in ks:
            # the rate moving over the step that ends at report i: r[i] − r[i−1] ("end"), r[i−1] − r[i−2]
            lag = 0 if convention == "end" else 1
            i = int(k) - 1 + lag
            if onset:
                sgn = np.sign(r[k]) if m[k] == 1 else -np.sign(r[k - 1])  # direction the rate moves
                while i - 1 - lag >= 0 and sgn * (r[i - lag] - r[i - 1 - lag]) > RAMP_DELTA[plane]:
                    i -= 1
            lst.append((float(t[i]), int(m[k]), i))
        out[plane] = lst
    return out


def error_split(p3s, p_true, v_true):
    """3-D MCP position errors split along the true ground track (the change-time part), across it and
    vertically: {along_f, cross_f, up_f, along_s, cross_s, up_s} (m) for [filtered, smoothed]."""
    out = {}
    if v_true is None or not np.hypot(*v_true[:2]) > 0:
        u = np.array([np.nan, np.nan])
    else:
        u = np.asarray(v_true[:2], float) / np.hypot(*v_true[:2])
    for tag, p in zip(("f", "s"), p3s):
        d = p - p_true
        out[f"along_{tag}"] = float(d[:2] @ u)
        out[f"cross_{tag}"] = float(d[1] * u[0] - d[0] * u[1])
        out[f"up_{tag}"] = float(d[2])
    return out


def match_records(smoothed, changes, truth_pos, tol_s, source, est, truth_vel=None):
    """Error records of one flight's smoothed MCPs matched to true changes (in-plane and 3-D;
    ``truth_vel`` (K, 2) true ground velocity for the along/cross-track split)."""
    recs = []
    unmatched = 0
    for s in smoothed:
        f, g = s.filtered, s.mcp
        cands = [c for c in changes[f.plane] if c[1] == f.new_mode and abs(c[0] - f.t_change) <= tol_s]
        if not cands:
            unmatched += 1
            continue
        tt, _, k = min(cands, key=lambda c: abs(c[0] - f.t_change))
        if f.plane == "horizontal":
            p = truth_pos[k, :2]
            ef, es = np.hypot(*(f.state[[0, 3]] - p)), np.hypot(*(g.state[[0, 3]] - p))
        else:
            p = truth_pos[k, 2]
            ef, es = abs(f.state[0] - p), abs(g.state[0] - p)
        p3f, p3s = mcp_position_3d(f, est), mcp_position_3d(g, est)
        split = error_split([p3f, p3s], truth_pos[k], truth_vel[k] if truth_vel is not None else None)
        recs.append({**split, "source": source, "plane": f.plane, "kind": KIND_NAMES[(f.plane, f.new_mode)],
                     "pos_f": float(ef), "pos_s": float(es), "dt_f": float(f.t_change - tt),
                     "pos3_f": float(np.linalg.norm(p3f - truth_pos[k])),
                     "pos3_s": float(np.linalg.norm(p3s - truth_pos[k])),
                     "dt_s": float(g.t_change - tt), "cost_s": s.cost_s, "smoothed": s.smoothed})
    return recs, unmatched


def summarise(recs):
    if not recs:
        return {"n": 0}
    r = lambda k: float(np.sqrt(np.mean([x[k] ** 2 for x in recs])))  # noqa: E731
    m = lambda k: float(np.mean([x[k] for x in recs]))  # noqa: E731
    pf, ps = r("pos3_f"), r("pos3_s")
    split = {}
    if all(np.isfinite(x["along_f"]) for x in recs):
        split = {"position_error_split_rmse_m": {
            src: {c: r(f"{c}_{tag}") for c in ("along", "cross", "up")} for src, tag in (("filtered", "f"),
                                                                                          ("smoothed", "s"))}}
    return {"n": len(recs), "position_rmse_m": {"filtered": pf, "smoothed": ps}, **split,
            "position_rmse_reduction": 1.0 - ps / pf if pf > 0 else 0.0,
            "in_plane_position_rmse_m": {"filtered": r("pos_f"), "smoothed": r("pos_s")},
            "change_time_error_s": {"filtered": r("dt_f"), "smoothed": r("dt_s")},
            "change_time_bias_s": {"filtered": m("dt_f"), "smoothed": m("dt_s")},
            "change_time_abs_error_s": {"filtered": float(np.mean([abs(x["dt_f"]) for x in recs])),
                                        "smoothed": float(np.mean([abs(x["dt_s"]) for x in recs]))}}


def breakdown(recs):
    out = {"all": summarise(recs), "tcp": summarise([x for x in recs if x["kind"] in TCP])}
    for plane in ("horizontal", "vertical"):
        out[plane] = summarise([x for x in recs if x["plane"] == plane])
    for kind in KIND_NAMES.values():
        out[kind] = summarise([x for x in recs if x["kind"] == kind])
    return out


def run_scenarios(rng, cfg, n_runs, tol_s):
    """Scenario MCP records (turns and climbs)."""
    recs, unmatched, per = [], 0, {}
    specs = [("turn", r) for r in (2.0, 3.0, 5.0)] + [("climb", v) for v in (300.0, 500.0, 1000.0)]
    for kind, val in specs:
        S = sc.turn_scenario(rng, n_runs, val) if kind == "turn" else sc.climb_scenario(rng, n_runs, val)
        be = sc.run(S)
        sub = []
        for i in range(S.n_runs):
            est = be.track(i)
            rep = {k: v[i] for k, v in S.reports.items()}
            sm = smooth_track_mcps(rep, est, cfg)
            ch = true_changes(S.t, S.turn_rate[i], S.v_up[i], "interval")
            pos = np.column_stack([S.east[i], S.north[i], S.alt[i]])
            vel = np.column_stack([S.v_east[i], S.v_north[i]]) if hasattr(S, "v_east") else None
            r, u = match_records(sm, ch, pos, tol_s, f"{kind}_{val:g}", est, vel)
            sub += r
            unmatched += u
        per[f"{kind}_{val:g}"] = summarise([x for x in sub if x["plane"] == ("horizontal" if kind == "turn" else "vertical")])
        recs += sub
    return recs, unmatched, per


def run_airport(rng, cfg_list, n_ops, n_random, tol_s):
    """Airport-flight MCP records for each smoother configuration and truth definition
    (``threshold``, ``onset``); also the 3-D MCP positions of the first configuration."""
    from hier_intent.simulator.core import simulate_dataset

    t0 = time.perf_counter()
    ds = simulate_dataset(load_airport("thesis"), n_ops, n_random, rng)
    t_sim = time.perf_counter() - t0
    groups = dict(tuple(ds.reports.groupby("flight_id", sort=False)))
    out = {(ci, d): [[], 0] for ci in range(len(cfg_list)) for d in ("threshold", "onset")}
    p3 = []
    n_mcps = 0
    t_est = 0.0
    for tr in ds.trajectories:
        rep = groups[tr.flight_id]
        t1 = time.perf_counter()
        est = estimate_track(rep, config=cfg_list[0].estimator)
        t_est += time.perf_counter() - t1
        n_mcps += len(est.mcps)
        chs = {"threshold": true_changes(tr.t, tr.turn_rate, tr.v_up, "end"),
               "onset": true_changes(tr.t, tr.turn_rate, tr.v_up, "end", onset=True)}
        pos = np.column_stack([tr.east, tr.north, tr.alt])
        for ci, cfg in enumerate(cfg_list):
            sm = smooth_track_mcps(rep, est, cfg)
            for d, ch in chs.items():
                r, u = match_records(sm, ch, pos, tol_s, "airport", est, np.column_stack([tr.v_east, tr.v_north]))
                out[ci, d][0] += r
                out[ci, d][1] += u
            if ci == 0:
                p3 += [(s.mcp.kind, mcp_position_3d(s.filtered, est), mcp_position_3d(s.mcp, est))
                       for s in sm if s.mcp.kind is not None]
    info = {"n_flights": len(ds.trajectories), "n_ops": n_ops, "n_random": n_random,
            "n_reports": int(len(ds.reports)), "n_mcps": n_mcps, "simulate_s": t_sim, "estimate_s": t_est}
    return out, p3, info


def nav_state_spread(p3, rng):
    """Mean horizontal / vertical s.d. of k-means navigation states (thesis k), filtered vs smoothed."""
    from hier_intent.learning.clustering import NavigationStateClustering

    kinds = [k for k, _, _ in p3]
    out = {}
    seed = int(rng.integers(0, 2**31 - 1))
    for name, col in (("filtered", 1), ("smoothed", 2)):
        X = np.array([r[col] for r in p3])
        try:
            cl = NavigationStateClustering(np.random.default_rng(seed), n_clusters="thesis", k_max=None).fit(X, kinds)
        except ValueError as e:
            return {"absent": f"too few MCPs to cluster: {e}"}
        out[name] = {"mean_sd_h_m": float(np.mean(np.sqrt(cl.var_h_))),
                     "mean_sd_v_m": float(np.mean(np.sqrt(cl.var_v_))), "n_states": int(len(cl.states_))}
    return out


def run_hybrid(rng, cfg, n_runs, max_leaves):
    """Hybrid MAP vs IMM argmax vs CUSUM on short windows of turn and climb scenarios."""
    res = {}
    for kind, val, plane in (("turn", 3.0, "horizontal"), ("turn", 2.0, "horizontal"), ("climb", 500.0, "vertical")):
        S = sc.turn_scenario(rng, n_runs, val) if kind == "turn" else sc.climb_scenario(rng, n_runs, val)
        be = sc.run(S)
        T1 = S.change_times[0]
        agg = {"steps": 0, "hy_cu": 0, "hy_am": 0, "ok_hy": 0, "ok_cu": 0, "ok_am": 0, "ex_pr": 0, "ex_steps": 0,
               "seq_hy": 0, "seq_cu": 0, "cost": 0.0, "cost_exact": 0.0, "windows": 0, "lv": 0, "lv_steps": 0}
        for i in range(S.n_runs):
            est = be.track(i)
            rep = {k: v[i] for k, v in S.reports.items()}
            m_h, m_v = mode_from_rates(S.turn_rate[i], S.v_up[i])
            truth = m_h if plane == "horizontal" else m_v
            # 30-step window around the start of the maneuver, pruned hybrid elimination
            hc = hybrid_mode_check(rep, est, plane, T1 - 10, T1 + 20, cfg, max_leaves=max_leaves)
            k0 = int(np.searchsorted(S.t, hc.t[0]))
            tr = truth[k0:k0 + len(hc.hybrid)]  # step j: mode of report j−1
            agg["steps"] += len(tr)
            agg["hy_cu"] += int(np.sum(hc.hybrid == hc.cusum))
            agg["hy_am"] += int(np.sum(hc.hybrid == hc.argmax))
            agg["ok_hy"] += int(np.sum(hc.hybrid == tr))
            agg["ok_cu"] += int(np.sum(hc.cusum == tr))
            agg["ok_am"] += int(np.sum(hc.argmax == tr))
            agg["seq_hy"] += int(np.all(hc.hybrid == tr))
            agg["seq_cu"] += int(np.all(hc.cusum == tr))
            agg["cost"] += hc.cost_s
            agg["windows"] += 1
            if i < 5:  # leaf-budget sensitivity of the pruned 30-step run
                h4 = hybrid_mode_check(rep, est, plane, T1 - 10, T1 + 20, cfg, max_leaves=4 * max_leaves)
                agg["lv"] += int(np.sum(h4.hybrid == hc.hybrid))
                agg["lv_steps"] += len(hc.hybrid)
            # 12-step window: exact (unpruned) vs pruned
            he = hybrid_mode_check(rep, est, plane, T1 - 6, T1 + 6, cfg, max_leaves=None)
            hp = hybrid_mode_check(rep, est, plane, T1 - 6, T1 + 6, cfg, max_leaves=max_leaves)
            agg["ex_pr"] += int(np.sum(he.hybrid == hp.hybrid))
            agg["ex_steps"] += len(he.hybrid)
            agg["cost_exact"] += he.cost_s
        n = agg["steps"]
        res[f"{kind}_{val:g}"] = {
            "windows": agg["windows"], "steps_per_window": n // max(agg["windows"], 1), "max_leaves": max_leaves,
            "agreement_hybrid_cusum": agg["hy_cu"] / n, "agreement_hybrid_argmax": agg["hy_am"] / n,
            "accuracy_vs_truth": {"hybrid": agg["ok_hy"] / n, "cusum": agg["ok_cu"] / n, "argmax": agg["ok_am"] / n},
            "window_all_correct": {"hybrid": agg["seq_hy"] / agg["windows"], "cusum": agg["seq_cu"] / agg["windows"]},
            "exact_vs_pruned_agreement_12_steps": agg["ex_pr"] / agg["ex_steps"],
            f"pruned_{max_leaves}_vs_{4 * max_leaves}_leaves_agreement_30_steps": agg["lv"] / max(agg["lv_steps"], 1),
            "cost_per_window_s": {"pruned_30_steps": agg["cost"] / agg["windows"],
                                  "exact_12_steps": agg["cost_exact"] / agg["windows"]}}
    return res


def settings_record(settings: dict) -> dict:
    """Learner settings as JSON values (dataclasses as dicts, enum keys by value)."""
    return {k: to_jsonable(asdict(v) if is_dataclass(v) else v) for k, v in settings.items()}


def run_learning_and_prediction(rng, n_train, n_test, p_cl_min=1e-4, tau_cl=10.0, learn_from="complying",
                                learner_overrides=None):
    """Navigation models learned from filtered vs smoothed MCPs of the same training flights, and
    their prediction RMS error on the same test flights (the online tracker is the thesis's,
    filtered MCPs, fixed operating point for both).

    ``learn_from``: ``"complying"`` — the training set's complying (airport-operations) flights, the
    learner's recommended preset with :data:`WITHOUT_REPORT_ONLY_SETTINGS` (as ``hier-intent
    reproduce``, but both models are learned from MCP tables); ``"all"`` — every training flight,
    the thesis preset. ``learner_overrides``: further learner arguments (both runs)."""
    from hier_intent.simulator.core import simulate_dataset
    from hier_intent.inference.extraction import estimator_config_for, extract_mcps
    from hier_intent.inference.smoothing import smoothed_mcp_table
    from hier_intent.learning.experiments.evaluation import EvaluationSettings, flight_labels, run_prediction
    from hier_intent.learning.experiments.reproduce import complying_reports
    from hier_intent.learning.navigation_learner import NavigationModelLearner

    ap = load_airport("thesis")
    t0 = time.perf_counter()
    train = simulate_dataset(ap, n_train, n_train, rng)
    test = simulate_dataset(ap, n_test, n_test, rng)
    learn_rep = train.reports
    if learn_from == "complying":
        learn_rep = complying_reports(train.reports, train.truth)
        learner_kw = {"preset": "recommended", **WITHOUT_REPORT_ONLY_SETTINGS}
    elif learn_from == "all":
        learner_kw = {"preset": "thesis"}
    else:
        raise ValueError(f"learn_from must be 'complying' or 'all', got {learn_from!r}")
    learner_kw.update(learner_overrides or {})
    cfg_e = estimator_config_for(train.reports)
    tab_f = extract_mcps(learn_rep, ap, config=cfg_e)
    t1 = time.perf_counter()
    tab_s = smoothed_mcp_table(tab_f, learn_rep, replace(SmootherConfig(), estimator=cfg_e))
    t_smooth = time.perf_counter() - t1
    seed = int(rng.integers(0, 2**31 - 1))
    settings = EvaluationSettings(lookahead_s=(120.0, 200.0))
    labels = flight_labels(test.truth)
    out = {"n_train_flights": 2 * n_train, "n_learn_flights": int(learn_rep["flight_id"].nunique()),
           "learn_from": learn_from, "learner_settings": settings_record(learner_kw),
           "n_test_flights": 2 * n_test, "p_cl_min": p_cl_min, "tau_cl_s": tau_cl,
           "method": "learned_pmin_0.05 (probability-weighted paths, p_min 0.05)", "smoothing_s": t_smooth}
    spread, rmse = {}, {}
    for name, tab in (("filtered", tab_f), ("smoothed", tab_s)):
        lr = NavigationModelLearner(ap, seed, **learner_kw).fit(tab)
        out["learner_settings_resolved"] = settings_record(lr.resolved_settings())
        cl = lr.clustering_
        spread[name] = {"mean_sd_h_m": float(np.mean(np.sqrt(cl.var_h_))),
                        "mean_sd_v_m": float(np.mean(np.sqrt(cl.var_v_))), "n_states": int(len(cl.states_))}
        sums = run_prediction(lr.model_, test.reports, test.truth, labels, p_cl_min=p_cl_min, tau_cl=tau_cl,
                              settings=settings, config=cfg_e, n_jobs=1)
        rmse[name] = {m: [float(np.sqrt(sums.sse[i][j] / sums.count[i][j])) if sums.count[i][j] else None
                          for j in range(2)] for i, m in enumerate(sums.methods)}
        rmse[name]["n_scored"] = [int(v) for v in sums.count[sums.methods.index("learned_pmin_0.05")]]
    key = "learned_pmin_0.05"
    out["prediction_rmse_m_120s"] = {k: rmse[k][key][0] for k in rmse}
    out["prediction_rmse_m_200s"] = {k: rmse[k][key][1] for k in rmse}
    out["all_methods_rmse_m_120s_200s"] = rmse
    out["nav_state_spread"] = spread
    out["wall_s"] = time.perf_counter() - t0
    return out


def run_mcp_accuracy(rng, sz: dict, match_tol: float) -> dict:
    """The MCP-accuracy part (module docstring, items 1–2 and the hybrid check): the JSON keys."""
    cfg = SmootherConfig()
    cfg_filter_r = replace(cfg, velocity_white_var=None)
    # the earlier default: τ by the IMM-mode graphs' evidence horizontally, vertical MCPs smoothed at k_c
    cfg_session1 = replace(cfg, horizontal_method="evidence", refine_planes=("horizontal",))
    cfg_evidence = replace(cfg, horizontal_method="evidence", vertical_method="evidence")  # τ by evidence, both
    sc_recs, sc_un, sc_per = run_scenarios(rng, cfg, sz["n_runs"], match_tol)
    ap, p3, ap_info = run_airport(rng, [cfg, cfg_filter_r, cfg_session1, cfg_evidence], *sz["airport"], match_tol)
    recs, un = ap[0, "threshold"]
    head = summarise([x for x in recs if x["kind"] in TCP])
    costs = [x["cost_s"] for x in recs] + [x["cost_s"] for x in sc_recs]
    return {
        "position_rmse_m": head.get("position_rmse_m"),
        "change_time_error_s": head.get("change_time_error_s"),
        "position_rmse_reduction": head.get("position_rmse_reduction"),
        "cost_per_mcp_ms": {"mean": 1e3 * float(np.mean(costs)), "median": 1e3 * float(np.median(costs))},
        "headline": "airport flights (thesis airport), TCP MCPs (turn start, climb/descent start and end), "
                    "true change at the threshold crossing",
        "airport": {**ap_info, "unmatched_mcps": un, **breakdown(recs)},
        "airport_onset_truth": {"unmatched_mcps": ap[0, "onset"][1], **breakdown(ap[0, "onset"][0])},
        "airport_filter_velocity_noise": {"velocity_white_var": cfg.estimator.h_meas.white_var[1],
                                          "threshold": {"unmatched_mcps": ap[1, "threshold"][1],
                                                        **breakdown(ap[1, "threshold"][0])},
                                          "onset": {"unmatched_mcps": ap[1, "onset"][1],
                                                    **breakdown(ap[1, "onset"][0])}},
        "airport_session1_default": {"config": "horizontal_method='evidence', vertical not refined",
                                     "threshold": breakdown(ap[2, "threshold"][0]),
                                     "onset": breakdown(ap[2, "onset"][0])},
        "airport_evidence_both_planes": {"config": "horizontal_method = vertical_method = 'evidence'",
                                         "threshold": breakdown(ap[3, "threshold"][0]),
                                         "onset": breakdown(ap[3, "onset"][0])},
        "scenarios": {"unmatched_mcps": sc_un, "runs_per_scenario": sz["n_runs"], **sc_per, **breakdown(sc_recs)},
        "nav_state_spread_test_flights_kmeans": nav_state_spread(p3, rng),
        "hybrid": run_hybrid(rng, cfg, sz["n_hybrid"], sz["max_leaves"]),
        "config": {"refine_planes": list(cfg.refine_planes), "vertical_method": cfg.vertical_method,
                   "horizontal_method": cfg.horizontal_method,
                   "turn_rate_q": list(np.atleast_1d(cfg.turn_rate_q).astype(float)),
                   "rate_model": cfg.rate_model, "rate_q": list(np.atleast_1d(cfg.rate_q).astype(float)),
                   "lag_s": cfg.lag_s, "search_before_s": cfg.search_before_s, "search_after_s": cfg.search_after_s,
                   "lead_s": cfg.lead_s, "estimate": cfg.estimate, "regularization": cfg.regularization,
                   "velocity_white_var": cfg.velocity_white_var, "match_tol_s": match_tol},
    }


def print_table(out: dict) -> None:
    """Filtered vs smoothed, side by side (the docs/interfaces.md keys and the MCP counts)."""
    rows = [("position RMS, TCP MCPs [m]", "position_rmse_m"), ("change-time RMS error [s]", "change_time_error_s"),
            ("prediction RMS at 120 s [m]", "prediction_rmse_m_120s"),
            ("prediction RMS at 200 s [m]", "prediction_rmse_m_200s")]
    fmt = lambda v: "—" if v is None else f"{v:,.1f}"  # noqa: E731
    print(f"MCPs filtered vs smoothed ({out['size']} run, seed {out['seed']}, {out['wall_s']:.0f} s)")
    print(f"{'':32s}{'filtered':>12s}{'smoothed':>12s}")
    for label, key in rows:
        if isinstance(out.get(key), dict):
            print(f"{label:32s}{fmt(out[key]['filtered']):>12s}{fmt(out[key]['smoothed']):>12s}")
    if "airport" in out:
        tcp = out["airport"]["tcp"]
        print(f"airport: {out['airport']['n_flights']} flights, {tcp['n']} TCP MCPs matched, "
              f"{out['airport']['unmatched_mcps']} unmatched; smoothing {out['cost_per_mcp_ms']['mean']:.1f} ms "
              "per MCP")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="fewer runs and flights (minutes)")
    size.add_argument("--smoke", action="store_true", help="the smallest run (tests)")
    ap.add_argument("--json", type=str, default=None, help="write the results here")
    ap.add_argument("--seed", type=int, default=20140608)
    ap.add_argument("--match-tol", type=float, default=10.0, help="MCP ↔ true change matching tolerance, s")
    ap.add_argument("--only", choices=("all", "mcp", "prediction"), default="all",
                    help="run the MCP-accuracy part, the learning/prediction part, or both")
    ap.add_argument("--learn-from", choices=("complying", "all"), default="complying",
                    help="training flights of the navigation models (prediction part)")
    args = ap.parse_args(argv)
    size = "smoke" if args.smoke else "quick" if args.quick else "full"
    sz = SIZES[size]
    t0 = time.perf_counter()
    out = {"quick": bool(args.quick), "size": size, "seed": args.seed, "only": args.only, "wall_s": None,
           "machine": {"python": sys.version.split()[0], "platform": platform.platform()}}
    if args.only in ("all", "mcp"):
        out.update(run_mcp_accuracy(np.random.default_rng(args.seed), sz, args.match_tol))
    if args.only in ("all", "prediction"):
        # its own stream, so that --only prediction draws the same flights as the full run
        lp = run_learning_and_prediction(np.random.default_rng([args.seed, 1]), *sz["prediction"],
                                         learn_from=args.learn_from, learner_overrides=sz["learner"])
        out["prediction_rmse_m_200s"] = lp["prediction_rmse_m_200s"]
        out["prediction_rmse_m_120s"] = lp["prediction_rmse_m_120s"]
        out["nav_state_spread"] = lp["nav_state_spread"]
        out["prediction"] = lp
    out["wall_s"] = time.perf_counter() - t0
    print_table(out)
    if args.json:
        write_json(args.json, out, indent=2)
        print(f"wrote {args.json}")
    else:
        print(dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
