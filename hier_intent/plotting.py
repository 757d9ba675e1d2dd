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

__all__ = ["plot_flights", "draw_airport"]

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

    ax_g.set_aspect("equal", adjustable="datalim")
    ax_g.set_xlabel(f"east ({distance_unit})")
    ax_g.set_ylabel(f"north ({distance_unit})")
    ax_g.set_title("ground track (dot: first report)")
    ax_g.grid(True, lw=0.3, alpha=0.5)
    ax_g.legend(fontsize=7, loc="best", ncol=2 if len(ids) > 6 else 1)
    pa_ft = float(m_to_ft(ap.pattern_altitude_m))
    ax_a.axhline(pa_ft, color="0.45", ls="--", lw=0.8)
    ax_a.annotate(f"pattern altitude {pa_ft:.0f} ft", (0.0, pa_ft), xycoords=("axes fraction", "data"),
                  xytext=(3, 2), textcoords="offset points", fontsize=7, color="0.35")
    ax_a.axhline(0.0, color="k", lw=0.8)
    ax_a.set_xlabel("time since the flight's first report (min)")
    ax_a.set_ylabel("altitude above the field (ft)")
    ax_a.set_title("altitude profile")
    ax_a.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(title or f"{ap.name}: {len(ids)} flight{'s' if len(ids) != 1 else ''}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
