"""An *unlearned* navigation model hand-encoded from the FAA recommended traffic pattern.

The thesis's "no learning" comparison (§6.1.3, fig. 6-6): the same intent-inference path run on a
model whose states and transitions come from the published pattern procedure instead of from
data. States are the trajectory change points a pilot flying the FAA recommended pattern
(AIM 4-3-3, thesis fig. 2-2) makes for a landing direction, placed at
:meth:`hier_intent.airports.RunwayEnd.pattern_points` (downwind at ``pattern_offset_m`` from
the centreline, ``pattern_altitude_m`` above the field), plus the airport's goal states
(:func:`hier_intent.navigation.goal_navigation_states`):

=====================  ========  =============================================  ====================
state                  kind      where                                          next (probability)
=====================  ========  =============================================  ====================
entry45_start          CV→CT     start of the 45° entry leg (``entry45``)       downwind_join 1
downwind_join          CV→CT     turn onto downwind (just before midfield)      goal entry45 1
goal entry45_E         goal      downwind abeam midfield (``downwind_mid``)     descent_start 1
descent_start          CH→CD     downwind abeam the threshold                   base_turn 1
base_turn              CV→CT     ``base_turn``                                  final_turn 1
final_turn             CV→CT     ``final_turn``                                 goal threshold 1
final_fix              CH→CD     straight-in descent (``final_fix``)            goal threshold 1
goal threshold_E       goal      the threshold                                  touchdown 0.9,
                                                                                climb_start 0.1
                                                                                (missed approach)
touchdown              CD→CH     aiming point, min(1,000 ft, ¼ runway) in       self 0.6 (full
                                                                                stop), climb_start
                                                                                0.4 (touch and go)
climb_start            CH→CD     lift-off, runway midpoint                      crosswind_turn 0.6,
                                                                                departure_level_off
                                                                                0.4
crosswind_turn         CV→CT     ``crosswind_turn``                             crosswind_level_off 1
crosswind_level_off    CD→CH     middle of the crosswind leg, pattern altitude  downwind_turn 1
downwind_turn          CV→CT     ``downwind_start``                             goal entry45 1
departure_level_off    CD→CH     2 offsets beyond the departure end, pattern    self 1 (leaves)
                                 altitude
=====================  ========  =============================================  ====================

The goal states lie on the pattern as the learner sees them: a goal event (the track crossing
the goal's gate, :class:`hier_intent.inference.extraction.GoalEventRules`) is an observation between the
maneuvers before and after it — the 45° entry point is passed on every downwind leg, the
threshold on every approach. The informed search (alg. 6) ends its paths at the goal; the
uninformed one runs through it to the terminal states (touchdown for a full stop, the
straight-out departure). The probabilities are hand-chosen readings of the procedure (full stop vs touch and go vs
missed approach, closed traffic vs departure), not fitted to data. Goal states of runway ends
that are not encoded stay isolated (self-transition only, never entered).

Spreads (a design choice): pattern states σ_h = 0.25 NM, σ_v = 100 ft (the private-pilot practical
test's ±100 ft altitude tolerance; no published lateral tolerance — a quarter of the usual
0.5–1 NM downwind offset); runway states (touchdown, lift-off) σ_h = 200 m, σ_v = 25 ft.
Observation model: the identity (each state is observed as itself). Initial distribution:
uniform over the states where a flight enters the pattern (entry45_start, base_turn,
final_fix, climb_start).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .airports import Airport, load_airport
from .model import NavigationState, TCPKind
from .navigation import NavigationModel, goal_navigation_states
from .units import FT, NM

__all__ = ["faa_pattern_model", "FAA_SD_H_M", "FAA_SD_V_M", "FAA_RUNWAY_SD_H_M", "FAA_RUNWAY_SD_V_M",
           "FAA_TRANSITIONS"]

FAA_SD_H_M = 0.25 * NM
FAA_SD_V_M = 100.0 * FT
FAA_RUNWAY_SD_H_M = 200.0
FAA_RUNWAY_SD_V_M = 25.0 * FT

_T = TCPKind.TURN_START
_CS = TCPKind.CLIMB_DESCENT_START
_CE = TCPKind.CLIMB_DESCENT_END

#: (state, kind, runway state?) in model order, per runway end.
_STATES = (
    ("entry45_start", _T, False), ("downwind_join", _T, False), ("descent_start", _CS, False),
    ("base_turn", _T, False), ("final_turn", _T, False), ("final_fix", _CS, False), ("touchdown", _CE, True),
    ("climb_start", _CS, True), ("crosswind_turn", _T, False), ("crosswind_level_off", _CE, False),
    ("downwind_turn", _T, False), ("departure_level_off", _CE, False),
)

#: Hand-encoded transitions (from, to, probability); "threshold"/"entry45" are the goal states.
FAA_TRANSITIONS = (
    ("entry45_start", "downwind_join", 1.0),
    ("downwind_join", "entry45", 1.0),
    ("entry45", "descent_start", 1.0),
    ("descent_start", "base_turn", 1.0),
    ("base_turn", "final_turn", 1.0),
    ("final_turn", "threshold", 1.0),
    ("final_fix", "threshold", 1.0),
    ("threshold", "touchdown", 0.9), ("threshold", "climb_start", 0.1),
    ("touchdown", "touchdown", 0.6), ("touchdown", "climb_start", 0.4),
    ("climb_start", "crosswind_turn", 0.6), ("climb_start", "departure_level_off", 0.4),
    ("crosswind_turn", "crosswind_level_off", 1.0),
    ("crosswind_level_off", "downwind_turn", 1.0),
    ("downwind_turn", "entry45", 1.0),
    ("departure_level_off", "departure_level_off", 1.0),
)

_ENTRY = ("entry45_start", "base_turn", "final_fix", "climb_start")


def faa_pattern_model(airport: Airport | str, runway: str | None = None, *, sd_h_m: float = FAA_SD_H_M,
                      sd_v_m: float = FAA_SD_V_M, runway_sd_h_m: float = FAA_RUNWAY_SD_H_M,
                      runway_sd_v_m: float = FAA_RUNWAY_SD_V_M) -> NavigationModel:
    """The FAA-pattern navigation model of an airport (module docstring).

    Parameters
    ----------
    airport : Airport or str
        The airport (or its name for :func:`hier_intent.airports.load_airport`).
    runway : str, optional
        Runway end in use (e.g. ``"27"``). Default: every runway end (one pattern per landing
        direction; the wind decides which one a flight uses).
    sd_h_m, sd_v_m : float, m
        Horizontal (per axis) and vertical s.d. of the pattern states.
    runway_sd_h_m, runway_sd_v_m : float, m
        The same for the runway states (touchdown, lift-off).

    Returns
    -------
    NavigationModel
        States named ``"<state>_<end>"``; goal states as the airport names them
        (``threshold_<end>``, ``entry45_<end>``).

    Raises
    ------
    KeyError
        Unknown airport or runway end.
    ValueError
        Non-positive spreads.
    """
    ap = load_airport(airport) if isinstance(airport, str) else airport
    for name, v in (("sd_h_m", sd_h_m), ("sd_v_m", sd_v_m), ("runway_sd_h_m", runway_sd_h_m),
                    ("runway_sd_v_m", runway_sd_v_m)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be positive, got {v}")
    ends = ap.runway_ends if runway is None else (ap.runway_end(runway),)
    L, h = ap.pattern_offset_m, ap.pattern_altitude_m
    states: list[NavigationState] = []
    index: dict[str, int] = {}
    for e in ends:
        pts = e.pattern_points(L, h)
        d, nrm = e.direction, e.pattern_normal
        thr, far = e.threshold, e.far_threshold
        where = {
            "entry45_start": pts["entry45"], "downwind_join": pts["downwind_mid"],
            "descent_start": np.array([*(thr + L * nrm), h]), "base_turn": pts["base_turn"],
            "final_turn": pts["final_turn"], "final_fix": pts["final_fix"],
            "touchdown": np.array([*(thr + min(1000.0 * FT, 0.25 * e.length) * d), 0.0]),
            "climb_start": np.array([*(0.5 * (thr + far)), 0.0]),
            "crosswind_turn": pts["crosswind_turn"],
            "crosswind_level_off": np.array([*(far + L * d + 0.5 * L * nrm), h]),
            "downwind_turn": pts["downwind_start"],
            "departure_level_off": np.array([*(far + 2.0 * L * d), h]),
        }
        for name, kind, on_runway in _STATES:
            sh, sv = (runway_sd_h_m, runway_sd_v_m) if on_runway else (sd_h_m, sd_v_m)
            full = f"{name}_{e.name}"
            index[full] = len(states)
            states.append(NavigationState(len(states), kind, np.asarray(where[name], float), sh * sh, sv * sv, full))
    goals = goal_navigation_states(ap, start_index=len(states))
    for g in goals:
        index[g.name] = g.index
    states.extend(goals)
    S = len(states)
    P = np.zeros((S, S))
    for e in ends:
        def idx(name):
            return index[f"{name}_{e.name}"]  # goals are named "<kind>_<end>" as well
        for a, b, p in FAA_TRANSITIONS:
            P[idx(a), idx(b)] += p
    for g in goals:
        if P[g.index].sum() == 0:
            P[g.index, g.index] = 1.0  # goal of a runway end not encoded: isolated
    initial = np.zeros(S)
    for e in ends:
        for name in _ENTRY:
            initial[index[f"{name}_{e.name}"]] = 1.0
    initial /= initial.sum()
    return NavigationModel(
        states=tuple(states), transitions=sp.csr_array(P), initial=initial, observation=sp.identity(S, format="csr"),
        airport=ap.name,
        learner={"method": "faa-pattern", "learned": False, "runway_ends": [e.name for e in ends],
                 "sd_h_m": sd_h_m, "sd_v_m": sd_v_m, "runway_sd_h_m": runway_sd_h_m,
                 "runway_sd_v_m": runway_sd_v_m},
        data_summary={"source": "FAA recommended traffic pattern (AIM 4-3-3), hand-encoded; no data"})
