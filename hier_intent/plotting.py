"""Figures of flights and models: ground tracks (with runway and traffic pattern), altitude
profiles, a navigation model's states and transitions, flights sampled from the DBN.

Every ``plot_*`` function returns a :class:`matplotlib.figure.Figure` (Agg canvas: no display,
no pyplot global state; a notebook shows it as the cell's value); ``path=`` optionally also
writes it as PNG. SI inside; the axes show km or NM and feet, converted through
:mod:`hier_intent.units`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from .airports import Airport, load_airport
from .dbn import BEHAVIORS, KIND_NAMES, DBNParameters
from .io import PathArg, Track, tracks_from_reports
from .units import NM, m_to_ft

if TYPE_CHECKING:
    from .navigation import NavigationModel

__all__ = ["plot_flights", "draw_airport", "plot_navigation_model", "plot_dbn_samples", "style_track_axes",
           "save_png", "KIND_COLORS"]

_PATTERN_ORDER = ("threshold", "departure_end", "crosswind_turn", "downwind_start", "downwind_mid",
                  "base_turn", "final_turn", "threshold")
_UNITS = {"km": 1000.0, "NM": NM}


def draw_airport(ax: Axes, airport: Airport, scale_m: float = 1000.0, patterns: bool = True,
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


def _new_figure(figsize: tuple[float, float], dpi: int) -> Figure:
    """A constrained-layout figure on its own Agg canvas (no pyplot state)."""
    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _finish(fig: Figure, path: PathArg | None) -> Figure:
    """Write ``fig`` to ``path`` (PNG) when one is given; return it."""
    if path is not None:
        save_png(fig, path)
    return fig


def _as_airport(airport: Airport | str) -> Airport:
    return load_airport(airport) if isinstance(airport, str) else airport


def _check_unit(distance_unit: str) -> float:
    """Metres per axis unit of ``distance_unit`` ("km" or "NM")."""
    if distance_unit not in _UNITS:
        raise ValueError(f"distance_unit must be one of {sorted(_UNITS)}, got {distance_unit!r}")
    return _UNITS[distance_unit]


def _selected_ids(reports: pd.DataFrame, flight_ids: Sequence[str] | None, max_flights: int) -> list[str]:
    """The flights to draw: ``flight_ids`` (all in the table) or the table's first ones, at most ``max_flights``."""
    if max_flights < 1:
        raise ValueError(f"max_flights must be >= 1, got {max_flights}")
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
    return ids


def _truth_tracks(truth: pd.DataFrame | None, ids: list[str]) -> dict[str, pd.DataFrame]:
    """The truth rows of each selected flight, in time order."""
    out: dict[str, pd.DataFrame] = {}
    if truth is not None:
        tsel = truth[truth["flight_id"].isin(ids)]
        for fid, g in tsel.groupby("flight_id", sort=False):
            out[str(fid)] = g.sort_values("t")
    return out


def plot_flights(reports: pd.DataFrame, airport: Airport | str, flight_ids: Sequence[str] | None = None,
                 truth: pd.DataFrame | None = None, path: PathArg | None = None, max_flights: int = 12,
                 distance_unit: str = "km", title: str | None = None, dpi: int = 120) -> Figure:
    """Ground tracks and altitude profiles of flights.

    Parameters
    ----------
    reports : DataFrame
        Reports table (``hier_intent.io.REPORT_COLUMNS``).
    airport : Airport or str
    flight_ids : sequence of str, optional
        Flights to draw (default: the first ``max_flights`` in the table).
    truth : DataFrame, optional
        Truth table (flight_id, t, east_m, north_m, alt_m); drawn as thin black lines.
    path : path-like, optional
        Also write the figure there (PNG).
    max_flights : int
        At most this many flights (a ``flight_ids`` list longer than this is cut, in order).
    distance_unit : {"km", "NM"}
    title : str, optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    ap = _as_airport(airport)
    scale = _check_unit(distance_unit)
    ids = _selected_ids(reports, flight_ids, max_flights)
    sel = reports[reports["flight_id"].isin(ids)]
    tracks = {tr.flight_id: tr for tr in tracks_from_reports(sel)}
    truth_tracks = _truth_tracks(truth, ids)

    fig = _new_figure((13.0, 6.0), dpi)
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
    return _finish(fig, path)


def style_track_axes(ax_g: Axes, ax_a: Axes, ap: Airport, distance_unit: str = "km", *, legend_ncol: int = 1,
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


def save_png(fig: Figure, path: PathArg) -> Path:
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


def _model_extents(means: np.ndarray, sd_h: np.ndarray, ap: Airport, n_sigma: float, scale: float):
    """Axis limits ((lo, hi) pairs, axis units): all states (± n σ) and patterns with a margin; the patterns."""
    lo = (means[:, :2] - n_sigma * sd_h[:, None]).min(axis=0)
    hi = (means[:, :2] + n_sigma * sd_h[:, None]).max(axis=0)
    pts = np.array([p[:2] for e in ap.runway_ends
                    for p in e.pattern_points(ap.pattern_offset_m, ap.pattern_altitude_m).values()])
    lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
    pad = 0.05 * (hi - lo).max() + 300.0
    extent = ((lo - pad) / scale, (hi + pad) / scale)
    zpad = 0.8 * ap.pattern_offset_m
    zoom = ((pts.min(axis=0) - zpad) / scale, (pts.max(axis=0) + zpad) / scale)
    return extent, zoom


def _map_panel(ax, ap: Airport, tracks: list, lims, scale: float, distance_unit: str) -> None:
    """Grey ground tracks, the airport, limits and labels of a map panel."""
    a, b = lims
    for tr in tracks:
        ax.plot(tr.east / scale, tr.north / scale, color="0.55", lw=0.4, alpha=0.4, zorder=1)
    draw_airport(ax, ap, scale_m=scale)
    ax.set_xlim(a[0], b[0])
    ax.set_ylim(a[1], b[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"east ({distance_unit})")
    ax.set_ylabel(f"north ({distance_unit})")
    ax.grid(True, lw=0.3, alpha=0.5)


def _state_legend(ax, kinds: list[str], n_tracks: int) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="o", ls="", color=KIND_COLORS[k], alpha=0.6, ms=9, label=_KIND_LABELS[k])
               for k in ("CV->CT", "CH->CD", "CD->CH") if k in kinds]
    handles.append(Line2D([], [], marker="*", ls="", color="gold", mec="k", ms=12, label=_KIND_LABELS["goal"]))
    if n_tracks:
        handles.append(Line2D([], [], color="0.55", lw=0.8, label=f"ground tracks ({n_tracks})"))
    ax.legend(handles=handles, fontsize=7.5, loc="upper left", framealpha=0.85)


def _altitude_panel(ax, model, ap: Airport, kinds: list[str], names: list[str], n_sigma: float, scale: float,
                    distance_unit: str) -> None:
    """State altitudes (mean ± n σ_v) vs distance from the airport reference point."""
    means, sd_v = model.means, np.sqrt(model.var_v)
    dist = np.hypot(means[:, 0], means[:, 1]) / scale
    for i in range(model.n_states):
        c = "k" if kinds[i] == "goal" else KIND_COLORS[kinds[i]]
        ax.errorbar(dist[i], m_to_ft(means[i, 2]), yerr=n_sigma * m_to_ft(sd_v[i]),
                    fmt="*" if kinds[i] == "goal" else "o", color=c, ms=5, lw=0.8, capsize=2)
        ax.annotate(names[i], (dist[i], m_to_ft(means[i, 2])), fontsize=6, color=c, xytext=(3, 2),
                    textcoords="offset points")
    pa_ft = float(m_to_ft(ap.pattern_altitude_m))
    ax.axhline(pa_ft, color="0.45", ls="--", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(f"distance from the airport reference point ({distance_unit})")
    ax.set_ylabel("altitude above the field (ft)")
    ax.set_title(f"(d) state altitudes (mean ± {n_sigma:g}σ); dashed: pattern altitude", fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)


def _background_tracks(tracks: pd.DataFrame | Sequence[Track] | None, max_tracks: int) -> list[Track]:
    """At most ``max_tracks`` tracks (the first flights) from a reports table or a Track list."""
    if tracks is None:
        return []
    if isinstance(tracks, pd.DataFrame):
        ids = list(pd.unique(tracks["flight_id"]))[:max_tracks]
        return tracks_from_reports(tracks[tracks["flight_id"].isin(ids)])
    return list(tracks)[:max_tracks]


def plot_navigation_model(model: NavigationModel, airport: Airport | str, path: PathArg | None = None,
                          tracks: pd.DataFrame | Sequence[Track] | None = None, max_tracks: int = 300,
                          min_transition: float = 0.1, n_sigma: float = 1.0, distance_unit: str = "km",
                          title: str | None = None, dpi: int = 110) -> Figure:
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
    path : path-like, optional
        Also write the figure there (PNG).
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
    matplotlib.figure.Figure
    """
    ap = _as_airport(airport)
    scale = _check_unit(distance_unit)
    if not 0.0 < min_transition <= 1.0:
        raise ValueError(f"min_transition must be in (0, 1], got {min_transition}")
    means = model.means
    sd_h = np.sqrt(model.var_h)
    kinds = [k.value for k in model.kinds]
    names = [s.name for s in model.states]
    bg = _background_tracks(tracks, max_tracks)

    fig = _new_figure((14.0, 13.0), dpi)
    (ax_s, ax_t), (ax_p, ax_z) = fig.subplots(2, 2)
    extent, zoom = _model_extents(means, sd_h, ap, n_sigma, scale)
    for ax, lims in ((ax_s, extent), (ax_t, extent), (ax_p, zoom)):
        _map_panel(ax, ap, bg, lims, scale, distance_unit)

    _draw_states(ax_s, means, sd_h, kinds, names, scale, n_sigma, fill_alpha=0.12)
    _state_legend(ax_s, kinds, len(bg))
    ax_s.set_title(f"(a) {model.n_states} navigation states ({n_sigma:g}σ horizontal extent)", fontsize=10)

    _draw_states(ax_t, means, sd_h, kinds, names, scale, n_sigma, fill_alpha=0.0, label=False)
    n_drawn = _draw_transitions(ax_t, model, means, kinds, scale, min_transition)
    ax_t.set_title(f"(b) transitions π ≥ {min_transition:g}: {n_drawn} of {model.transitions.nnz} "
                   f"(colour: next state's kind; branching factor {model.branching_factor:.2f})", fontsize=10)
    _draw_states(ax_p, means, sd_h, kinds, names, scale, n_sigma, fill_alpha=0.08)
    _draw_transitions(ax_p, model, means, kinds, scale, min_transition)
    ax_p.set_title("(c) states and transitions near the airport", fontsize=10)

    _altitude_panel(ax_z, model, ap, kinds, names, n_sigma, scale, distance_unit)
    ds = model.data_summary
    sub = f" — learned from {ds['flights']} flights, {ds.get('hours', 0.0):.1f} h" if ds.get("flights") else ""
    fig.suptitle(title or f"navigation model at {ap.name}{sub}")
    return _finish(fig, path)


# --------------------------------------------------------------------------------------------
# Flights sampled from the DBN (hier_intent.dbn.sample_flights)
# --------------------------------------------------------------------------------------------

def plot_dbn_samples(params: DBNParameters, reports: pd.DataFrame, truth: pd.DataFrame, path: PathArg | None = None,
                     *, airport: Airport | str | None = None, flight_ids: Sequence[str] | None = None,
                     max_flights: int = 8, title: str | None = None, dpi: int = 120) -> Figure:
    """Sampled flights over the airport with the navigation states.

    Left: ground tracks (reports; solid where the truth is complying, dotted where non-complying),
    the state means coloured by kind (:data:`KIND_COLORS`). Right: altitude profiles.

    Parameters
    ----------
    params : hier_intent.dbn.DBNParameters
    reports, truth : DataFrame
        From :func:`hier_intent.dbn.sample_flights`.
    path : path-like, optional
        Also write the figure there (PNG).
    airport : Airport or str, optional
        Default ``params.airport``.
    flight_ids : sequence of str, optional
    max_flights : int
    title : str, optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    ap = load_airport(airport or params.airport) if not isinstance(airport, Airport) else airport
    ids = list(pd.unique(reports["flight_id"])) if flight_ids is None else [str(f) for f in flight_ids]
    ids = ids[:int(max_flights)]
    if not ids:
        raise ValueError("no flights to plot")
    fig = _new_figure((13.0, 6.0), dpi)
    ax_g, ax_a = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.15, 1.0]})
    draw_airport(ax_g, ap, scale_m=1000.0)
    sc = 1000.0
    for kc, kind in enumerate(KIND_NAMES):
        m = params.nav_kind == kc
        if m.any():
            ax_g.scatter(params.nav_mean[m, 0] / sc, params.nav_mean[m, 1] / sc, s=28, marker="s",
                         color=KIND_COLORS[kind.value], alpha=0.7, zorder=6, label=f"state {kind.value}")
    cmap = colormaps["tab10"]
    for i, fid in enumerate(ids):
        r = reports[reports["flight_id"] == fid]
        tr = truth[truth["flight_id"] == fid]
        if len(r) == 0:
            raise ValueError(f"flight {fid} not in the reports")
        c = cmap(i % 10)
        comp = (tr["behavior"].to_numpy() == BEHAVIORS[0])
        e, n = r["east_m"].to_numpy() / sc, r["north_m"].to_numpy() / sc
        t_min = (r["t"].to_numpy(float) - float(r["t"].iloc[0])) / 60.0
        for mask, ls in ((comp, "-"), (~comp, ":")):
            ee, nn = np.where(mask, e, np.nan), np.where(mask, n, np.nan)
            ax_g.plot(ee, nn, color=c, lw=1.1, ls=ls, zorder=3)
            ax_a.plot(t_min, np.where(mask, m_to_ft(r["alt_m"].to_numpy()), np.nan), color=c, lw=1.0, ls=ls)
        ax_g.plot(e[0], n[0], "o", color=c, ms=4, zorder=4, label=f"{fid} → {tr['goal'].iloc[0]}")
    ax_g.plot([], [], color="k", ls=":", label="non-complying")
    style_track_axes(ax_g, ax_a, ap, "km", legend_ncol=2, altitude_label="reported altitude above the field (ft)")
    fig.suptitle(title or f"{ap.name}: {len(ids)} flights sampled from the DBN")
    return _finish(fig, path)
