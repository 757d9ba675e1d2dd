"""The simulator's truth record: one true trajectory per flight, sampled at the report times."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..model import Behavior, mode_from_rates

__all__ = ["TrueTrajectory", "TRUTH_COLUMNS", "truth_frame"]

#: Columns of the truth table (docs/interfaces.md "Truth table"), SI units, ENU about the airport.
TRUTH_COLUMNS = (
    "flight_id", "t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps", "v_up_mps",
    "airspeed_mps", "heading_rad", "turn_rate_radps", "on_ground", "mode_h", "mode_v",
    "h_maneuver_start", "v_maneuver_start", "v_maneuver_end", "behavior", "goal", "operation",
    "runway", "wind_east_mps", "wind_north_mps",
)


@dataclass
class TrueTrajectory:
    """A simulated flight's true state at each report time (arrays of shape (K,), SI units).

    Attributes
    ----------
    flight_id : str
    t : s
    east, north, alt : m (ENU about the airport reference point; alt above the field)
    v_east, v_north : m/s, ground velocity
    v_up : m/s, vertical speed ż
    airspeed : m/s
    heading : rad, clockwise from north
    turn_rate : rad/s
    on_ground : bool
    behavior : Behavior
    goal : str or None
        The runway end aimed at (airport operations that land), else ``None``.
    operation : str
        Label of the airport-operation sequence (e.g. ``"entry45+touch_and_go+full_stop"``) or
        ``"random"``.
    runway : str or None
        Runway end in use.
    wind : (float, float), m/s
        Constant wind (east, north) of the flight (the direction the air moves toward).
    """

    flight_id: str
    t: np.ndarray
    east: np.ndarray
    north: np.ndarray
    alt: np.ndarray
    v_east: np.ndarray
    v_north: np.ndarray
    v_up: np.ndarray
    airspeed: np.ndarray
    heading: np.ndarray
    turn_rate: np.ndarray
    on_ground: np.ndarray
    behavior: Behavior
    goal: str | None = None
    operation: str = ""
    runway: str | None = None
    wind: tuple[float, float] = (0.0, 0.0)
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def modes(self):
        """True (m_h, m_v) codes per report by the documented rule (:func:`mode_from_rates`)."""
        return mode_from_rates(self.turn_rate, self.v_up)

    def maneuver_starts(self):
        """Boolean masks of true CV→CT starts, CH→CD starts and CD→CH ends per report."""
        m_h, m_v = self.modes()
        prev_h = np.concatenate([[m_h[0]], m_h[:-1]])
        prev_v = np.concatenate([[m_v[0]], m_v[:-1]])
        return (m_h == 1) & (prev_h == 0), (m_v == 1) & (prev_v == 0), (m_v == 0) & (prev_v == 1)


def truth_frame(trajectories: list[TrueTrajectory]) -> pd.DataFrame:
    """Concatenate trajectories into the truth table (columns :data:`TRUTH_COLUMNS`)."""
    parts = []
    for tr in trajectories:
        m_h, m_v = tr.modes()
        hs, vs, ve = tr.maneuver_starts()
        k = len(tr)
        parts.append(pd.DataFrame({
            "flight_id": np.full(k, tr.flight_id, dtype=object),
            "t": tr.t, "east_m": tr.east, "north_m": tr.north, "alt_m": tr.alt,
            "v_east_mps": tr.v_east, "v_north_mps": tr.v_north, "v_up_mps": tr.v_up,
            "airspeed_mps": tr.airspeed, "heading_rad": tr.heading, "turn_rate_radps": tr.turn_rate,
            "on_ground": tr.on_ground.astype(bool),
            "mode_h": np.where(m_h == 1, "CT", "CV"), "mode_v": np.where(m_v == 1, "CD", "CH"),
            "h_maneuver_start": hs, "v_maneuver_start": vs, "v_maneuver_end": ve,
            "behavior": np.full(k, tr.behavior.value, dtype=object),
            "goal": np.full(k, tr.goal if tr.goal else "none", dtype=object),
            "operation": np.full(k, tr.operation, dtype=object),
            "runway": np.full(k, tr.runway if tr.runway else "none", dtype=object),
            "wind_east_mps": np.full(k, tr.wind[0]), "wind_north_mps": np.full(k, tr.wind[1]),
        }))
    if not parts:
        return pd.DataFrame({c: [] for c in TRUTH_COLUMNS})
    return pd.concat(parts, ignore_index=True)[list(TRUTH_COLUMNS)]
