"""Named traffic settings of the simulator: ``thesis`` (appendix A as written), ``windy`` and ``daily``.

* ``thesis`` (the default of ``hier-intent simulate`` and ``reproduce``): appendix A as the thesis
  states it (docs/thesis.md §7, reading notes). One landing direction — the airport's first runway
  end (``09`` at the ``thesis`` airport) with its published (left) traffic — no wind (the Dubins
  model A.1 has no wind term), a constant guidance look-ahead distance L1 (A.2: "a constant
  distance"; :data:`THESIS_L1_M`), one pilot (every :class:`PilotModel` range at its midpoint) and
  no per-circuit variation of the downwind offset or the pattern altitude. The only continuous
  randomisation of an operation is where its waypoints lie (A.3: "some random distance"): the
  Gaussian displacement of :class:`VFRDisplacement` and the uniform placement of the start,
  runway and departure points (docs/simulator.md lists each with its distribution).
* ``windy``: the simulator's earlier default traffic, unchanged per seed — a Weibull wind per
  flight, the into-the-wind runway end, a look-ahead time per pilot, pilot speeds per flight, the
  downwind offset and pattern altitude drawn per circuit.
* ``daily``: several days with UTC timestamps (:mod:`~hier_intent.simulator.daily`): the ``windy``
  flight settings, with each flight's start time, behavior chain, wind and runway drawn by the
  daily schedule (time of day, day of week, an hourly wind and the ICAO runway rule).

The random maneuvering flights (A.4) and the ADS-B error model (table 3.1) are the same in all.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from ..airports import Airport
from .guidance import GuidanceSettings
from .operations import PilotModel, VFRDisplacement, WindModel

__all__ = ["Traffic", "TRAFFIC_NAMES", "SIMULATE_TRAFFIC_NAMES", "THESIS_L1_M", "traffic_settings"]

#: Traffics of ``reproduce --traffic`` (the default first); :func:`traffic_settings` also knows ``daily``.
TRAFFIC_NAMES = ("thesis", "windy")
#: Traffics of ``simulate --traffic``.
SIMULATE_TRAFFIC_NAMES = TRAFFIC_NAMES + ("daily",)

#: The ``thesis`` traffic's constant look-ahead distance L1, m (assumed: the thesis gives none;
#: 22 s × 80 kt, the midpoints of the ``windy`` pilots' look-ahead time and pattern speed).
THESIS_L1_M = 900.0


@dataclass(frozen=True)
class Traffic:
    """The settings a named traffic passes to :func:`~hier_intent.simulator.core.simulate_operations`.

    Attributes
    ----------
    name : str
    settings : GuidanceSettings
    displacement : VFRDisplacement
    pilot_model : PilotModel
    wind_model : WindModel
    wind : (float, float) or None, m/s
        One wind for every flight; None: drawn per flight from ``wind_model``.
    runway : str or None
        Runway end in use for every flight; None: the into-the-wind end.
    """

    name: str
    settings: GuidanceSettings
    displacement: VFRDisplacement
    pilot_model: PilotModel
    wind_model: WindModel
    wind: tuple[float, float] | None = None
    runway: str | None = None

    def record(self) -> dict:
        """JSON-serialisable description (for a data set's ``meta.json``)."""
        return {"name": self.name, "wind": None if self.wind is None else list(self.wind), "runway": self.runway,
                "guidance": asdict(self.settings), "waypoint_displacement": asdict(self.displacement),
                "pilot_model": asdict(self.pilot_model), "wind_model": asdict(self.wind_model)}


def _one_pilot(model: PilotModel = PilotModel()) -> PilotModel:
    """``model`` with every (low, high) range collapsed to its midpoint."""
    mid = {f.name: (0.5 * (a + b), 0.5 * (a + b)) for f in fields(model) for a, b in [getattr(model, f.name)]}
    return PilotModel(**mid)


def traffic_settings(name: str, airport: Airport) -> Traffic:
    """The named traffic (module docstring) at ``airport``.

    Raises
    ------
    ValueError
        Unknown name.
    """
    if name in ("windy", "daily"):  # daily: per-flight wind and runway come from its schedule
        return Traffic(name, GuidanceSettings(), VFRDisplacement(), PilotModel(), WindModel())
    if name == "thesis":
        return Traffic("thesis", GuidanceSettings(l1_distance_m=THESIS_L1_M),
                       VFRDisplacement(offset_log_sd=0.0, pattern_altitude_sd_m=0.0), _one_pilot(), WindModel(),
                       wind=(0.0, 0.0), runway=airport.runway_ends[0].name)
    raise ValueError(f"unknown traffic {name!r}: choose {', '.join(SIMULATE_TRAFFIC_NAMES)}")
