"""Figures and the text table of the mode-detection Monte Carlo
(:func:`hier_intent.learning.experiments.mode_detection.run_mode_detection`; thesis §3.3.6, §3.4.2).

Every ``*_figure`` function returns a :class:`matplotlib.figure.Figure` on an Agg canvas (nothing
is saved); :func:`mode_detection_figures` collects them by file name and :func:`save_figures`
writes them. :func:`format_mode_detection_table` is the plain-text summary.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hier_intent.units import m_to_ft

from .mode_detection import VERTICAL_TRANSITION_BAND_FPM

__all__ = ["mode_detection_figures", "save_figures", "format_mode_detection_table", "turn_detection_figure",
           "turn_change_time_figure", "climb_detection_figure", "climb_change_time_figure", "steady_state_figure",
           "acceleration_figure", "nees_figure", "terminal_figures"]


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _finish(fig):
    fig.tight_layout()
    return fig


def _val(dd: dict, k: str) -> np.ndarray:
    """Curve ``k`` of a detection table {rate: row} (None → NaN)."""
    return np.array([np.nan if v[k] is None else v[k] for v in dd.values()], float)


def mode_detection_figures(res: dict, traces: dict | None = None) -> dict:
    """The figures of :func:`hier_intent.learning.experiments.mode_detection.run_mode_detection`.

    ``turn_detection.png`` (figs. 3-13, 3-9/3-10: probabilities and time to detect), ``turn_change_time_error.png``
    (3-14), ``climb_detection.png`` (3-17, 3-15), ``climb_change_time_error.png`` (3-18),
    ``steady_state_false_positives.png`` (3-19), ``acceleration_false_turn.png`` (3-11); with the
    traces of :func:`hier_intent.learning.experiments.mode_detection.simulate_mode_detection`:
    ``nees.png`` and, with a terminal flight, ``terminal_ground_track.png`` (3-20),
    ``terminal_horizontal_errors.png`` (3-5, 3-7, 3-21 top), ``terminal_vertical_errors.png`` (3-21
    bottom), ``terminal_modes.png`` (3-22).

    Parameters
    ----------
    res : dict
        The Monte Carlo result (``details``, ``imm``).
    traces : dict, optional
        ``nees_trace`` (runs, K), ``nees_t`` (K,) s, ``terminal`` (dict or None).

    Returns
    -------
    dict
        File name → Figure, in the order above.
    """
    d = res["details"]
    figs = {"turn_detection.png": turn_detection_figure(d), "turn_change_time_error.png": turn_change_time_figure(d),
            "climb_detection.png": climb_detection_figure(d),
            "climb_change_time_error.png": climb_change_time_figure(d),
            "steady_state_false_positives.png": steady_state_figure(d),
            "acceleration_false_turn.png": acceleration_figure(d)}
    traces = traces or {}
    if traces.get("nees_trace") is not None:
        figs["nees.png"] = nees_figure(res["imm"], traces["nees_trace"], traces["nees_t"])
    if traces.get("terminal") is not None:
        figs.update(terminal_figures(traces["terminal"]))
    return figs


def save_figures(figs: dict, figures_dir, dpi: int = 110) -> list[str]:
    """Write {file name: Figure} as PNG into ``figures_dir`` (created); returns the names written."""
    out = Path(figures_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, fig in figs.items():
        fig.savefig(out / name, dpi=dpi)
    return list(figs)


def turn_detection_figure(details: dict):
    """Turn start / end / false detection vs turn rate and the time to detect, 50 and 100 kt (figs. 3-13, 3-9/3-10)."""
    d = details
    fig = _figure(figsize=(11, 4))
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for key, col in (("turn_50kt", "C0"), ("turn_100kt", "C1")):
        dd = d[key]
        r = np.array([float(k) for k in dd])
        kt = key.split("_")[1]
        ax1.plot(r, _val(dd, "p_detect_start"), "o-", color=col, label=f"start (CV→CT), {kt}")
        ax1.plot(r, _val(dd, "p_detect_end"), "s--", color=col, mfc="none", label=f"end (CT→CV), {kt}")
        ax1.plot(r, _val(dd, "false_detection_rate"), "x:", color=col, label=f"false, {kt}")
        ax2.plot(r, _val(dd, "detect_delay_s"), "o-", color=col, label=f"time to detect the start, {kt}")
    ax1.set(xlabel="turn rate (°/s)", ylabel="fraction of runs", title="CV–CT–CV turn detection (cf. fig. 3-13)",
            ylim=(-0.03, 1.03))
    ax1.legend(fontsize=7)
    ax2.axhline(10, color="0.5", ls=":", lw=1)
    ax2.set(xlabel="turn rate (°/s)", ylabel="s", title="mean time from the turn start to the MCP")
    ax2.legend(fontsize=7)
    return _finish(fig)


def turn_change_time_figure(details: dict):
    """Turn change-time error vs turn rate (fig. 3-14)."""
    d = details
    fig = _figure(figsize=(6, 4))
    ax = fig.add_subplot(1, 1, 1)
    for key, ls in (("turn_50kt", "-"), ("turn_100kt", "--")):
        dd = d[key]
        r = np.array([float(k) for k in dd])
        kt = key.split("_")[1]
        ax.plot(r, _val(dd, "start_time_abs_error_s"), "o" + ls, color="C0", label=f"start |error|, {kt}")
        ax.plot(r, _val(dd, "end_time_abs_error_s"), "s" + ls, color="C1", label=f"end |error|, {kt}")
    ax.axhline(2.5, color="0.5", ls=":", lw=1)
    ax.set(xlabel="turn rate (°/s)", ylabel="mean |t_change − T| (s), detected runs",
           title="turn change-time error (cf. fig. 3-14)")
    ax.legend(fontsize=7)
    return _finish(fig)


def climb_detection_figure(details: dict):
    """Climb/descent detection vs vertical speed and the time to detect (figs. 3-17, 3-15)."""
    d = details
    dd = d["climb"]
    r = np.array([float(k) for k in dd])
    fig = _figure(figsize=(11, 4))
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    ax1.plot(r, _val(dd, "p_detect_start"), "o-", label="start (CH→CD)")
    ax1.plot(r, _val(dd, "p_detect_end"), "s-", label="end (CD→CH)")
    ax1.plot(r, _val(dd, "false_detection_rate"), "x-", color="C3", label="false")
    ax1.set(xlabel="vertical speed (ft/min)", ylabel="fraction of runs", ylim=(-0.03, 1.03),
            title="CH–CD–CH climb/descent detection (cf. fig. 3-17)")
    ax1.legend(fontsize=7)
    ax2.plot(r, _val(dd, "detect_delay_s"), "o-", label="time to detect the start")
    ax2.axhline(15, color="0.5", ls=":", lw=1)
    ax2.set(xlabel="vertical speed (ft/min)", ylabel="s", title="mean time from the climb start to the MCP")
    ax2.legend(fontsize=7)
    return _finish(fig)


def climb_change_time_figure(details: dict):
    """Climb/descent change-time error vs vertical speed (fig. 3-18)."""
    d = details
    dd = d["climb"]
    r = np.array([float(k) for k in dd])
    fig = _figure(figsize=(6, 4))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(r, _val(dd, "start_time_abs_error_s"), "o-", label="start |error|")
    ax.plot(r, _val(dd, "end_time_abs_error_s"), "s-", label="end |error|")
    ax.axhline(3, color="0.5", ls=":", lw=1)
    ax.axhline(2, color="0.7", ls=":", lw=1)
    ax.set(xlabel="vertical speed (ft/min)", ylabel="mean |t_change − T| (s), detected runs",
           title="climb change-time error (cf. fig. 3-18)")
    ax.legend(fontsize=7)
    return _finish(fig)


def steady_state_figure(details: dict):
    """Steady-state false mode changes per report, CUSUM vs argmax (fig. 3-19)."""
    d = details
    st = d["steady_state"]
    fig = _figure(figsize=(11, 4))
    for i, (plane, unit) in enumerate((("turn", "turn rate (°/s)"), ("climb", "vertical speed (ft/min)"))):
        ax = fig.add_subplot(1, 2, i + 1)
        g = st[plane]
        r = np.array([float(k) for k in g])
        ax.plot(r, _val(g, "cusum"), "o-", label="CUSUM MCP detector")
        ax.plot(r, _val(g, "argmax"), "s--", label="argmax μ (eq. 3.71)")
        ax.axhline(0.03, color="0.5", ls=":", lw=1)
        if plane == "climb":
            ax.axvspan(*VERTICAL_TRANSITION_BAND_FPM, color="0.9", zorder=0, label="transition band")
        ax.set(xlabel=unit, ylabel="false mode changes per report",
               title=f"steady state, {st['duration_s']:.0f} s × {st['runs_per_rate']} runs (cf. fig. 3-19)")
        ax.legend(fontsize=7)
    return _finish(fig)


def acceleration_figure(details: dict):
    """Time to the first false turn under longitudinal acceleration, with and without the turn gate (fig. 3-11)."""
    d = details
    ac = d["acceleration"]
    fig = _figure(figsize=(6, 4))
    ax = fig.add_subplot(1, 1, 1)
    a = np.array([float(k) for k in ac])
    for name, col in (("gate", "C0"), ("no_gate", "C3")):
        lab = "with the turn gate" if name == "gate" else "alg. 1 only (no gate)"
        for stat, mk in (("min_time_s", "o"), ("median_time_s", "s")):
            y = np.array([v["duration_s"] if v[name][stat] is None else v[name][stat] for v in ac.values()])
            seen = np.array([v[name][stat] is not None for v in ac.values()])
            ax.plot(a, y, "-", color=col, lw=0.8, alpha=0.6)
            ax.plot(a[seen], y[seen], mk, color=col, label=f"{stat.split('_')[0]}, {lab}")
            if (~seen).any():
                ax.plot(a[~seen], y[~seen], "^", color=col, mfc="none", ms=9,
                        label=f"none within the run, {lab}" if stat == "min_time_s" else None)
    ax.plot(a, [v["duration_s"] for v in ac.values()], "k:", lw=1, label="run length (50 → 200 kt, ≤ 300 s)")
    ax.axhline(25, color="C3", ls=":", lw=1)
    ax.set(xlabel="longitudinal acceleration (kt/s)", ylabel="time to the first false turn (s)",
           title="longitudinal acceleration (cf. fig. 3-11)")
    ax.legend(fontsize=7)
    return _finish(fig)


def nees_figure(imm: dict, nees_trace: np.ndarray, nees_t: np.ndarray):
    """NEES of the straight-flight runs over time, mean and one run, with the 95% bands (figs. 3-5, 3-7)."""
    im = imm
    fig = _figure(figsize=(7, 4))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(nees_t, nees_trace.mean(axis=0), lw=1, label=f"mean NEES over {nees_trace.shape[0]} runs")
    ax.plot(nees_t, nees_trace[0], lw=0.5, alpha=0.6, label="one run")
    for b, c in ((im["nees_band_single"], "C3"), (im["nees_band_mean"], "C2")):
        if b is not None:
            ax.axhline(b[0], color=c, ls=":", lw=1)
            ax.axhline(b[1], color=c, ls=":", lw=1)
    ax.set(xlabel="t (s)", ylabel="ε = eᵀ P⁻¹ e on [ξ, ξ̇, η, η̇]",
           title=f"NEES, straight flight; single-run 95% band: {im['nees_fraction_inside_95']:.1%} inside")
    ax.legend(fontsize=7)
    return _finish(fig)


def terminal_figures(terminal: dict) -> dict:
    """The IMM on the simulated terminal flight: ground track with the turn-start MCPs (fig. 3-20),
    horizontal and vertical errors with 1σ / 3σ bounds (figs. 3-5, 3-7, 3-21) and the modes (fig. 3-22).

    Returns
    -------
    dict
        File name → Figure.
    """
    from hier_intent.plotting import draw_airport

    figs = {}

    tr, te, fe, ap = terminal["truth"], terminal["estimate"], terminal["errors"], terminal["airport"]
    fig = _figure(figsize=(7, 6))
    ax = fig.add_subplot(1, 1, 1)
    draw_airport(ax, ap, 1000.0)
    ax.plot(tr.east / 1e3, tr.north / 1e3, "k-", lw=1, label="truth")
    ax.plot(te.x_h[:, 0] / 1e3, te.x_h[:, 3] / 1e3, "C0-", lw=0.8, label="IMM estimate")
    starts = [m for m in te.mcps_of("horizontal") if m.kind is not None]
    if starts:
        ax.plot([m.state[0] / 1e3 for m in starts], [m.state[3] / 1e3 for m in starts], "C3^", ms=6,
                label="turn-start MCPs (x̂ at k_c)")
    ax.set(xlabel="east (km)", ylabel="north (km)", aspect="equal", title=f"terminal flight: {tr.operation}")
    ax.legend(fontsize=7, loc="best")
    figs["terminal_ground_track.png"] = _finish(fig)

    def panel(ax, name, label, scale=1.0):
        t, e, sd = fe["t"], fe[name]["err"] * scale, fe[name]["sd"] * scale
        ax.plot(t, e, "k-", lw=0.7, label="error")
        ax.fill_between(t, -sd, sd, color="C0", alpha=0.35, lw=0, label="±1σ")
        ax.plot(t, 3 * sd, "C0:", lw=0.8, label="±3σ")
        ax.plot(t, -3 * sd, "C0:", lw=0.8)
        ax.set(ylabel=label, title=f"{name}: {fe[name]['inside_1sigma']:.0%} inside 1σ, "
                                   f"{fe[name]['inside_3sigma']:.1%} inside 3σ")
        ax.legend(fontsize=6, loc="upper right")

    fig = _figure(figsize=(11, 7))
    for i, (n, lab) in enumerate((("east", "m"), ("north", "m"), ("v_east", "m/s"), ("v_north", "m/s"))):
        panel(fig.add_subplot(2, 2, i + 1), n, lab)
    fig.axes[-1].set_xlabel("t (s)")
    figs["terminal_horizontal_errors.png"] = _finish(fig)
    fig = _figure(figsize=(11, 3.8))
    panel(fig.add_subplot(1, 2, 1), "alt", "ft", scale=m_to_ft(1.0))
    panel(fig.add_subplot(1, 2, 2), "v_up", "ft/min", scale=m_to_ft(1.0) * 60.0)
    figs["terminal_vertical_errors.png"] = _finish(fig)
    fig = _figure(figsize=(11, 7))
    ax = fig.add_subplot(2, 1, 1)
    hd = np.degrees(np.mod(tr.heading, 2 * np.pi))
    ax.plot(tr.t, hd, "k-", lw=1, label="heading (truth)")
    ax2 = ax.twinx()
    ax2.plot(te.t, te.mu_h[:, 1], "C0-", lw=0.6, alpha=0.6, label="μ_CT")
    ax2.set(ylim=(0, 1), ylabel="μ_CT")
    m_h, m_v = tr.modes()
    ax.fill_between(tr.t, 0, 360, where=m_h == 1, color="0.85", step="mid", label="true CT")
    for m in te.mcps_of("horizontal"):
        ax.axvline(m.t_change, color="C3" if m.new_mode == 1 else "C2", lw=1, ls="--")
    ax.plot([], [], "C3--", label="MCP (CT), at k_c")
    ax.plot([], [], "C2--", label="MCP (CV), at k_c")
    ax.set(ylabel="heading (°)", ylim=(0, 360), title="lateral maneuvers (cf. fig. 3-22)")
    ax.legend(fontsize=7, loc="upper left")
    ax = fig.add_subplot(2, 1, 2)
    ax.plot(tr.t, m_to_ft(tr.alt), "k-", lw=1, label="altitude (truth)")
    hi = float(np.max(m_to_ft(tr.alt))) * 1.1 + 10
    ax.fill_between(tr.t, 0, hi, where=m_v == 1, color="0.85", step="mid", label="true CD")
    for m in te.mcps_of("vertical"):
        ax.axvline(m.t_change, color="C3" if m.new_mode == 1 else "C2", lw=1, ls="--")
    ax.plot([], [], "C3--", label="MCP (CD), at k_c")
    ax.plot([], [], "C2--", label="MCP (CH), at k_c")
    ax2 = ax.twinx()
    ax2.plot(te.t, te.mu_v[:, 1], "C0-", lw=0.6, alpha=0.6)
    ax2.set(ylim=(0, 1), ylabel="μ_CD")
    ax.set(xlabel="t (s)", ylabel="altitude (ft)", ylim=(0, hi), title="vertical maneuvers")
    ax.legend(fontsize=7, loc="upper left")
    figs["terminal_modes.png"] = _finish(fig)
    return figs


def format_mode_detection_table(res: dict) -> str:
    """A plain-text summary table of :func:`run_mode_detection`."""
    md, im, d = res["mode_detection"], res["imm"], res["details"]
    f = lambda v, p=2: "   -" if v is None else f"{v:.{p}f}"  # noqa: E731
    lines = [f"Turn detection, CV–CT–CV, 20 s phases, {md['runs_per_rate']} runs per rate "
             "(p = start detection, end, false; errors = mean |t_change − T| on detected runs, s)",
             f"{'°/s':>6} | {'50 kt: p':>9}{'end':>6}{'false':>7}{'err_s':>7}{'err_e':>7}{'delay':>7} | "
             f"{'100 kt: p':>9}{'false':>7}{'err_s':>7}"]
    for k in d["turn_50kt"]:
        a, b = d["turn_50kt"][k], d["turn_100kt"].get(k, {})
        lines.append(f"{k:>6} | {f(a['p_detect_start']):>9}{f(a['p_detect_end']):>6}{f(a['false_detection_rate']):>7}"
                     f"{f(a['start_time_abs_error_s'], 1):>7}{f(a['end_time_abs_error_s'], 1):>7}"
                     f"{f(a['detect_delay_s'], 1):>7} | {f(b.get('p_detect_start')):>9}"
                     f"{f(b.get('false_detection_rate')):>7}{f(b.get('start_time_abs_error_s'), 1):>7}")
    lines.append(f"50% point: {f(md['turn_50pct_point_deg_s'])} °/s at 50 kt, "
                 f"{f(md['turn_50pct_point_deg_s_100kt'])} °/s at 100 kt")
    lines += ["", "Climb/descent detection, CH–CD–CH, 50 kt",
              f"{'ft/min':>6} | {'p':>6}{'end':>6}{'false':>7}{'err_s':>7}{'err_e':>7}{'delay':>7}"]
    for k, a in d["climb"].items():
        lines.append(f"{k:>6} | {f(a['p_detect_start']):>6}{f(a['p_detect_end']):>6}{f(a['false_detection_rate']):>7}"
                     f"{f(a['start_time_abs_error_s'], 1):>7}{f(a['end_time_abs_error_s'], 1):>7}"
                     f"{f(a['detect_delay_s'], 1):>7}")
    st = d["steady_state"]
    lines += ["", f"Steady state: false mode changes per report ({st['duration_s']:.0f} s × {st['runs_per_rate']} "
              "runs per rate, 50 kt)", f"{'°/s':>6} | {'CUSUM':>8}{'argmax':>8}    {'ft/min':>6} | "
              f"{'CUSUM':>8}{'argmax':>8}"]
    tk, ck = list(st["turn"]), list(st["climb"])
    for i in range(max(len(tk), len(ck))):
        left = f"{tk[i]:>6} | {st['turn'][tk[i]]['cusum']:>8.4f}{st['turn'][tk[i]]['argmax']:>8.3f}" \
            if i < len(tk) else " " * 24
        right = ""
        if i < len(ck):
            band = VERTICAL_TRANSITION_BAND_FPM[0] < float(ck[i]) < VERTICAL_TRANSITION_BAND_FPM[1]
            right = f"{ck[i]:>6} | {st['climb'][ck[i]]['cusum']:>8.4f}{st['climb'][ck[i]]['argmax']:>8.3f}" + \
                ("  (transition band)" if band else "")
        lines.append(left + "    " + right)
    ss = md["steady_state_false_positive_rate"]
    lines.append("max: CUSUM h {cusum_horizontal:.4f} v {cusum_vertical:.4f}; argmax h {argmax_horizontal:.3f} "
                 "v {argmax_vertical:.3f}".format(**ss) +
                 (f"; transition band: CUSUM {ss['cusum_vertical_transition_band']:.4f}, argmax "
                  f"{ss['argmax_vertical_transition_band']:.3f}" if "cusum_vertical_transition_band" in ss else ""))
    lv = md["level_flight_false_positive_rate"]
    lines.append(f"level straight flight: CUSUM h {lv['cusum_horizontal']:.4f} v {lv['cusum_vertical']:.4f}; "
                 f"argmax h {lv['argmax_horizontal']:.4f} v {lv['argmax_vertical']:.4f}")
    lines += ["", "Longitudinal acceleration: time to the first false turn (min / median over runs, s; '-' none)"]
    for k, a in d["acceleration"].items():
        g, n = a["gate"], a["no_gate"]
        lines.append(f"{k:>5} kt/s, {a['duration_s']:.0f} s runs: gate {f(g['min_time_s'], 0)} / "
                     f"{f(g['median_time_s'], 0)} ({g['fraction_with_false_turn']:.0%} of runs); no gate "
                     f"{f(n['min_time_s'], 0)} / {f(n['median_time_s'], 0)} ({n['fraction_with_false_turn']:.0%})")
    lines += ["", f"IMM, straight flight ({im['steady_runs']} runs × {im['steady_run_s']:.0f} s, from "
              f"{im['scored_from_s']:.0f} s): position s.d. {im['horizontal_position_sd_m']:.2f} m (filter), "
              f"{im['horizontal_position_rms_error_m']:.2f} m (actual RMS); velocity inside 3σ "
              f"{im['velocity_inside_3sigma']:.2%}; NEES inside the single-run 95% band "
              f"{im['nees_fraction_inside_95']:.1%} (mean NEES {im['mean_nees']:.2f}; averaged over runs inside "
              f"its band {f(im['nees_fraction_inside_95_mean_over_runs'])})"]
    if "terminal_flight" in im:
        tf = im["terminal_flight"]
        lines.append(f"terminal flight ({tf['operation']}, {tf['duration_s']:.0f} s): inside 1σ / 3σ: " +
                     ", ".join(f"{n} {tf[n + '_inside_1sigma']:.0%}/{tf[n + '_inside_3sigma']:.1%}"
                               for n in ("east", "north", "v_east", "v_north", "alt", "v_up")) +
                     f"; NEES in band {tf['nees_fraction_inside_95']:.1%}; {len(tf['mcps'])} MCPs")
    return "\n".join(lines)
