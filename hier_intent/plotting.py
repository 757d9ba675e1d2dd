"""Figures of flights: ground track (with runway and traffic pattern) and altitude profile.

Matplotlib with the Agg canvas (no display, no pyplot global state). SI inside; the axes show
km or NM and feet, converted through :mod:`hier_intent.units`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from .airports import Airport, load_airport
from .io import tracks_from_reports
from .units import NM, m_to_ft

__all__ = ["plot_flights", "draw_airport", "plot_navigation_model", "KIND_COLORS"]

_PATTERN_ORDER = ("threshold", "departure_end", "crosswind_turn", "downwind_start", "downwind_mid",
                  "base_turn", "final_turn", "threshold")
_UNITS = {"km": 1000.0, "NM": NM}


def draw_airport(ax, airport: Airport, scale_m: float = 1000.0, patterns: bool = True,
                 airspace: bool = False) -> None:
    """Draw the runways, the standard traffic pattern of each runway end and the airspace.

    Parameters
    ----------
    ax : matplotlib Axes
    airport : Airport
    scale_m : float, m per axis unit (1000 for km, 1852 for NM)
    patterns : bool
        Draw each end's rectangular pattern (``RunwayEnd.pattern_points``) and label its
        downwind leg with the runway end and pattern side.
    airspace : bool
        Draw the airspace cylinder's boundary.
    """
    styles = ("--", ":")
    for r in airport.runways:
        a, b = r.ends[0].threshold / scale_m, r.ends[1].threshold / scale_m
        ax.plot([a[0], b[0]], [a[1], b[1]], color="k", lw=4, solid_capstyle="butt", zorder=5,
                label=f"runway {r.name}")
        for e in r.ends:
            p = e.threshold / scale_m
            ax.annotate(e.name, p, xytext=(-e.direction) * 14, textcoords="offset points",
                        ha="center", va="center", fontsize=8, weight="bold", zorder=6)
    if patterns:
        for i, e in enumerate(airport.runway_ends):
            pts = e.pattern_points(airport.pattern_offset_m, airport.pattern_altitude_m)
            xy = np.array([pts[k][:2] for k in _PATTERN_ORDER]) / scale_m
            ax.plot(xy[:, 0], xy[:, 1], color="0.45", lw=1.0, ls=styles[i % 2], zorder=2,
                    label=f"pattern {e.name} ({e.pattern_side})")
            mid = pts["downwind_mid"][:2] / scale_m
            ax.annotate(f"{e.name} downwind", mid, fontsize=7, color="0.35", ha="center",
                        va="bottom", xytext=(0, 2), textcoords="offset points", zorder=2)
    if airspace:
        ax.add_patch(Circle((0.0, 0.0), airport.airspace_radius_m / scale_m, fill=False,
                            color="0.7", lw=0.8, ls="-."))


def plot_flights(reports: pd.DataFrame, airport, flight_ids=None, truth: pd.DataFrame | None = None,
                 path="flights.png", max_flights: int = 12, distance_unit: str = "km",
                 title: str | None = None, dpi: int = 120) -> Path:
    """Ground tracks and altitude profiles of flights, written to a PNG.

    Parameters
    ----------
    reports : DataFrame
        Reports table (``hier_intent.io.REPORT_COLUMNS``).
    airport : Airport or str
    flight_ids : sequence of str, optional
        Flights to draw (default: the first ``max_flights`` in the table).
    truth : DataFrame, optional
        Truth table (flight_id, t, east_m, north_m, alt_m); drawn as thin black lines.
    path : path-like
        Output PNG.
    max_flights : int
        At most this many flights (a ``flight_ids`` list longer than this is cut, in order).
    distance_unit : {"km", "NM"}
    title : str, optional
    dpi : int

    Returns
    -------
    Path
        The written file.
    """
    ap = load_airport(airport) if isinstance(airport, str) else airport
    if distance_unit not in _UNITS:
        raise ValueError(f"distance_unit must be one of {sorted(_UNITS)}, got {distance_unit!r}")
    if max_flights < 1:
        raise ValueError(f"max_flights must be >= 1, got {max_flights}")
    scale = _UNITS[distance_unit]
    all_ids = list(pd.unique(reports["flight_id"]))
    if flight_ids is None:
        ids = all_ids[:max_flights]
    else:
        ids = [str(f) for f in flight_ids]
        missing = sorted(set(ids) - set(all_ids))
        if missing:
            raise ValueError(f"flights not in the reports: {missing[:5]}")
        ids = ids[:max_flights]
    if not ids:
        raise ValueError("no flights to plot")
    sel = reports[reports["flight_id"].isin(ids)]
    tracks = {tr.flight_id: tr for tr in tracks_from_reports(sel)}
    truth_tracks = {}
    if truth is not None:
        tsel = truth[truth["flight_id"].isin(ids)]
        for fid, g in tsel.groupby("flight_id", sort=False):
            g = g.sort_values("t")
            truth_tracks[str(fid)] = g

    fig = Figure(figsize=(13.0, 6.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax_g, ax_a = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.15, 1.0]})
    cmap = colormaps["tab20" if len(ids) > 10 else "tab10"]
    colors = [cmap(i % cmap.N) for i in range(len(ids))]

    draw_airport(ax_g, ap, scale_m=scale)
    for c, fid in zip(colors, ids):
        tr = tracks[fid]
        lab = fid if len(ids) <= 12 else None
        ax_g.plot(tr.east / scale, tr.north / scale, color=c, lw=1.1, label=lab, zorder=3)
        ax_g.plot(tr.east[0] / scale, tr.north[0] / scale, "o", color=c, ms=4, zorder=4)
        tmin = (tr.t - tr.t[0]) / 60.0
        ax_a.plot(tmin, m_to_ft(tr.alt), color=c, lw=1.1, label=lab)
        if fid in truth_tracks:
            g = truth_tracks[fid]
            ax_g.plot(g["east_m"].to_numpy() / scale, g["north_m"].to_numpy() / scale,
                      color="k", lw=0.6, ls="-", alpha=0.7, zorder=3)
            ax_a.plot((g["t"].to_numpy(float) - tr.t[0]) / 60.0, m_to_ft(g["alt_m"].to_numpy()),
                      color="k", lw=0.6, alpha=0.7)
    if truth_tracks:
        ax_g.plot([], [], color="k", lw=0.6, label="truth")

    style_track_axes(ax_g, ax_a, ap, distance_unit, legend_ncol=2 if len(ids) > 6 else 1)
    fig.suptitle(title or f"{ap.name}: {len(ids)} flight{'s' if len(ids) != 1 else ''}")
    return save_png(fig, path)


def style_track_axes(ax_g, ax_a, ap, distance_unit: str = "km", *, legend_ncol: int = 1,
                     altitude_label: str = "altitude above the field (ft)") -> None:
    """Labels, grid and legend of a ground-track panel and an altitude-profile panel (pattern altitude dashed)."""
    ax_g.set_aspect("equal", adjustable="datalim")
    ax_g.set_xlabel(f"east ({distance_unit})")
    ax_g.set_ylabel(f"north ({distance_unit})")
    ax_g.set_title("ground track (dot: first report)")
    ax_g.grid(True, lw=0.3, alpha=0.5)
    ax_g.legend(fontsize=7, loc="best", ncol=legend_ncol)
    pa_ft = float(m_to_ft(ap.pattern_altitude_m))
    ax_a.axhline(pa_ft, color="0.45", ls="--", lw=0.8)
    ax_a.annotate(f"pattern altitude {pa_ft:.0f} ft", (0.0, pa_ft), xycoords=("axes fraction", "data"),
                  xytext=(3, 2), textcoords="offset points", fontsize=7, color="0.35")
    ax_a.axhline(0.0, color="k", lw=0.8)
    ax_a.set_xlabel("time since the flight's first report (min)")
    ax_a.set_ylabel(altitude_label)
    ax_a.set_title("altitude profile")
    ax_a.grid(True, lw=0.3, alpha=0.5)


def save_png(fig, path) -> Path:
    """Write ``fig`` as PNG to ``path`` (parent directories created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


# --------------------------------------------------------------------------------------------
# Navigation model (thesis figures 4-3 / 4-4)
# --------------------------------------------------------------------------------------------

#: Colours of the navigation-state kinds (keys: TCPKind values).
KIND_COLORS = {"CV->CT": "tab:blue", "CH->CD": "tab:red", "CD->CH": "tab:green", "goal": "k"}
_KIND_LABELS = {"CV->CT": "turn start (CV→CT)", "CH->CD": "climb/descent start (CH→CD)",
                "CD->CH": "level-off (CD→CH)", "goal": "goal state"}


def _draw_states(ax, means, sd_h, kinds, names, scale, n_sigma, fill_alpha, label=True):
    from matplotlib.patches import Ellipse

    for i in range(len(kinds)):
        c = KIND_COLORS[kinds[i]]
        x, y = means[i, :2] / scale
        if kinds[i] == "goal":
            ax.plot(x, y, marker="*", ms=13, color="gold", mec="k", ls="", zorder=9)
        else:
            d = 2.0 * n_sigma * sd_h[i] / scale
            if fill_alpha > 0:
                ax.add_patch(Ellipse((x, y), d, d, facecolor=c, edgecolor="none", alpha=fill_alpha, zorder=4))
            ax.add_patch(Ellipse((x, y), d, d, fill=False, edgecolor=c, lw=1.0, alpha=0.8, zorder=5))
            ax.plot(x, y, ".", color=c, ms=5, zorder=7)
        if label:
            ax.annotate(names[i], (x, y), fontsize=6.5, color="k" if kinds[i] == "goal" else c,
                        xytext=(3, 3), textcoords="offset points", zorder=10, clip_on=True)


def _draw_transitions(ax, model, means, kinds, scale, min_transition):
    from matplotlib.patches import FancyArrowPatch

    P = model.transitions.tocoo()
    n = 0
    for k in np.argsort(P.data, kind="stable"):  # strongest drawn last (on top)
        i, j, p = int(P.row[k]), int(P.col[k]), float(P.data[k])
        if p < min_transition:
            continue
        n += 1
        c = KIND_COLORS[kinds[j]]
        if i == j:
            ax.plot(*(means[i, :2] / scale), marker="o", ms=15, mfc="none", mec=c, alpha=0.3 + 0.7 * p,
                    mew=0.8 + 2.0 * p, ls="", zorder=6)
            continue
        ax.add_patch(FancyArrowPatch(means[i, :2] / scale, means[j, :2] / scale, arrowstyle="-|>",
                                     mutation_scale=8 + 8 * p, lw=0.4 + 2.6 * p, color=c,
                                     alpha=0.25 + 0.75 * p, connectionstyle="arc3,rad=0.12",
                                     shrinkA=3, shrinkB=3, zorder=6))
    return n


def plot_navigation_model(model, airport, path, tracks=None, max_tracks: int = 300,
                          min_transition: float = 0.1, n_sigma: float = 1.0, distance_unit: str = "km",
                          title: str | None = None, dpi: int = 110) -> Path:
    """The states and transitions of a navigation model over the airport (thesis figs. 4-3, 4-4).

    Four panels: (a) ground tracks (grey) and every navigation state as its ``n_sigma``
    horizontal ellipse (spherical: a circle of radius n_sigma σ_h, σ_h² = ``var_h``) coloured by
    kind, goal states as stars, with the state names; (b) the transitions π_ij ≥
    ``min_transition`` as arrows i → j (colour: kind of j; width and opacity ∝ π_ij; a ring marks a
    self-transition); (c) the same as (a) + (b) zoomed on the traffic patterns; (d) the states'
    altitudes (mean ± n_sigma σ_v) vs distance from the airport reference point.

    Parameters
    ----------
    model : hier_intent.navigation.NavigationModel
    airport : Airport or str
    path : path-like
        Output PNG.
    tracks : DataFrame or list of Track, optional
        Ground tracks drawn underneath (reports table or :class:`hier_intent.io.Track` list); at
        most ``max_tracks`` flights (the first ones).
    max_tracks : int
    min_transition : float
        Smallest transition probability drawn, in (0, 1].
    n_sigma : float
    distance_unit : {"km", "NM"}
    title : str, optional
    dpi : int

    Returns
    -------
    Path
        The written file.
    """
    from matplotlib.lines import Line2D

    ap = load_airport(airport) if isinstance(airport, str) else airport
    if distance_unit not in _UNITS:
        raise ValueError(f"distance_unit must be one of {sorted(_UNITS)}, got {distance_unit!r}")
    if not 0.0 < min_transition <= 1.0:
        raise ValueError(f"min_transition must be in (0, 1], got {min_transition}")
    scale = _UNITS[distance_unit]
    means = model.means
    sd_h = np.sqrt(model.var_h)
    sd_v = np.sqrt(model.var_v)
    kinds = [k.value for k in model.kinds]
    names = [s.name for s in model.states]
    if tracks is not None and isinstance(tracks, pd.DataFrame):
        ids = list(pd.unique(tracks["flight_id"]))[:max_tracks]
        tracks = tracks_from_reports(tracks[tracks["flight_id"].isin(ids)])
    tracks = list(tracks)[:max_tracks] if tracks is not None else []

    fig = Figure(figsize=(14.0, 13.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    (ax_s, ax_t), (ax_p, ax_z) = fig.subplots(2, 2)

    # full extent: the states (± n σ) and runways with a margin; zoom: the traffic patterns
    lo = (means[:, :2] - n_sigma * sd_h[:, None]).min(axis=0)
    hi = (means[:, :2] + n_sigma * sd_h[:, None]).max(axis=0)
    pts = np.array([p[:2] for e in ap.runway_ends
                    for p in e.pattern_points(ap.pattern_offset_m, ap.pattern_altitude_m).values()])
    lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
    pad = 0.05 * (hi - lo).max() + 300.0
    extent = ((lo - pad) / scale, (hi + pad) / scale)
    zpad = 0.8 * ap.pattern_offset_m
    zoom = ((pts.min(axis=0) - zpad) / scale, (pts.max(axis=0) + zpad) / scale)

    for ax, (a, b) in ((ax_s, extent), (ax_t, extent), (ax_p, zoom)):
        for tr in tracks:
            ax.plot(tr.east / scale, tr.north / scale, color="0.55", lw=0.4, alpha=0.4, zorder=1)
        draw_airport(ax, ap, scale_m=scale)
        ax.set_xlim(a[0], b[0])
        ax.set_ylim(a[1], b[1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"east ({distance_unit})")
        ax.set_ylabel(f"north ({distance_unit})")
        ax.grid(True, lw=0.3, alpha=0.5)

    _draw_states(ax_s, means, sd_h, kinds, names, scale, n_sigma, fill_alpha=0.12)
    handles = [Line2D([], [], marker="o", ls="", color=KIND_COLORS[k], alpha=0.6, ms=9, label=_KIND_LABELS[k])
               for k in ("CV->CT", "CH->CD", "CD->CH") if k in kinds]
    handles.append(Line2D([], [], marker="*", ls="", color="gold", mec="k", ms=12, label=_KIND_LABELS["goal"]))
    if tracks:
        handles.append(Line2D([], [], color="0.55", lw=0.8, label=f"ground tracks ({len(tracks)})"))
    ax_s.legend(handles=handles, fontsize=7.5, loc="upper left", framealpha=0.85)
    ax_s.set_title(f"(a) {model.n_states} navigation states ({n_sigma:g}σ horizontal extent)", fontsize=10)

    _draw_states(ax_t, means, sd_h, kinds, names, scale, n_sigma, fill_alpha=0.0, label=False)
    n_drawn = _draw_transitions(ax_t, model, means, kinds, scale, min_transition)
    ax_t.set_title(f"(b) transitions π ≥ {min_transition:g}: {n_drawn} of {model.transitions.nnz} "
                   f"(colour: next state's kind; branching factor {model.branching_factor:.2f})", fontsize=10)
    _draw_states(ax_p, means, sd_h, kinds, names, scale, n_sigma, fill_alpha=0.08)
    _draw_transitions(ax_p, model, means, kinds, scale, min_transition)
    ax_p.set_title("(c) states and transitions near the airport", fontsize=10)

    dist = np.hypot(means[:, 0], means[:, 1]) / scale
    for i in range(model.n_states):
        c = "k" if kinds[i] == "goal" else KIND_COLORS[kinds[i]]
        ax_z.errorbar(dist[i], m_to_ft(means[i, 2]), yerr=n_sigma * m_to_ft(sd_v[i]),
                      fmt="*" if kinds[i] == "goal" else "o", color=c, ms=5, lw=0.8, capsize=2)
        ax_z.annotate(names[i], (dist[i], m_to_ft(means[i, 2])), fontsize=6, color=c, xytext=(3, 2),
                      textcoords="offset points")
    pa_ft = float(m_to_ft(ap.pattern_altitude_m))
    ax_z.axhline(pa_ft, color="0.45", ls="--", lw=0.8)
    ax_z.axhline(0.0, color="k", lw=0.8)
    ax_z.set_xlabel(f"distance from the airport reference point ({distance_unit})")
    ax_z.set_ylabel("altitude above the field (ft)")
    ax_z.set_title(f"(d) state altitudes (mean ± {n_sigma:g}σ); dashed: pattern altitude", fontsize=10)
    ax_z.grid(True, lw=0.3, alpha=0.5)
    ds = model.data_summary
    sub = f" — learned from {ds['flights']} flights, {ds.get('hours', 0.0):.1f} h" if ds.get("flights") else ""
    fig.suptitle(title or f"navigation model at {ap.name}{sub}")
    return save_png(fig, path)
