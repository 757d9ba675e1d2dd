"""Traffic simulator (thesis appendix A): Dubins airplane, airport operations, random flights.

* :mod:`.guidance` — pure-pursuit path tracking, take-off, flare and landing, vectorised over
  aircraft (:func:`fly_plans`);
* :mod:`.operations` — the airport-operations database of behaviors and waypoint sequences;
* :mod:`.encounter` — random maneuvering flights from the Lincoln Laboratory encounter model;
* :mod:`.traffic` — the named traffic settings ``thesis`` (appendix A as written) and ``windy``;
* :mod:`.core` — data sets: operations + random flights + ADS-B reports (:func:`simulate_dataset`);
* :mod:`.trajectory` — the truth record (:class:`TrueTrajectory`, :func:`truth_frame`).

``encounter`` is imported lazily by :func:`simulate_dataset`, not here.
"""

from .core import SimulatedDataset, simulate_dataset, simulate_operations
from .guidance import FlightPlan, GuidanceSettings, fly_plans
from .operations import (APPROACH_ENDS, ARRIVALS, BEHAVIORS, DEPARTURES, OperationMix, PilotModel,
                         VFRDisplacement, WindModel, build_plan, sample_plan, sample_sequence,
                         touchdown_checks, validate_sequence)
from .traffic import THESIS_L1_M, TRAFFIC_NAMES, Traffic, traffic_settings
from .trajectory import TRUTH_COLUMNS, TrueTrajectory, truth_frame

__all__ = [
    "SimulatedDataset", "simulate_dataset", "simulate_operations",
    "FlightPlan", "GuidanceSettings", "fly_plans",
    "ARRIVALS", "APPROACH_ENDS", "DEPARTURES", "BEHAVIORS", "OperationMix", "PilotModel",
    "VFRDisplacement", "WindModel", "build_plan", "sample_plan", "sample_sequence",
    "touchdown_checks", "validate_sequence",
    "TRUTH_COLUMNS", "TrueTrajectory", "truth_frame",
    "THESIS_L1_M", "TRAFFIC_NAMES", "Traffic", "traffic_settings",
]
