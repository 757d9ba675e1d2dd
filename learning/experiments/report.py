"""Figures and the markdown report of ``hier-intent reproduce`` / ``evaluate`` (thesis ch. 6).

* :func:`experiment_figures` — PNGs of the chapter-6 experiments from a metrics dict
  (:mod:`hier_intent.learning.experiments.evaluation`): ``classifier_rates.png`` (thesis fig. 6-1), ``classifier_roc.png``
  (6-2), ``classifier_valid_prior.png`` (6-3), ``search_paths.png`` (6-4), ``search_cost.png`` (6-5),
  ``prediction_rms.png`` (6-6), ``prediction_most_likely.png`` (6-7), ``prediction_durations.png``
  (6-8), ``informed_rms.png`` (6-9).
* :func:`published_comparison` — every published number of docs/thesis.md §4, §5 and §7 beside ours,
  and whether ours is better (the report's opening table).
* :func:`write_report` — ``report.md``.

Figures are drawn on an Agg canvas (no pyplot state), so they work in worker processes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hier_intent.jsonio import write_text_atomic
from hier_intent.units import NM

__all__ = ["experiment_figures", "experiment_figure_set", "published_comparison", "judge", "write_report", "fmt"]


# ====================================================================== helpers
def fmt(v, digits: int = 3) -> str:
    """A number for a table: 3 significant digits, '—' for None / NaN."""
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, str):
        return v
    v = float(v)
    if not np.isfinite(v):
        return "—"
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a < 1e-3:
        return f"{v:.2g}"
    return f"{v:.{digits}g}"


def _fig(w=7.0, h=4.5, ncols=1, nrows=1, **kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    axs = fig.subplots(nrows, ncols, **kw)
    return fig, axs


def _keep(fig, name: str, figs: dict) -> None:
    """Lay ``fig`` out and record it as ``figs[name]`` (saving is the caller's)."""
    fig.tight_layout()
    figs[name] = fig


def _arr(v):
    return np.array([np.nan if x is None else x for x in v], float)


TAU_STYLE = {0.0: "-", 10.0: "--", 20.0: ":"}


# ====================================================================== figures
def experiment_figures(metrics: dict, figures_dir) -> list[str]:
    """Write the chapter-6 figures (module docstring) that ``metrics`` has data for, as PNG.

    Parameters
    ----------
    metrics : dict
        With any of ``classifier``, ``prediction``, ``informed``, ``search_cost``.
    figures_dir : path-like
        Created if needed.

    Returns
    -------
    list of str
        File names written (those of :func:`experiment_figure_set`).
    """
    out = Path(figures_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = experiment_figure_set(metrics)
    for name, fig in figs.items():
        fig.savefig(out / name, dpi=110)
    return list(figs)


def experiment_figure_set(metrics: dict) -> dict:
    """The chapter-6 figures that ``metrics`` has data for, unsaved: {file name: matplotlib Figure}.

    Classifier (figs. 6-1 to 6-3), search cost (6-4, 6-5), prediction (6-6 to 6-8) and informed
    search (6-9), in that order.
    """
    figs: dict = {}
    if "classifier" in metrics:
        _classifier_figures(metrics["classifier"], figs)
    if "search_cost" in metrics and metrics["search_cost"]:
        _search_figures(metrics["search_cost"], figs)
    if "prediction" in metrics:
        _prediction_figures(metrics["prediction"], figs)
    if metrics.get("informed", {}).get("n_reports"):
        _informed_figure(metrics["informed"], figs)
    return figs


def _classifier_figures(cl: dict, figs: dict) -> None:
    roc = cl["roc"]
    taus = sorted({r["tau_cl_s"] for r in roc})
    # fig. 6-1: TPR and FPR vs p_cl_min
    fig, ax = _fig()
    for tau in taus:
        pts = sorted((r for r in roc if r["tau_cl_s"] == tau), key=lambda r: r["p_cl_min"])
        p = [r["p_cl_min"] for r in pts]
        ax.semilogx(p, [r["tpr"] for r in pts], "b" + TAU_STYLE.get(tau, "-"), label=f"TPR (τ_cl = {tau:g} s)")
        ax.semilogx(p, [r["fpr"] for r in pts], "r" + TAU_STYLE.get(tau, "-"), label=f"FPR (τ_cl = {tau:g} s)")
    ch = cl["chosen"]
    ax.plot([ch["p_cl_min"]] * 2, [ch["fpr"], ch["tpr"]], "ko", ms=5, label="chosen operating point")
    ax.set_xlabel("minimum probability threshold p_cl_min")
    ax.set_ylabel("positive classification rate")
    ax.set_ylim(0, 1.02)
    ax.set_title("Classification vs minimum probability threshold (thesis fig. 6-1)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    _keep(fig, "classifier_rates.png", figs)
    # fig. 6-2: ROC — the whole square, and a zoom on FPR ≤ 0.1 (where the operating points are)
    fig, axs = _fig(11.0, 5.0, ncols=2)
    ref = cl.get("unlearned_reference")
    for k, ax in enumerate(axs):
        for tau in taus:
            pts = sorted((r for r in roc if r["tau_cl_s"] == tau), key=lambda r: (r["fpr"], r["tpr"]))
            ax.plot([r["fpr"] for r in pts], [r["tpr"] for r in pts], "b" + TAU_STYLE.get(tau, "-"),
                    label=f"learned, τ_cl = {tau:g} s")
        if ref:
            pts = sorted((r for r in ref["roc"] if r["tau_cl_s"] == 10.0), key=lambda r: (r["fpr"], r["tpr"]))
            ax.plot([r["fpr"] for r in pts], [r["tpr"] for r in pts], color="grey", lw=1.2,
                    label="unlearned (FAA pattern), τ_cl = 10 s")
        ax.plot([ch["fpr"]], [ch["tpr"]], "ko",
                label=f"chosen (p_cl_min {ch['p_cl_min']:.2g}, τ_cl {ch['tau_cl_s']:g} s)")
        ax.plot([0.05], [0.83], "g*", ms=12, label="thesis: TPR ≈ 0.83 at FPR < 0.05 (τ_cl = 0)")
        ax.plot([0.04], [0.75], "gs", ms=8, label="thesis chosen: TPR > 0.75, FPR < 0.04")
        hs = cl.get("history_share") or {}
        ps = cl.get("prior_share") or {}
        if cl.get("no_history_rule") and ps.get("positive") is not None and ps["positive"] > hs.get("positive", 0):
            ax.axhline(ps["positive"], color="b", lw=0.6, ls=":", alpha=0.7,
                       label=f"ceiling: positives with a history or a start-of-track prior ({ps['positive']:.2f})")
        elif cl.get("no_history_rule") and hs.get("positive") is not None:
            ax.axhline(hs["positive"], color="b", lw=0.6, ls=":", alpha=0.7,
                       label=f"ceiling: positives with a valid history ({hs['positive']:.2f})")
        ax.plot([0, 1], [0, 1], color="k", lw=0.5, alpha=0.4)
        ax.set_xlabel("false positive rate")
        ax.set_ylabel("true positive rate")
        ax.set_xlim(0, 1 if k == 0 else 0.1)
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
    axs[0].set_title("Classification ROC (thesis fig. 6-2)")
    axs[1].set_title("zoom: FPR ≤ 0.1")
    axs[1].legend(fontsize=7, loc="lower right")
    _keep(fig, "classifier_roc.png", figs)
    # fig. 6-3: valid prior observations
    fig, ax = _fig()
    for tau in taus:
        pts = sorted((r for r in roc if r["tau_cl_s"] == tau), key=lambda r: r["p_cl_min"])
        ax.semilogx([r["p_cl_min"] for r in pts], [r.get("valid_prior_share", np.nan) for r in pts],
                    "k" + TAU_STYLE.get(tau, "-"), label=f"τ_cl = {tau:g} s")
    ax.axhline(0.3, color="g", lw=0.8, ls="-.", label="thesis maximum ≈ 0.3")
    ax.set_xlabel("minimum probability threshold p_cl_min")
    ax.set_ylabel("share of all reports")
    ax.set_title("Classified complying with a valid prior observation (thesis fig. 6-3)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    _keep(fig, "classifier_valid_prior.png", figs)


def _search_figures(rows: list, figs: dict) -> None:
    p = np.array([r["p_min"] for r in rows])
    fig, axs = _fig(11.0, 4.3, 2)
    for pre, lab, st in (("", "true positive", "b-o"), ("with_prior_", "TP with prior", "g--s"),
                         ("false_positive_", "false positive", "r:^")):
        axs[0].loglog(p, _arr([r[f"{pre}paths"] for r in rows]), st, ms=4, label=lab)
        axs[1].semilogx(p, _arr([r[f"{pre}mean_path_duration_s"] for r in rows]), st, ms=4, label=lab)
    axs[0].loglog(p, 1.0 / p, "k-", lw=0.6, alpha=0.5, label="1 / p_min (bound per path length)")
    axs[0].set_ylabel("mean number of paths per search")
    axs[1].set_ylabel("mean duration of predicted paths (s)")
    for a in axs:
        a.set_xlabel("minimum path probability p_min")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Feasible predicted paths (thesis fig. 6-4)")
    _keep(fig, "search_paths.png", figs)
    fig, ax = _fig()
    for pre, lab, c in (("", "TP", "b"), ("with_prior_", "TP w/ prior", "g")):
        ax.semilogx(p, _arr([r[f"{pre}states_tested"] for r in rows]), c + "-o", ms=4, label=f"states tested ({lab})")
        ax.semilogx(p, _arr([r[f"{pre}states_added"] for r in rows]), c + "--s", ms=4, label=f"states added ({lab})")
    ax.set_xlabel("minimum path probability p_min")
    ax.set_ylabel("navigation states per search")
    ax.set_title("Computational cost of the path search (thesis fig. 6-5)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    _keep(fig, "search_cost.png", figs)


def _prediction_figures(pr: dict, figs: dict) -> None:
    la = np.asarray(pr["lookahead_s"], float)
    rms = pr["rms_error_m"]
    fig, ax = _fig(7.5, 5.0)
    curves = [("state_only", "state only", "k-"), ("mode_only", "mode only", "k--"),
              ("unlearned", "uninformed, no learning (FAA pattern), p_min 0.05", "m-."),
              ("learned_pmin_0.05", "uninformed, learned, p_min 0.05", "b-"),
              ("learned_pmin_0.2", "uninformed, learned, p_min 0.2", "c-"),
              ("analog", "analog (20-NN on the estimated state and track; not in the thesis)", "y:")]
    for key, lab, st in curves:
        if key in rms:
            ax.plot(la, _arr(rms[key]), st, label=lab)
    ax.plot([200, 300], [NM, 2 * NM], "g*", ms=11, label="thesis (learned): < 1 NM at 200 s, < 2 NM at 300 s")
    ax.axvspan(0, pr.get("window_s", [40, 300])[0], color="grey", alpha=0.1)
    ax.set_xlabel("look-ahead time (s)")
    ax.set_ylabel("RMS position error (m)")
    ax.set_title("Average prediction error (thesis fig. 6-6)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    _keep(fig, "prediction_rms.png", figs)
    if pr.get("protocols"):
        _protocols_figure(pr, figs)
    fig, ax = _fig(7.5, 5.0)
    for p, c in (("0.2", "b"), ("0.01", "r"), ("0.05", "g")):
        if f"learned_pmin_{p}" in rms:
            ax.plot(la, _arr(rms[f"learned_pmin_{p}"]), c + "-", label=f"p_min = {p} (average)")
            ax.plot(la, _arr(rms[f"learned_most_likely_pmin_{p}"]), c + "--", label=f"p_min = {p} (most likely path)")
    ax.set_xlabel("look-ahead time (s)")
    ax.set_ylabel("RMS position error (m)")
    ax.set_title("Prediction error — average vs most likely path (thesis fig. 6-7)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    _keep(fig, "prediction_most_likely.png", figs)
    ds = pr.get("duration_share", {})
    if ds:
        fig, ax = _fig()
        for k, c in zip(sorted(ds, key=float, reverse=True), "bgrcm"):
            d = ds[k]
            ax.plot(d["duration_s"], 100 * _arr(d["share"]), c + "-", label=f"p_min = {k} (average)")
        ax.set_xlabel("path duration (s)")
        ax.set_ylabel("predicted paths with at least this duration (%)")
        ax.set_xlim(0, 300)
        ax.set_ylim(0, 101)
        ax.set_title("Duration of predicted paths (thesis fig. 6-8)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        _keep(fig, "prediction_durations.png", figs)


#: The protocols' panels (``prediction.protocols``) and what each scores.
PROTOCOL_TITLES = {"strict": "strict: combined prediction, every scored report",
                   "thesis_paths": "thesis_paths: every path lasting to τ (thesis §6.1.3)",
                   "thesis_mean": "thesis_mean: mean over the paths lasting to τ",
                   "whole_window": "whole_window: RMS over all τ' ≤ τ (strict)"}


def _protocols_figure(pr: dict, figs: dict) -> None:
    """The four scoring protocols side by side, with the analog curves (``prediction_protocols.png``)."""
    fig, axs = _fig(11.0, 8.0, 2, 2, sharey=True)
    axs = axs.ravel()
    curves = [("state_only", "state only", "k-"), ("unlearned", "unlearned (FAA), 0.05", "m-."),
              ("learned_pmin_0.05", "learned, p_min 0.05", "b-"), ("learned_pmin_0.2", "learned, p_min 0.2", "c-"),
              ("analog_estimated", "analog, estimated state", "y-"), ("analog_true", "analog, true state", "y--")]
    for ax, (name, title) in zip(axs, PROTOCOL_TITLES.items()):
        p = pr["protocols"].get(name)
        if not p:
            continue
        la = np.asarray(p["lookahead_s"], float)
        for key, lab, st in curves:
            if key in p["rms_error_m"]:
                ax.plot(la, _arr(p["rms_error_m"][key]), st, label=lab)
        ax.plot([200, 300], [NM, 2 * NM], "g*", ms=10, label="thesis: < 1 NM at 200 s, < 2 NM at 300 s")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("look-ahead time (s)")
        ax.grid(True, alpha=0.3)
    axs[0].set_ylabel("RMS position error (m)")
    axs[2].set_ylabel("RMS position error (m)")
    axs[0].legend(fontsize=7, loc="upper left")
    _keep(fig, "prediction_protocols.png", figs)


def _informed_figure(inf: dict, figs: dict) -> None:
    la = np.asarray(inf["lookahead_s"], float)
    fig, ax = _fig()
    ax.plot(la, _arr(inf["rms_error_m"]["uninformed"]), "r-", label="uninformed")
    ax.plot(la, _arr(inf["rms_error_m"]["informed"]), "b-", label="informed (goal known)")
    ax.set_xlabel("look-ahead time (s)")
    ax.set_ylabel("RMS position error (m)")
    ax.set_title(f"Informed vs uninformed search, full-stop landings (thesis fig. 6-9; "
                 f"{inf['n_flights']} flights)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend()
    _keep(fig, "informed_rms.png", figs)


# ====================================================================== the comparison table
def judge(ours, thesis, kind: str, direction: str | None, tol: float = 0.02) -> str:
    """Is our figure better than the thesis's? (the ``better`` column of :func:`published_comparison`)

    Parameters
    ----------
    ours, thesis : float or None
    kind : {"bound", "bool", "approx"}
        The thesis states a bound (better = on its good side), a yes/no, or a value (``same`` within
        ``tol`` relative, at least 1e-3 absolute).
    direction : {"lower", "higher"} or None
        Which way is better; None: no direction.

    Returns
    -------
    str
        ``"yes"`` (ours better), ``"no"`` (worse / misses the bound), ``"same"``, ``"n/a"`` (no
        direction) or ``"not measured"`` (ours None or not finite).
    """
    if direction is None:
        return "n/a"
    if ours is None or not np.isfinite(float(ours)):
        return "not measured"
    o, t = float(ours), float(thesis)
    if kind == "bound":  # the thesis states a bound: better = ours on the good side of it
        good = o < t if direction == "lower" else o > t
        return "yes" if good else "no"
    if kind == "bool":
        return "same" if bool(o) == bool(t) else ("yes" if (bool(o) and direction == "higher") else "no")
    close = abs(o - t) <= max(tol * abs(t), 1e-3)
    if close:
        return "same"
    better = o < t if direction == "lower" else o > t
    return "yes" if better else "no"


def _get(d, *keys, default=None):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def _max_over(dct, pred):
    vals = [v for k, v in (dct or {}).items() if v is not None and pred(float(k))]
    return max(vals) if vals else None


def _min_over(dct, pred):
    vals = [v for k, v in (dct or {}).items() if v is not None and pred(float(k))]
    return min(vals) if vals else None


def _at(curve: dict, la: list, t: float):
    if not curve:
        return None
    la = list(la)
    if t not in la:
        return None
    v = curve[la.index(t)]
    return v


def published_comparison(metrics: dict) -> list[dict]:
    """Every published number (docs/thesis.md §4, §5, §7) beside ours.

    Returns
    -------
    list of dict
        ``section``, ``quantity``, ``thesis`` (text), ``ours`` (number or text), ``better``
        (``"yes"``, ``"no"``, ``"same"``, ``"n/a"`` — no better/worse direction —, ``"not measured"``).
    """
    rows: list[dict] = []

    def add(section, quantity, thesis_text, ours, thesis_value=None, kind="approx", direction=None, better=None):
        if better is None:
            better = (judge(ours, thesis_value, kind, direction) if thesis_value is not None
                      else ("n/a" if direction is None else "not measured"))
        rows.append({"section": section, "quantity": quantity, "thesis": thesis_text, "ours": ours,
                     "better": better})

    _mode_detection_rows(add, metrics)
    _navigation_rows(add, metrics)
    _classifier_rows(add, metrics)
    _prediction_rows(add, metrics)
    _informed_rows(add, metrics)
    return rows


def _mode_detection_rows(add, metrics: dict) -> None:
    """Mode detection and the IMM (docs/thesis.md §4, thesis ch. 3). ``add(section, quantity, thesis_text, ours, ...)`` records a row."""
    md = metrics.get("mode_detection", {})
    imm = metrics.get("imm", {})
    if md:
        S = "mode detection (§4)"
        tdp = md.get("turn_detection_probability", {})
        add(S, "P(detect) of a 3 °/s turn at 50 kt", "≈ 0.95", tdp.get("3.0"), 0.95, "approx", "higher")
        add(S, "mean reports to detect a 3 °/s turn", "within 10", _get(md, "turn_detect_delay_s", "3.0"), 10,
            "bound", "lower")
        add(S, "P(detect) of a 1 °/s turn", "< 0.02", tdp.get("1.0"), 0.02, "bound", "lower")
        add(S, "turn rate detected with probability 0.5 (°/s)", "≈ 2.1", md.get("turn_50pct_point_deg_s"))
        add(S, "false turn detections (runs with one, worst rate)", "≈ 0", md.get("turn_false_detection_rate"), 0.0,
            "approx", "lower")
        cdp = md.get("climb_detection_probability", {})
        add(S, "P(detect) of a climb/descent ≥ 200 ft/min (worst rate)", "≈ 1", _min_over(cdp, lambda r: r >= 200),
            1.0, "approx", "higher")
        add(S, "mean reports to detect a climb ≥ 200 ft/min (worst rate)", "within 15",
            _max_over(md.get("climb_detect_delay_s"), lambda r: r >= 200), 15, "bound", "lower")
        add(S, "P(detect) of a climb/descent < 150 ft/min (worst rate)", "rarely",
            _max_over(cdp, lambda r: r < 150), 0.05, "bound", "lower")
        add(S, "false climb/descent detections (worst rate)", "≈ 0", md.get("climb_false_detection_rate"), 0.0,
            "approx", "lower")
        add(S, "climb start-time error above 200 ft/min (s, worst rate)", "< 3",
            _max_over(md.get("climb_start_time_error_s"), lambda r: r > 200), 3.0, "bound", "lower")
        add(S, "climb end-time error above 200 ft/min (s, worst rate)", "< 2",
            _max_over(md.get("climb_end_time_error_s"), lambda r: r > 200), 2.0, "bound", "lower")
        det = {k for k, v in tdp.items() if v is not None and v >= 0.5}
        add(S, "turn start-time error above 1 °/s (s, worst detected rate)", "< 2.5",
            _max_over({k: v for k, v in md.get("turn_start_time_error_s", {}).items() if k in det},
                      lambda r: r > 1.0), 2.5, "bound", "lower")
        ss = md.get("steady_state_false_positive_rate", {})
        add(S, "steady-state CUSUM false changes per report, horizontal", "< 0.03", ss.get("cusum_horizontal"), 0.03,
            "bound", "lower")
        add(S, "steady-state CUSUM false changes per report, vertical", "< 0.03", ss.get("cusum_vertical"), 0.03,
            "bound", "lower")
        am = [v for v in (ss.get("argmax_horizontal"), ss.get("argmax_vertical")) if v is not None]
        add(S, "steady-state argmax false changes per report (the contrast)", "> 0.25", max(am) if am else None)
        acc = md.get("acceleration_time_to_false_turn_s", {}) or {}
        a2 = acc.get("2.0")
        frac2 = _get(md, "acceleration_false_turn_fraction", "2.0")
        dur2 = _get(md, "acceleration_run_duration_s", "2.0")
        if a2 is None and frac2 == 0.0:
            add(S, "2 kt/s longitudinal acceleration: time to a false turn (s)", "> 25 (no turn for > 25 s)",
                f"none in {fmt(dur2)} s", better="yes" if (dur2 or 0) > 25 else "not measured")
        else:
            add(S, "2 kt/s longitudinal acceleration: time to a false turn (s, earliest run)",
                "> 25 (no turn for > 25 s)", a2, 25.0, "bound", "higher")
    if imm:
        add("IMM (§3)", "steady-state horizontal position s.d. (m)", "≈ 12.3", imm.get("horizontal_position_sd_m"))
        add("IMM (§3)", "velocity errors inside 3σ", "inside", imm.get("velocity_inside_3sigma"), 0.99, "approx",
            "higher")


def _navigation_rows(add, metrics: dict) -> None:
    """The navigation model (docs/thesis.md §5). ``add(section, quantity, thesis_text, ours, ...)`` records a row."""
    nav = metrics.get("navigation_model", {})
    if nav:
        S = "navigation model (§5)"
        add(S, "number of states", "25", nav.get("n_states"))
        kinds = nav.get("states_per_kind") or {}
        if kinds:
            add(S, "states per kind: turn / climb-descent / level-off / goal", "11 / 7 / 6 / 1",
                " / ".join(str(kinds.get(k, "?")) for k in ("turn", "climb_descent", "level_off", "goal")))
        add(S, "branching factor", "5.2", nav.get("branching_factor"))
        it_full = nav.get("em_iterations_full")
        add(S, "Baum–Welch iterations to converge (fully connected phase)", "< 25",
            it_full if it_full is not None else nav.get("em_iterations"), 25, "bound", "lower")
        ll_f, ll_p = nav.get("log_likelihood_full"), nav.get("log_likelihood_pruned")
        ok = None if ll_f is None or ll_p is None else bool(ll_p >= ll_f - 1e-9)
        add(S, "log-likelihood pruned ≥ fully connected", "yes (slightly above)", ok, 1.0, "bool", "higher")


def _classifier_rows(add, metrics: dict) -> None:
    """The behavior classifier (docs/thesis.md §7). ``add(section, quantity, thesis_text, ours, ...)`` records a row."""
    cl = metrics.get("classifier", {})
    if cl:
        S = "classifier (§7)"
        add(S, "TPR at FPR ≤ 0.05, τ_cl = 0", "≈ 0.83", cl.get("tpr_at_fpr_0.05"), 0.83, "approx", "higher")
        at = cl.get("at_p_cl_min_1e-4_tau_0", {})
        add(S, "FPR at p_cl_min = 1e-4, τ_cl = 0", "< 0.05", at.get("fpr"), 0.05, "bound", "lower")
        add(S, "TPR at p_cl_min = 1e-4, τ_cl = 0", "≈ 0.83", at.get("tpr"), 0.83, "approx", "higher")
        ch = cl.get("chosen", {})
        add(S, f"chosen operating point (τ_cl {fmt(ch.get('tau_cl_s'))} s, p_cl_min {fmt(ch.get('p_cl_min'))}): TPR",
            "> 0.75", ch.get("tpr"), 0.75, "bound", "higher")
        add(S, "chosen operating point: FPR", "< 0.04", ch.get("fpr"), 0.04, "bound", "lower")
        add(S, "max share of reports classified complying with a valid prior observation", "≈ 0.3",
            cl.get("valid_prior_share_max"), 0.3, "approx", "higher")


#: The thesis's words on how prediction is scored (§6.1.3), quoted where the comparison uses ``thesis_paths``.
THESIS_SCORING_QUOTE = ("§6.1.3: “the RMS error between predicted position and the true position throughout the "
                        "prediction window”, the window “dependent on confidence” (40–300 s); “path error decreases "
                        "when a larger value for p_min is chosen … lower probability paths are less accurate … which "
                        "causes average error to increase”")


def _prediction_rows(add, metrics: dict) -> None:
    """Trajectory prediction (docs/thesis.md §7) in the ``thesis_paths`` protocol (:data:`THESIS_SCORING_QUOTE`;
    the strict curves where the metrics have no protocols), then the strict protocol against the analog.
    ``add(section, quantity, thesis_text, ours, ...)`` records a row."""
    pr = metrics.get("prediction", {})
    if not pr:
        return
    la = pr["lookahead_s"]
    tp = (pr.get("protocols") or {}).get("thesis_paths")
    S = "prediction (§7, thesis_paths)" if tp else "prediction (§7)"
    rms = tp["rms_error_m"] if tp else pr["rms_error_m"]
    ws = tp["window_statements"] if tp else pr.get("window_statements", {})
    l200 = _at(rms.get("learned_pmin_0.05"), la, 200.0)
    l300 = _at(rms.get("learned_pmin_0.05"), la, 300.0)
    add(S, "RMS error at 200 s, learned, p_min 0.05 (m)", "< 1 NM (1,852)", l200, NM, "bound", "lower")
    add(S, "RMS error at 300 s, learned, p_min 0.05 (m)", "< 2 NM (3,704)", l300, 2 * NM, "bound", "lower")
    if tp:
        add(S, "coverage at 200 s (share of scored reports with a path lasting to 200 s)", "(target ≥ 0.75)",
            _at(tp.get("coverage_by_lookahead"), la, 200.0), 0.75, "bound", "higher")
        for t in (200.0, 300.0):
            add(S, f"analog from the estimated state at {fmt(t)} s, same samples (m; not in the thesis)", "—",
                _at(rms.get("analog_estimated"), la, t))
    for base, name in (("state_only", "state-only"), ("mode_only", "mode-only")):
        b = _at(rms.get(base), la, 200.0)
        r = b / l200 if b is not None and l200 else None
        add(S, f"{name} / learned RMS at 200 s", "> 2", r, 2.0, "bound", "higher")
    both = [ws.get("share_of_window_learned_2x_below_state_only"), ws.get("share_of_window_learned_2x_below_mode_only")]
    both = [b for b in both if b is not None]
    add(S, "share of the 40–300 s window where learned is > 2× below both baselines", "most (> 0.5)",
        min(both) if both else None, 0.5, "bound", "higher")
    add(S, "share of the window where learned is > 2× below state-only", "most (> 0.5)",
        ws.get("share_of_window_learned_2x_below_state_only"), 0.5, "bound", "higher")
    add(S, "share of the window where learned is below unlearned (FAA pattern)", "learned better (> 0.5)",
        ws.get("share_of_window_learned_below_unlearned"), 0.5, "bound", "higher")
    h200 = _at(rms.get("learned_pmin_0.2"), la, 200.0)
    add(S, "RMS(p_min 0.2) / RMS(p_min 0.05) at 200 s", "< 1 (larger p_min, lower error)",
        h200 / l200 if h200 is not None and l200 else None, 1.0, "bound", "lower")
    st = (pr.get("protocols") or {}).get("strict")
    if st:
        S = "prediction (strict protocol, not the thesis's)"
        srms = st["rms_error_m"]
        for t in (200.0, 300.0):
            lv, an = _at(srms.get("learned_pmin_0.05"), la, t), _at(srms.get("analog_estimated"), la, t)
            add(S, f"RMS at {fmt(t)} s, learned p_min 0.05 (m)", "—", lv)
            add(S, f"learned / analog from the estimated state at {fmt(t)} s", "(target ≤ 1.05)",
                lv / an if lv is not None and an else None, 1.05, "bound", "lower")
            add(S, f"analog from the true state at {fmt(t)} s (m; the predictability bound)", "—",
                _at(srms.get("analog_true"), la, t))


def _informed_rows(add, metrics: dict) -> None:
    """Informed vs uninformed search (thesis table 6.1). ``add(section, quantity, thesis_text, ours, ...)`` records a row."""
    inf = metrics.get("informed", {})
    if inf.get("n_reports"):
        S = "informed search (§7, table 6.1)"
        add(S, "paths, informed / uninformed", "≈ 0.30 (70% fewer)", inf.get("paths_ratio"), 0.30, "approx", "lower")
        add(S, "states sampled, informed / uninformed", "≈ 0.75 (25% fewer)", inf.get("states_sampled_ratio"), 0.75,
            "approx", "lower")
        add(S, "states added, informed / uninformed", "≈ 1.0 (similar)", inf.get("states_added_ratio"))
        add(S, "peak RMS error, informed / uninformed", "≈ 0.67 (33% lower)", inf.get("peak_rms_ratio"), 0.67,
            "approx", "lower")
        for k, lab, ti, tu in (("mean_paths", "mean number of paths", 1.64, 5.49),
                               ("mean_states_sampled", "mean states sampled", 75.85, 101.33),
                               ("mean_states_added", "mean states added", 16.81, 16.67)):
            add(S, f"{lab}, informed", fmt(ti), _get(inf, k, "informed"))
            add(S, f"{lab}, uninformed", fmt(tu), _get(inf, k, "uninformed"))


# ====================================================================== report.md
def _table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(c) if not isinstance(c, str) else c for c in r) + " |")
    return "\n".join(lines)


def _img(figs: set, name: str, caption: str) -> str:
    return f"![{caption}](figures/{name})\n" if name in figs else ""


#: What each ``--traffic`` simulates (docs/simulator.md).
TRAFFIC_TEXT = {"thesis": "appendix A as written: runway 09 only, no wind, one pilot, constant look-ahead, waypoint "
                          "jitter the only continuous randomisation",
                "windy": "the earlier default: Weibull wind, the into-the-wind runway end, pilot speeds and "
                         "look-ahead per flight, downwind offset and pattern altitude per circuit"}


def write_report(path, metrics: dict, run: dict, figures: list[str]) -> Path:
    """Write ``report.md``: the comparison table first, then one section per experiment.

    Parameters
    ----------
    path : path-like
        The report file.
    metrics : dict
        The metrics JSON content.
    run : dict
        Run description: ``title``, ``command``, ``size``, ``seed``, ``n_train``, ``n_test``
        (dicts of ``ops``/``random``), ``stride``, ``timings_s`` {stage: s}, ``n_jobs``, notes.
    figures : list of str
        Figure file names in ``figures/`` next to the report.
    """
    figs = set(figures)
    rows = published_comparison(metrics)
    L: list[str] = []
    L.append(f"# {run.get('title', 'hier-intent: the thesis experiments')}\n")
    L.append(_table(["#", "experiment", "quantity", "thesis", "ours", "ours better?"],
                     [[str(i + 1), r["section"], r["quantity"], r["thesis"], r["ours"], r["better"]]
                      for i, r in enumerate(rows)]))
    L.append("")
    L.append("“ours better?”: *yes* — ours is better than the published value or on the good side of "
             "the published bound; *same* — within 2% (or 0.001); *no* — worse, or the bound is "
             "missed; *n/a* — a published value without a better/worse direction (a design value "
             "or a model size).\n")
    misses = [r for r in rows if r["better"] == "no"]
    L.append("## Where we miss the thesis\n")
    if misses:
        for r in misses:
            L.append(f"- **{r['section']} — {r['quantity']}**: thesis {r['thesis']}, ours {fmt(r['ours'])}.")
        L.append("")
        L.extend(_diagnosis(metrics))
    else:
        L.append("Nothing: every published number with a direction is matched or beaten.\n")
    # run
    L.append("## The run\n")
    tr, te = run.get("n_train", {}), run.get("n_test", {})
    L.append(f"- command: `{run.get('command', '')}`")
    L.append(f"- size **{run.get('size', '?')}**, seed {run.get('seed', '?')}, preset **{run.get('preset', '?')}** "
             f"(learner and inference settings), traffic **{run.get('traffic', 'windy')}** "
             f"({TRAFFIC_TEXT.get(run.get('traffic', 'windy'), '')}), {run.get('n_jobs', '?')} worker processes; "
             f"airport `thesis` (one 6,000 ft runway 09/27, left traffic, 1,000 ft pattern)")
    if tr:
        L.append(f"- training set: {tr.get('ops', 0):,} airport operations + {tr.get('random', 0):,} random "
                 f"maneuvering flights ({tr.get('reports', 0):,} reports); test set (a different draw): "
                 f"{te.get('ops', 0):,} + {te.get('random', 0):,} ({te.get('reports', 0):,} reports)")
    if run.get("timings_s"):
        L.append("- wall time per stage: " + ", ".join(f"{k} {v:.0f} s" for k, v in run["timings_s"].items()))
    for n in run.get("notes", []):
        L.append(f"- {n}")
    L.append("")
    L.extend(_sections(metrics, figs, run))
    return write_text_atomic(path, "\n".join(L) + "\n")


def _diagnosis(metrics: dict) -> list[str]:
    """Measured facts behind the misses (no speculation)."""
    L = ["Measured facts that go with the misses:\n"]
    cl = metrics.get("classifier", {})
    nav = metrics.get("navigation_model", {})
    ref = cl.get("unlearned_reference")
    hs = cl.get("history_share") or {}
    ps = cl.get("prior_share") or {}
    if cl and cl.get("no_history_rule") and hs and ps and ps.get("positive", 0) > hs.get("positive", 0):
        L.append(f"- Classifier: alg. 4 keeps k_man = 0 (p_man = 1) while an aircraft has no valid navigation "
                 f"history, except at the start of a track that begins at a learned entry point, where ŝ(1) is "
                 f"taken among the chain's start states (docs/navigation_model.md: start of track, entry "
                 f"points). {fmt(100 * (1 - ps['positive']))}% of the positive (airport-operations) reports have "
                 f"neither a valid history nor that start-of-track prior, which caps the TPR at "
                 f"{fmt(ps['positive'])}; {fmt(100 * ps['negative'])}% of the negative (random) reports have one "
                 f"of the two ({fmt(100 * hs['negative'])}% a history), and there Q1(ŝ(1)) must do the separating.")
    elif cl and cl.get("no_history_rule") and hs:
        L.append(f"- Classifier: alg. 4 keeps k_man = 0 (p_man = 1) while an aircraft has no valid navigation "
                 f"history, so such a report is never complying. {fmt(100 * (1 - hs['positive']))}% of the positive "
                 f"(airport-operations) reports have no valid history — mostly arriving flights before their first "
                 f"matched maneuver — which caps the TPR at {fmt(hs['positive'])}; {fmt(100 * hs['negative'])}% of "
                 f"the negative (random) reports have one (their maneuvers fall within the matching gate of a state "
                 f"and fit the transitions), and there Q1(ŝ(1)) must do the separating.")
    if cl and ref:
        L.append(f"- Classifier: the same classifier with the *unlearned* FAA-pattern model (hand-placed states) "
                 f"reaches TPR {fmt(ref.get('tpr_at_fpr_0.05'))} at FPR ≤ 0.05 (τ_cl = 0) against "
                 f"{fmt(cl.get('tpr_at_fpr_0.05'))} with the learned model.")
    if nav.get("state_sd_h_m_median") is not None:
        src = (f"learned from {nav['training_flights']:,} flights" + (f" — {nav['source']}" if nav.get("source") else "")
               if nav.get("training_flights") else "learned")
        L.append(f"- Learned states ({src}): median horizontal s.d. {fmt(nav['state_sd_h_m_median'])} m, "
                 f"{fmt(100 * nav.get('share_states_beyond_5km', 0))}% of the TCP states more than 5 km from "
                 f"the field (departures levelling off and arrivals starting their descent all around the 10 NM "
                 f"airspace); a random flight near such a state has a high Q_dist.")
    pr = metrics.get("prediction", {})
    bd = pr.get("breakdown") or []
    if bd:
        tau = pr.get("breakdown_lookahead_s", 200)
        g = {r["group"]: r for r in bd}
        ends = next((r for r in bd if r["group"].startswith("most likely path ends before")), None)
        if ends:
            L.append(f"- Prediction: at {fmt(tau)} s look-ahead the most likely path of {fmt(100 * ends['share'])}% "
                     f"of the scored reports has already ended (beyond its last state the trajectory is a straight "
                     f"level extrapolation); RMS there {fmt(ends['rms_learned'])} m vs "
                     f"{fmt(next((r['rms_learned'] for r in bd if r['group'].startswith('most likely path reaches')), None))}"
                     f" m where the path lasts.")
        if "< 3 km from the field" in g:
            r = g["< 3 km from the field"]
            L.append(f"- Within 3 km of the field ({fmt(100 * r['share'])}% of the scored reports) the RMS error at "
                     f"{fmt(tau)} s is {fmt(r['rms_learned'])} m learned, {fmt(r['rms_unlearned'])} m unlearned, "
                     f"{fmt(r['rms_state_only'])} m state-only (table in the prediction section).")
    an = (pr.get("rms_error_m") or {}).get("analog")
    if an:
        la = pr["lookahead_s"]
        L.append(f"- Prediction: on the same scored reports, the analog forecast from the *estimated* state and the "
                 f"reports' track (hier_intent.learning.analog, fitted on the complying training flights) gets "
                 f"{fmt(_at(an, la, 200.0))} m at 200 s and {fmt(_at(an, la, 300.0))} m at 300 s, against "
                 f"{fmt(_at(pr['rms_error_m'].get('learned_pmin_0.05'), la, 200.0))} / "
                 f"{fmt(_at(pr['rms_error_m'].get('learned_pmin_0.05'), la, 300.0))} m for the learned navigation model.")
    ab = pr.get("analog_bound") or {}
    if ab.get("rms_analog_m"):
        a = dict(zip(ab["lookahead_s"], ab["rms_analog_m"]))
        s = dict(zip(ab["lookahead_s"], ab["rms_state_only_true_m"]))
        L.append(f"- Prediction, how predictable this traffic is (hier_intent.learning.analog): a {ab['n_neighbors']}-nearest-"
                 f"neighbour forecast that sees the *true* state and the track {'/'.join(fmt(h) for h in ab['history_s'])}"
                 f" s back, fitted on the {ab['n_train_flights']:,} complying training flights, gets "
                 f"{fmt(a.get(200.0))} m at 200 s and {fmt(a.get(300.0))} m at 300 s on the "
                 f"{ab['n_test_flights']:,} complying test flights (straight-line propagation of the true state: "
                 f"{fmt(s.get(200.0))} / {fmt(s.get(300.0))} m). What the pilots of this simulator do next (full stop, "
                 f"touch-and-go, missed approach, one more circuit, which departure; downwind extension, speeds) "
                 f"is random at that horizon" + (
                     ": even this forecast, which sees more than any estimator does, stays above 1 NM at 200 s."
                     if (a.get(200.0) or 0) > NM else "."))
    inf = metrics.get("informed", {})
    if inf.get("n_reports"):
        L.append(f"- Informed search: alg. 6 found no path to the goal at {fmt(100 * inf.get('fallback_share', 0))}% "
                 f"of the scored reports (those fall back to alg. 5).")
    L.append("")
    return L


def _sections(metrics: dict, figs: set, run: dict) -> list[str]:
    """The report's result sections, in thesis order (each empty when its metrics are absent)."""
    return [line for section in (_mode_detection_section, _navigation_section, _classifier_section,
                                 _search_section, _prediction_section, _informed_section)
            for line in section(metrics, figs)]


def _mode_detection_section(metrics: dict, figs: set) -> list[str]:
    """Mode detection and the IMM (thesis ch. 3)."""
    L: list[str] = []
    md, imm = metrics.get("mode_detection"), metrics.get("imm")
    if md:
        L.append("## Mode detection and the IMM (thesis ch. 3; docs/thesis.md §4)\n")
        L.append("Monte Carlo at 50 kt with the thesis's ADS-B errors (`hier_intent.learning.experiments.mode_detection.run_mode_detection`, "
                 f"{md.get('runs_per_rate', '?')} runs per rate; CV–CT–CV and CH–CD–CH, 20 s phases).\n")
        tdp = md.get("turn_detection_probability", {})
        L.append(_table(["turn rate (°/s)"] + list(tdp),
                        [["P(detect start)"] + list(tdp.values()),
                         ["start-time error (s)"] + [md.get("turn_start_time_error_s", {}).get(k) for k in tdp],
                         ["reports to detect"] + [md.get("turn_detect_delay_s", {}).get(k) for k in tdp]]))
        L.append("")
        cdp = md.get("climb_detection_probability", {})
        L.append(_table(["vertical speed (ft/min)"] + list(cdp),
                        [["P(detect start)"] + list(cdp.values()),
                         ["start-time error (s)"] + [md.get("climb_start_time_error_s", {}).get(k) for k in cdp],
                         ["end-time error (s)"] + [md.get("climb_end_time_error_s", {}).get(k) for k in cdp]]))
        L.append("")
        ss = md.get("steady_state_false_positive_rate", {})
        L.append(_table(["steady state, false changes per report (worst rate)", "value"], [[k, v] for k, v in ss.items()]))
        L.append("")
        for name, cap in (("turn_detection.png", "turn detection"), ("climb_detection.png", "climb detection"),
                          ("steady_state_false_positives.png", "steady-state false positives"),
                          ("acceleration_false_turn.png", "acceleration"), ("nees.png", "NEES"),
                          ("terminal_horizontal_errors.png", "IMM errors on a terminal flight"),
                          ("terminal_modes.png", "modes on a terminal flight")):
            L.append(_img(figs, name, cap))
    if imm:
        L.append(_table(["IMM", "value"], [[k, v] for k, v in imm.items() if isinstance(v, (int, float))]))
        L.append("")
    return L


def _navigation_section(metrics: dict, figs: set) -> list[str]:
    """The learned navigation model (thesis ch. 4)."""
    L: list[str] = []
    nav = metrics.get("navigation_model")
    if nav:
        L.append("## The learned navigation model (thesis ch. 4; docs/thesis.md §5)\n")
        L.append(_table(["quantity", "value"], [[k, v] for k, v in nav.items() if isinstance(v, (int, float))]))
        L.append("")
        L.append(_img(figs, "navigation_model.png", "navigation model"))
    return L


def _classifier_section(metrics: dict, figs: set) -> list[str]:
    """The behavior classifier's sweep and chosen operating point (thesis §6.1.1–6.1.2)."""
    L: list[str] = []
    cl = metrics.get("classifier")
    if cl:
        ch = cl["chosen"]
        L.append("## Behavior classifier (thesis §6.1.1–6.1.2, figs. 6-1 to 6-3)\n")
        L.append(f"Every report of every test flight is scored ({cl['n_scored']:,} of {cl['n_reports']:,} reports "
                 f"have a state estimate; {cl['n_positive']:,} positives — airport operations — and "
                 f"{cl['n_negative']:,} negatives — random maneuvering). p_cl_min swept over 1e-12 … 1 "
                 f"(10 points per decade), τ_cl ∈ {{0, 10, 20}} s. Chosen operating point: τ_cl = "
                 f"{fmt(ch['tau_cl_s'])} s, p_cl_min = {fmt(ch['p_cl_min'])} ({ch['rule']}).\n")
        grid = [1e-12, 1e-8, 1e-6, 1e-4, 1e-2, 1e-1, 1.0]
        rows = []
        for tau in sorted({r["tau_cl_s"] for r in cl["roc"]}):
            for g in grid:
                r = min((r for r in cl["roc"] if r["tau_cl_s"] == tau), key=lambda r: abs(np.log10(r["p_cl_min"]) -
                                                                                          np.log10(g)))
                rows.append([fmt(tau), fmt(r["p_cl_min"]), r["tpr"], r["fpr"], r.get("valid_prior_share")])
        L.append(_table(["τ_cl (s)", "p_cl_min", "TPR", "FPR", "complying with valid prior (share of all)"], rows))
        L.append("")
        L.append(_table(["", "value"], [["TPR at FPR ≤ 0.05 (τ_cl = 0)", cl["tpr_at_fpr_0.05"]],
                                        ["chosen: TPR", ch["tpr"]], ["chosen: FPR", ch["fpr"]],
                                        ["chosen: share of all reports complying with a valid prior",
                                         ch.get("valid_prior_share")],
                                        ["chosen: share of positive classifications with a valid prior",
                                         ch.get("valid_prior_share_of_positive_classifications")]]))
        L.append("")
        ref = cl.get("unlearned_reference")
        if ref:
            L.append(f"Reference: the same classifier with the unlearned FAA-pattern model — TPR at FPR ≤ 0.05 "
                     f"(τ_cl = 0) {fmt(ref['tpr_at_fpr_0.05'])}; at its own chosen point (τ_cl "
                     f"{fmt(ref['chosen']['tau_cl_s'])} s, p_cl_min {fmt(ref['chosen']['p_cl_min'])}) TPR "
                     f"{fmt(ref['chosen']['tpr'])}, FPR {fmt(ref['chosen']['fpr'])} (grey curve of the ROC).\n")
        for name, cap in (("classifier_rates.png", "TPR and FPR vs p_cl_min"), ("classifier_roc.png", "ROC"),
                          ("classifier_valid_prior.png", "valid prior observations")):
            L.append(_img(figs, name, cap))
    return L


def _search_section(metrics: dict, figs: set) -> list[str]:
    """Path search: paths and cost vs p_min (thesis figs. 6-4, 6-5)."""
    L: list[str] = []
    sc = metrics.get("search_cost")
    if sc:
        L.append("## Path search: paths and cost vs p_min (thesis figs. 6-4, 6-5)\n")
        L.append("Per search at the scored reports (true positives, TP with a valid prior observation, and "
                 "false positives), t_max 300 s.\n")
        L.append(_table(["p_min", "states tested (TP)", "states added (TP)", "paths (TP)", "mean path duration (s)",
                         "states tested (TP w/ prior)", "states added (TP w/ prior)", "paths (FP)"],
                        [[fmt(r["p_min"]), r["states_tested"], r["states_added"], r["paths"],
                          r["mean_path_duration_s"], r["with_prior_states_tested"], r["with_prior_states_added"],
                          r["false_positive_paths"]] for r in sc]))
        L.append("")
        L.append(_img(figs, "search_paths.png", "paths vs p_min"))
        L.append(_img(figs, "search_cost.png", "search cost vs p_min"))
    return L


def _prediction_section(metrics: dict, figs: set) -> list[str]:
    """Trajectory prediction: RMS vs look-ahead and its breakdown (thesis §6.1.3)."""
    L: list[str] = []
    pr = metrics.get("prediction")
    if pr:
        la = pr["lookahead_s"]
        L.append("## Trajectory prediction (thesis §6.1.3, figs. 6-6 to 6-8)\n")
        L.append(f"Scored on complying flights classified complying at the chosen operating point: "
                 f"{pr['n_scored']:,} reports of {pr['n_flights']} flights, every {pr['stride']}th report of each "
                 f"flight (report index ≡ 0 mod {pr['stride']}; every report is still processed). Error: "
                 f"{pr['error']}, counted where the flight still exists at t + look-ahead (reports scored at "
                 f"300 s: {pr['n_scored_by_lookahead'][-1]:,}). Where no path reaches p_min the tracker's "
                 f"mode-only propagation is scored. Share of scored reports with at least one path: "
                 + ", ".join(f"p_min {k}: {fmt(v)}" for k, v in pr["intent_share"].items())
                 + f"; unlearned model: {fmt(pr['unlearned_intent_share'])}.\n")
        show = [t for t in (40.0, 60.0, 100.0, 150.0, 200.0, 250.0, 300.0) if t in la]
        names = [("state_only", "state only"), ("mode_only", "mode only"), ("unlearned", "unlearned (FAA), 0.05"),
                 ("learned_pmin_0.01", "learned 0.01"), ("learned_pmin_0.05", "learned 0.05"),
                 ("learned_pmin_0.2", "learned 0.2"), ("learned_most_likely_pmin_0.01", "most likely 0.01"),
                 ("learned_most_likely", "most likely 0.05"), ("learned_most_likely_pmin_0.2", "most likely 0.2")]
        rms = pr["rms_error_m"]
        L.append(_table(["RMS error (m) at look-ahead (s)"] + [fmt(t) for t in show],
                        [[lab] + [_at(rms[k], la, t) for t in show] for k, lab in names if k in rms]))
        L.append("")
        ws = pr.get("window_statements", {})
        L.append(_table(["over the 40–300 s window", "share of look-ahead times"], [[k.replace("_", " "), v]
                                                                                   for k, v in ws.items()]))
        L.append("")
        bd = pr.get("breakdown") or []
        if bd:
            L.append(f"Breakdown of the scored reports at {fmt(pr['breakdown_lookahead_s'])} s look-ahead:\n")
            L.append(_table(["group", "reports", "share", "state only", "mode only", "learned 0.05", "unlearned"],
                            [[r["group"], r["n"], r["share"], r["rms_state_only"], r["rms_mode_only"],
                              r["rms_learned"], r["rms_unlearned"]] for r in bd]))
            L.append("")
        L.extend(_protocols_table(pr))
        lp = pr.get("loop_share") or {}
        if lp.get("paths"):
            L.append(f"Loops: {fmt(lp['share_over_300deg_in_one_segment'])} of the {lp['paths']:,} predicted paths of "
                     f"the scored reports (p_min {fmt(lp['p_min'])}) turn through more than 300° within one "
                     f"segment.\n")
        for name, cap in (("prediction_protocols.png", "the four scoring protocols with the analog curves"),
                          ("prediction_rms.png", "RMS error vs look-ahead"),
                          ("prediction_most_likely.png", "average vs most likely path"),
                          ("prediction_durations.png", "duration of predicted paths")):
            L.append(_img(figs, name, cap))
    return L


def _protocols_table(pr: dict) -> list[str]:
    """The four scoring protocols at 100 / 200 / 300 s: learned, baselines, the analogs and the coverage."""
    prot = pr.get("protocols") or {}
    if not prot:
        return []
    la = pr["lookahead_s"]
    show = [t for t in (100.0, 200.0, 300.0) if t in la]
    keys = [("learned_pmin_0.05", "learned 0.05"), ("learned_pmin_0.2", "learned 0.2"), ("state_only", "state only"),
            ("unlearned", "unlearned"), ("analog_estimated", "analog (est.)"), ("analog_true", "analog (true)")]
    head = ["protocol"] + [f"{lab} {fmt(t)} s" for _, lab in keys for t in show[1:2]] + \
        [f"coverage {fmt(t)} s" for t in show]
    rows = []
    for name, p in prot.items():
        r = p["rms_error_m"]
        rows.append([name] + [_at(r.get(k), la, t) for k, _ in keys for t in show[1:2]]
                    + [_at(p["coverage_by_lookahead"], la, t) for t in show])
    L = ["Scoring protocols (docs/interfaces.md \"Prediction protocols\"; every method of a protocol on exactly "
         "its (report, look-ahead) pairs). The comparison with the thesis uses `thesis_paths`, the thesis's "
         f"protocol as we read it — {THESIS_SCORING_QUOTE}. RMS (m) at 200 s and the coverage (share of the strict "
         "protocol's scored pairs):\n", _table(head, rows), ""]
    for name, p in prot.items():
        L.append(f"- `{name}`: {p['definition']}")
    L.append("")
    return L


def _informed_section(metrics: dict, figs: set) -> list[str]:
    """Informed vs uninformed search (thesis table 6.1)."""
    L: list[str] = []
    inf = metrics.get("informed")
    if inf and inf.get("n_reports"):
        L.append("## Informed vs uninformed search (thesis table 6.1, fig. 6-9)\n")
        L.append(f"Scored reports of flights ending in a full-stop landing ({inf['n_reports']:,} reports, "
                 f"{inf['n_flights']} flights), the landing runway's threshold known as the goal; alg. 6 with the "
                 f"fallback to alg. 5 when it finds no path ({fmt(100 * inf['fallback_share'])}% of the reports), "
                 f"both at p_min 0.05.\n")
        L.append(_table(["search", "mean no. of paths", "mean states sampled", "mean states added", "peak RMS (m)"],
                        [["informed", inf["mean_paths"]["informed"], inf["mean_states_sampled"]["informed"],
                          inf["mean_states_added"]["informed"], inf["peak_rms_m"]["informed"]],
                         ["uninformed", inf["mean_paths"]["uninformed"], inf["mean_states_sampled"]["uninformed"],
                          inf["mean_states_added"]["uninformed"], inf["peak_rms_m"]["uninformed"]],
                         ["thesis informed", 1.64, 75.85, 16.81, "—"], ["thesis uninformed", 5.49, 101.33, 16.67, "—"],
                         ["ratio (ours)", inf["paths_ratio"], inf["states_sampled_ratio"], inf["states_added_ratio"],
                          inf["peak_rms_ratio"]]]))
        L.append("")
        L.append(_img(figs, "informed_rms.png", "informed vs uninformed"))
    return L
