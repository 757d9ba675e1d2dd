"""Figures and the markdown report of ``hier-intent trajair`` (``docs/trajair.md``).

* :func:`protocol_figures` — RMS vs look-ahead, sample windows' predicted paths, the protocol's
  error by look-ahead (matplotlib Figures; the command saves them);
* :func:`targets` — the issue's targets against the measured metrics;
* :func:`report_markdown` — ``OUT/report.md``.
"""

from __future__ import annotations

import numpy as np

from .trajair_protocol import PROTOCOL_K

__all__ = ["new_figure", "protocol_figures", "rms_figure", "predicted_paths_figure", "protocol_error_figure", "targets",
           "report_markdown"]


def new_figure(figsize: tuple[float, float]):
    """A :class:`matplotlib.figure.Figure` on an Agg canvas (no pyplot state, nothing shown)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def protocol_figures(metrics: dict, raw_protocol: dict, airport) -> dict:
    """The figures of a ``hier-intent trajair`` run beside the navigation model's.

    ``error_vs_lookahead.png`` (RMS vs look-ahead, with prediction metrics),
    ``predicted_paths.png`` (six sample windows: observed, flown, the scored paths, constant
    velocity; with protocol windows), ``protocol_error_vs_lookahead.png`` (each path set's
    min-ADE path by look-ahead).

    Parameters
    ----------
    metrics : dict
        The run's metrics (``prediction``, ``trajair_protocol``).
    raw_protocol : dict
        The second result of :func:`hier_intent.learning.experiments.trajair_protocol.trajairnet_protocol`
        (empty: no windows).
    airport : Airport

    Returns
    -------
    dict
        File name → :class:`matplotlib.figure.Figure` (not saved; the caller saves).
    """
    figs = {"error_vs_lookahead.png": rms_figure(metrics),
            "predicted_paths.png": predicted_paths_figure(raw_protocol, airport),
            "protocol_error_vs_lookahead.png": protocol_error_figure(metrics)}
    return {name: fig for name, fig in figs.items() if fig is not None}


def rms_figure(metrics: dict):
    """RMS 3-D error vs look-ahead of each method (None without prediction metrics)."""
    pm = metrics.get("prediction")
    if not pm:
        return None
    fig = new_figure((7, 4.5))
    ax = fig.subplots()
    la = np.asarray(pm["lookahead_s"])
    for k, lab in (("state_only", "state only"), ("mode_only", "mode only"),
                   ("learned_pmin_0.05", "learned, p_min 0.05"), ("learned_most_likely", "learned, most likely"),
                   ("unlearned", "FAA pattern (unlearned)")):
        v = pm["rms_error_m"].get(k)
        if v is not None:
            ax.plot(la, np.array(v, float) / 1000.0, label=lab)
    ax.set_xlabel("look-ahead (s)")
    ax.set_ylabel("RMS 3-D error (km)")
    ax.set_title("TrajAir test: RMS error vs look-ahead")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def predicted_paths_figure(raw_protocol: dict, airport):
    """Six sample protocol windows: observed, flown, the scored paths and constant velocity (None without windows)."""
    from hier_intent.plotting import draw_airport

    if not raw_protocol:
        return None
    w, obs, fut, cv, pr = (raw_protocol[k] for k in ("windows", "obs", "fut", "cv", "paths"))
    have = np.sort(pr["window"].unique())
    pick = list(have[np.linspace(0, len(have) - 1, min(6, len(have))).astype(int)]) if len(have) else []
    colour = {"intent": "tab:blue", "faa": "tab:purple", "mode_only": "tab:orange"}
    fig = new_figure((13, 8))
    axes = fig.subplots(2, 3)
    for ax, i in zip(axes.ravel(), pick):
        draw_airport(ax, airport, 1000.0, patterns=False)
        g = pr[pr["window"] == i].sort_values(["path_probability", "path", "lookahead_s"],
                                              ascending=[False, True, True])
        for j, (p, h) in enumerate(g.groupby("path", sort=False)):
            if j >= PROTOCOL_K:
                break
            h = h.sort_values("lookahead_s")
            sname = str(h["source"].iloc[0])
            group = {"intent": "intent", "faa": "FAA pattern", "mode_only": "mode-only"}.get(sname, "manoeuvre")
            ax.plot(np.r_[obs[i, -1, 0], h["east_m"]] / 1000, np.r_[obs[i, -1, 1], h["north_m"]] / 1000, "-",
                    color=colour.get(sname, "tab:gray"),
                    alpha=0.4 + 0.6 * min(1.0, float(h["path_probability"].iloc[0])),
                    label=f"predicted: {group}")
        ax.plot(obs[i, :, 0] / 1000, obs[i, :, 1] / 1000, "k-", lw=2, label="observed 11 s")
        ax.plot(np.r_[obs[i, -1, 0], fut[i, :, 0]] / 1000, np.r_[obs[i, -1, 1], fut[i, :, 1]] / 1000, "g.-",
                label="flown")
        ax.plot(np.r_[obs[i, -1, 0], cv[i, :, 0]] / 1000, np.r_[obs[i, -1, 1], cv[i, :, 1]] / 1000, "r--",
                label="constant velocity")
        ax.set_aspect("equal")
        ax.set_xlabel("east (km)", fontsize=8)
        ax.set_ylabel("north (km)", fontsize=8)
        ax.set_title(f"window {i}", fontsize=9)
    for ax in axes.ravel()[len(pick):]:
        ax.axis("off")
    for ax in axes.ravel()[:len(pick)]:
        hd, lb = ax.get_legend_handles_labels()
        u = dict(zip(lb, hd))
        ax.legend(u.values(), u.keys(), fontsize=6)
    fig.suptitle(f"TrajAir test windows: the {PROTOCOL_K} scored paths ({pr['source_set'].iloc[0]} set; "
                 "blue intent, "
                 "purple FAA pattern, orange mode-only, grey manoeuvres) vs what was flown")
    fig.tight_layout()
    return fig


def protocol_error_figure(metrics: dict):
    """Mean 3-D error by look-ahead of each path set's min-ADE path (None without protocol windows)."""
    tp = metrics.get("trajair_protocol", {})
    pl = tp.get("per_lookahead_km")
    if not pl:
        return None
    fig = new_figure((7, 4.5))
    ax = fig.subplots()
    for k, lab in (("constant_velocity", "constant velocity"),
                   ("most_probable_best_ade_path",
                    f"{PROTOCOL_K} most probable intent paths, tracker (min-ADE path)"),
                   ("most_probable_distinct_best_ade_path",
                    f"{PROTOCOL_K} most probable distinct paths, mixture (min-ADE path)"),
                   ("coverage_best_ade_path", f"{PROTOCOL_K} paths chosen for coverage (min-ADE path)")):
        if k in pl:
            ax.plot(pl["lookahead_s"], pl[k], "o-", label=lab)
    ax.set_xlabel("look-ahead (s)")
    ax.set_ylabel("mean 3-D error (km)")
    ax.set_title("TrajAirNet protocol on the test windows")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _fmt(v, d=3):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"


def targets(m: dict) -> list[dict]:
    """The issue's targets (issue 7, "Must show") against the measured metrics: one dict per
    target, ``name``, ``value``, ``target``, ``met`` (bool, or None when not measurable)."""
    tp = m.get("trajair_protocol", {})
    rms = m.get("prediction", {}).get("rms_error_m", {})
    la = np.asarray(m.get("prediction", {}).get("lookahead_s", []), float)
    fin = lambda v: v is not None and np.isfinite(v)  # noqa: E731
    ade, fde = tp.get("minADE5_km"), tp.get("minFDE5_km")
    cvf = tp.get("constant_velocity_FDE_km")
    ratio = cvf / fde if fin(cvf) and fin(fde) and fde > 0 else None
    out = [{"name": "minADE5 (km)", "value": ade, "target": "≤ 0.70 (TrajAirNet, 7days1)",
            "met": bool(ade <= 0.70) if fin(ade) else None},
           {"name": "constant velocity FDE / minFDE5 at 120 s", "value": ratio, "target": "≥ 2",
            "met": bool(ratio >= 2.0) if ratio is not None else None}]
    if "learned_pmin_0.05" in rms and "state_only" in rms and la.size:
        sel = la > 60.0
        lr, so = np.asarray(rms["learned_pmin_0.05"], float)[sel], np.asarray(rms["state_only"], float)[sel]
        ok = np.isfinite(lr) & np.isfinite(so)
        out.append({"name": "RMS: learned (p_min 0.05) < state-only at every look-ahead > 60 s",
                    "value": float(np.mean(lr[ok] < so[ok])) if ok.any() else None, "target": "share 1.0",
                    "met": bool(np.all(lr[ok] < so[ok])) if ok.any() else None})
    if "learned_pmin_0.05" in rms and "unlearned" in rms and la.size:
        sel = la > 60.0
        lr, un = np.asarray(rms["learned_pmin_0.05"], float)[sel], np.asarray(rms["unlearned"], float)[sel]
        ok = np.isfinite(lr) & np.isfinite(un)
        out.append({"name": "RMS: learned (p_min 0.05) < FAA pattern (unlearned) at every look-ahead > 60 s",
                    "value": float(np.mean(lr[ok] < un[ok])) if ok.any() else None,
                    "target": "share 1.0 (not an issue target)",
                    "met": bool(np.all(lr[ok] < un[ok])) if ok.any() else None})
    rw = m.get("runway_from_wind_accuracy")
    out.append({"name": "runway_from_wind_accuracy", "value": rw, "target": "≥ 0.9",
                "met": bool(rw >= 0.9) if fin(rw) else None})
    return out + targets_22(m)


def targets_22(m: dict) -> list[dict]:
    """Issue 22's targets on 7days1 test (item 4): as :func:`targets`."""
    tp = m.get("trajair_protocol", {})
    fin = lambda v: v is not None and np.isfinite(v)  # noqa: E731
    ade, fde = tp.get("minADE5_km"), tp.get("minFDE5_km")
    intent = tp.get("ablation", {}).get("intent", {}).get("minADE5_km")
    loop = tp.get("loops", {}).get("most_probable_distinct", {}).get("share")
    out = [{"name": "minADE5 (km), issue 22", "value": ade, "target": "≤ 0.55", "met": bool(ade <= 0.55) if fin(ade)
            else None},
           {"name": "minFDE5 (km), issue 22", "value": fde, "target": "≤ 1.0", "met": bool(fde <= 1.0) if fin(fde)
            else None},
           {"name": "intent paths alone: minADE5 (km) of the intent-only candidate set", "value": intent,
            "target": "≤ 0.70", "met": bool(intent <= 0.70) if fin(intent) else None},
           {"name": "share of headline paths turning > 300° (%)", "value": None if loop is None else 100.0 * loop,
            "target": "< 1", "met": bool(loop < 0.01) if fin(loop) else None}]
    rms = m.get("prediction", {}).get("rms_error_m", {}).get("learned_pmin_0.05")
    la = list(m.get("prediction", {}).get("lookahead_s", []))
    v300 = rms[la.index(300.0)] if rms is not None and 300.0 in la else None
    out.append({"name": "RMS learned (p_min 0.05) at 300 s (m)", "value": v300, "target": "< 4,536 (issue 22)",
                "met": bool(v300 < 4536.0) if fin(v300) else None})
    return out


def report_markdown(data, m: dict, figs: list[str], seconds: float) -> str:
    """The markdown report of a ``hier-intent trajair`` run (``OUT/report.md``).

    Parameters
    ----------
    data : path
        The split directory (named in the report).
    m : dict
        The run's metrics (:func:`hier_intent.learning.experiments.trajair.run_trajair`).
    figs : list of str
        Figure file names under ``figures/``.
    seconds : float
        Run time, s.
    """
    tp = m.get("trajair_protocol", {})
    rc = m.get("runway_conditioned")
    lines = _summary_lines(data, m, seconds) + _protocol_lines(tp) + ablation_lines(tp)
    if rc:
        lines += _conditioned_lines(tp, rc)
    if m.get("prediction", {}):
        lines += _rms_lines(m["prediction"], rc)
    if m.get("classifier", {}):
        lines += _classifier_lines(m["classifier"], m)
    lines += ["## Figures", ""] + [f"![{f}](figures/{f})" for f in figs] + [""]
    return "\n".join(lines)


def _summary_lines(data, m: dict, seconds: float) -> list[str]:
    """Title, data credit, the issue's targets, noise, navigation model, runway from the wind; the protocol table's head."""
    cl = m.get("classifier", {})
    rt = m["runway"]["test"]
    word = {True: "**met**", False: "**MISSED**", None: "not measurable here"}
    lines = [
        "# hier-intent on TrajAir (KBTP)", "",
        f"Data: `{data}` (learn on `train/`, evaluate on `test/`). Run time {seconds:.0f} s.", "",
        "Data credit: TrajAir dataset, AirLab, Carnegie Mellon University — J. Patrikar, B. Moon, J. Oh, "
        "S. Scherer, \"Predicting Like A Pilot: Dataset and Method to Predict Socially-Aware Aircraft "
        "Trajectories in Non-Towered Terminal Airspace\", ICRA 2022. Licence CC BY 4.0, DOI 10.1184/R1/14866251.", "",
        "## Targets (issues 7 and 22)", "", "| target | measured | required | |", "|---|---|---|---|"]
    for t in targets(m):
        lines.append(f"| {t['name']} | {_fmt(t['value'])} | {t['target']} | {word[t['met']]} |")
    ccl = cl.get("tpr_at_fpr_0.05")
    lines += ["", f"Classifier (not a numeric target): TPR at FPR ≤ 0.05 = {_fmt(ccl)} — poor separation of "
              "transits from pattern traffic (see below).", "",
              "## Measurement noise (fitted to the resampled positions)", "",
              f"σ from second differences of 1-s positions (var Δ²x = 6σ², top 1% trimmed): "
              f"east {_fmt(m['noise']['east_m'], 2)} m, north {_fmt(m['noise']['north_m'], 2)} m, "
              f"altitude {_fmt(m['noise']['alt_m'], 2)} m; estimator σ_p = "
              f"{_fmt(m['noise']['estimator_sd_h_m'], 2)} m, "
              f"σ_z = {_fmt(m['noise']['estimator_sd_v_m'], 2)} m.", "",
              "## Navigation model", "",
              f"{m['navigation_model']['n_states']} states, branching factor "
              f"{_fmt(m['navigation_model']['branching_factor'], 2)}, from {m['data']['train_flights']} "
              "train flights.", "",
              "## Runway in use from the wind", "",
              f"`runway_from_wind_accuracy` = {_fmt(m['runway_from_wind_accuracy'])} on {rt['n_flights']} test "
              f"flights with a take-off/landing roll. Rule: into the day's first non-calm wind, then kept until the "
              f"tailwind exceeds {_fmt(rt.get('tailwind_limit_mps'), 2)} m/s (5 kt, ICAO Doc 4444 7.2.2); calm "
              f"before that → {rt['calm_runway']}. Windy flights {_fmt(rt['accuracy_windy'])}, calm ({rt['n_calm']}) "
              f"{_fmt(rt['accuracy_calm'])}, light wind ≤ 5 kt ({rt.get('n_light_wind')}) "
              f"{_fmt(rt.get('accuracy_light_wind'))}, stronger ({rt.get('n_strong_wind')}) "
              f"{_fmt(rt.get('accuracy_strong_wind'))}. Without persistence (each flight's own wind, calm → "
              f"{rt['calm_runway']}): {_fmt(rt.get('accuracy_no_persistence'))}. Train split "
              f"{_fmt(m['runway']['train']['accuracy'])}. Sensitivity to the tailwind limit (m/s → test / train "
              "accuracy; not used to choose it): " + ", ".join(
                  f"{k}: {_fmt(v)} / {_fmt(m['runway']['train'].get('accuracy_by_tailwind_limit', {}).get(k))}"
                  for k, v in rt.get("accuracy_by_tailwind_limit", {}).items()) + ".", "",
              "## TrajAirNet protocol (observe 11 s, predict 120 s at 10 s, 3-D km, best of 5)", "",
              "| path set | minADE5 (km) | minFDE5 (km) |", "|---|---|---|"]
    return lines


def _protocol_lines(tp: dict) -> list[str]:
    """The TrajAirNet protocol's path sets (table rows), the candidate pool, the resolution, errors by look-ahead and the breakdowns."""
    lines: list[str] = []
    head = {"most_probable_distinct": "", "coverage": ""}
    if tp.get("path_set") in head:
        head[tp["path_set"]] = " (**headline**)"
    if "most_probable_distinct" in tp:
        dd = tp["most_probable_distinct"]
        lines.append(f"| 5 most probable distinct paths of the predictive mixture (resolution "
                     f"{dd['resolution_m']:g} m){head['most_probable_distinct']} | {_fmt(dd['minADE5_km'])} | "
                     f"{_fmt(dd['minFDE5_km'])} |")
        z0 = dd["at_resolution_0"]
        lines.append(f"| 5 most probable candidates of the mixture (no merging, d = 0) | {_fmt(z0['minADE5_km'])} | "
                     f"{_fmt(z0['minFDE5_km'])} |")
    if "coverage" in tp:
        c = tp["coverage"]
        lines.append(f"| 5 paths chosen for coverage from the mixture (weighted K-medoids; not \"most probable\")"
                     f"{head['coverage']} | {_fmt(c['minADE5_km'])} | {_fmt(c['minFDE5_km'])} |")
    if "most_probable" in tp:
        mp = tp["most_probable"]
        lines.append(f"| 5 most probable intent paths of the learned model's tracker alone (p_min {mp['p_min']:g}) | "
                     f"{_fmt(mp['minADE5_km'])} | {_fmt(mp['minFDE5_km'])} |")
    if "streaming" in tp:
        s_ = tp["streaming"]
        lines.append(f"| most probable, tracker streamed over the whole flight (not the protocol's input; "
                     f"{s_['n_windows']} windows) | {_fmt(s_['minADE5_km'])} | {_fmt(s_['minFDE5_km'])} |")
    lines += [f"| constant velocity | {_fmt(tp.get('constant_velocity_ADE_km'))} | "
              f"{_fmt(tp.get('constant_velocity_FDE_km'))} |", "",
              f"{tp.get('n_windows', 0)} windows (start every {tp.get('window_stride_s', 1)} s). "
              "TrajAirNet's published 7days1 minADE5 ≈ 0.70 km.", ""]
    if "coverage" in tp:
        c = tp["coverage"]
        sw = c["source_weights"]
        lines += [f"Candidate pool: {c['mean_candidates']:.1f} paths per window on average (intent p_min "
                  f"{c['pool_p_min']:g}, FAA pattern, mode-only, manoeuvres); source weights π fitted by EM on "
                  f"{sw['n_windows']} training windows: " + ", ".join(f"{k} {v:.3f}" for k, v in sw["pi"].items()) +
                  ". Share of the coverage set's paths by source: " +
                  ", ".join(f"{k} {v:.2f}" for k, v in c["selected_source_share"].items()) + ".", ""]
    if "most_probable_distinct" in tp:
        dd = tp["most_probable_distinct"]
        ch_ = dd["source_weights"].get("resolution_choice_minADE_km", {})
        lines += [f"Most probable distinct paths: candidates closer than d (mean 3-D separation over the 12 points) "
                  f"are one path whose probability is their summed mixture weight; the 5 of largest probability are "
                  f"scored (each the most probable candidate it merges). d = {dd['resolution_m']:g} m, chosen on the "
                  "training windows (2-fold cross-fitting over flights; minADE5 km by d: " +
                  ", ".join(f"{k} m {v:.3f}" for k, v in ch_.items()) + "). The 5 paths hold "
                  f"{dd['mean_probability_of_the_k_paths']:.2f} of the mixture's probability on average "
                  f"({dd['at_resolution_0']['mean_probability_of_the_k_paths']:.2f} without merging), "
                  f"{dd['mean_candidates_merged']:.1f} candidates each. Share by source: " +
                  ", ".join(f"{k} {v:.2f}" for k, v in dd["selected_source_share"].items()) + ".", ""]
    pl = tp.get("per_lookahead_km")
    if pl:
        keys = [k for k in ("constant_velocity", "most_probable_best_ade_path", "most_probable_distinct_best_ade_path",
                            "coverage_best_ade_path") if k in pl]
        lines += ["Mean 3-D error (km) by look-ahead (the min-ADE path of each set):", "",
                  "| look-ahead (s) | " + " | ".join(f"{v:g}" for v in pl["lookahead_s"]) + " |",
                  "|---|" + "---|" * len(pl["lookahead_s"])]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(_fmt(v) for v in pl[k]) + " |")
        lines.append("")
    for name, tab in tp.get("breakdown_km", {}).items():
        cols = list(next(iter(tab.values())).keys()) if tab else []
        lines += [f"Breakdown by {name} (km):", "", "| " + name + " | " + " | ".join(cols) + " |",
                  "|---|" + "---|" * len(cols)]
        for key, row in tab.items():
            lines.append(f"| {key} | " + " | ".join(str(int(row[c_])) if c_ == "n_windows" else _fmt(row[c_])
                                                     for c_ in cols) + " |")
        lines.append("")
    return lines


#: Row names of the ablation table (issue 22, item 1).
ABLATION_LABELS = {"intent": "intent paths only", "intent+faa": "+ FAA pattern", "intent+mode_only": "+ mode-only",
                   "intent+primitives": "+ manoeuvre primitives", "intent+faa+mode_only": "+ FAA pattern + mode-only",
                   "all": "all (the headline)"}
#: Operations of the per-regime columns.
ABLATION_OPERATIONS = ("pattern", "arrival", "departure", "transit", "ground")


def ablation_lines(tp: dict) -> list[str]:
    """The ablation table (issue 22, item 1): the headline's 5 most probable distinct paths drawn
    from each candidate set, overall and per operation (km), and the loop shares (item 3)."""
    ab = tp.get("ablation")
    lines: list[str] = []
    if ab:
        lines += ["## Ablation: what each candidate source contributes", "",
                  "The 5 most probable distinct paths of the mixture drawn from each candidate set (weights and "
                  "resolution d refitted on the training windows for each set, as for the headline). minADE5 / "
                  "minFDE5 km; per operation minADE5 km.", "",
                  "| candidate set | d (m) | minADE5 | minFDE5 | " + " | ".join(ABLATION_OPERATIONS) + " |",
                  "|---|---|---|---|" + "---|" * len(ABLATION_OPERATIONS)]
        for name, e in ab.items():
            ops = e.get("by_operation", {})
            lines.append(f"| {ABLATION_LABELS.get(name, name)} | {e['resolution_m']:g} | {_fmt(e['minADE5_km'])} | "
                         f"{_fmt(e['minFDE5_km'])} | " +
                         " | ".join(_fmt(ops.get(o, {}).get("minADE5_km")) for o in ABLATION_OPERATIONS) + " |")
        lines.append("")
    lp = tp.get("loops")
    if lp:
        names = {"most_probable_distinct": "headline paths (5 most probable distinct)",
                 "tracker_most_probable_intent": "the tracker's 5 most probable intent paths",
                 "intent_candidates": "intent candidates of the pool (p_min 0.01)",
                 "flown_test": "flown (test windows)", "flown_train": "flown (training windows)"}
        lines += [f"Paths turning more than {lp['threshold_deg']:g}° over {lp['over']}:", "",
                  "| paths | share | paths counted |", "|---|---|---|"]
        for k, lab in names.items():
            if k in lp:
                lines.append(f"| {lab} | {_fmt(100.0 * lp[k]['share'], 2)} % | {lp[k]['n_paths']} |")
        lines.append("")
    return lines


def _conditioned_lines(tp: dict, rc: dict) -> list[str]:
    """With vs without the runway-configuration prior (empty without a conditioned run)."""
    lines: list[str] = []
    if rc:
        t2 = rc["trajair_protocol"]
        lines += ["### With vs without the runway-configuration prior (wind → model per configuration)", "",
                  f"Train flights per configuration {rc['train_flights']}, test {rc['test_flights']}; each test "
                  "flight uses the navigation model (and FAA-pattern candidates) of the runway its wind predicts.", "",
                  "| | minADE5 (km) | minFDE5 (km) | coverage: minADE5 | minFDE5 | tracker's most probable 5: "
                  "minADE5 | minFDE5 | windows |",
                  "|---|---|---|---|---|---|---|---|",
                  f"| without (one model) | {_fmt(tp.get('minADE5_km'))} | {_fmt(tp.get('minFDE5_km'))} | "
                  f"{_fmt(tp.get('coverage_minADE5_km'))} | {_fmt(tp.get('coverage_minFDE5_km'))} | "
                  f"{_fmt(tp.get('most_probable', {}).get('minADE5_km'))} | "
                  f"{_fmt(tp.get('most_probable', {}).get('minFDE5_km'))} | {tp.get('n_windows')} |",
                  f"| with (per configuration) | {_fmt(t2['minADE5_km'])} | {_fmt(t2['minFDE5_km'])} | "
                  f"{_fmt(t2.get('coverage_minADE5_km'))} | {_fmt(t2.get('coverage_minFDE5_km'))} | "
                  f"{_fmt(t2.get('most_probable_minADE5_km'))} | {_fmt(t2.get('most_probable_minFDE5_km'))} | "
                  f"{t2['n_windows']} |", f"Headline path set: {tp.get('path_set')}.", ""]
    return lines


def _rms_lines(pm: dict, rc: dict | None) -> list[str]:
    """RMS 3-D error vs look-ahead (empty without prediction metrics)."""
    lines: list[str] = []
    if pm:
        la = pm["lookahead_s"]
        sel = [i for i, v in enumerate(la) if v in (0, 30, 60, 120, 180, 240, 300)]
        lines += ["## RMS 3-D error vs look-ahead (m), complying test reports classified complying", "",
                  "| look-ahead (s) | " + " | ".join(str(int(la[i])) for i in sel) + " |",
                  "|---|" + "---|" * len(sel)]
        for k in ("state_only", "mode_only", "learned_pmin_0.05", "learned_most_likely", "unlearned"):
            v = pm["rms_error_m"].get(k)
            if v is not None:
                lines.append(f"| {k} | " + " | ".join(_fmt(v[i], 0) for i in sel) + " |")
        if rc and rc["prediction"]["lookahead_s"] == la:
            for k in ("learned_pmin_0.05", "learned_most_likely"):
                v = rc["prediction"]["rms_error_m"].get(k)
                lines.append(f"| {k}, runway-conditioned | " + " | ".join(_fmt(v[i], 0) for i in sel) + " |")
        lines += ["", f"Scored: {pm['n_scored']} reports of {pm['n_flights']} flights (every {pm['stride']}-th "
                  "report; long look-aheads on the longer flights only). `unlearned` = the FAA-pattern model.", ""]
    return lines


def _classifier_lines(cl: dict, m: dict) -> list[str]:
    """The classifier against the derived labels (empty without classifier metrics)."""
    lines: list[str] = []
    if cl:
        ch = cl["chosen"]
        lines += ["## Classifier against the derived labels", "",
                  f"Labels: {m['labels']['test']}. Positive = pattern/arrival/departure, negative = transit; "
                  "ground-only tracks excluded.", "",
                  f"TPR at FPR ≤ 0.05 (τ_cl = 0): {_fmt(cl['tpr_at_fpr_0.05'])}; chosen p_cl_min "
                  f"{ch['p_cl_min']:g}, τ_cl {ch['tau_cl_s']:g} s: TPR {_fmt(ch['tpr'])}, FPR {_fmt(ch['fpr'])} "
                  f"({ch['rule']}); at p_cl_min 1e-4, τ 0: TPR {_fmt(cl['at_p_cl_min_1e-4_tau_0']['tpr'])}, "
                  f"FPR {_fmt(cl['at_p_cl_min_1e-4_tau_0']['fpr'])}.", ""]
    return lines
