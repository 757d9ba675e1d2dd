"""Data-set orchestration: airport operations + random maneuvering flights + ADS-B reports.

docs/thesis.md §7 / thesis appendix A: a data set is half airport operations (complying; every
report a positive) and half random maneuvering flights (non-complying; every report a
negative), observed through the ADS-B error model (table 3.1).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from ..airports import Airport
from ..model import ADSBErrorModel, AircraftLimits
from .guidance import GuidanceSettings, fly_plans
from .operations import OperationMix, PilotModel, VFRDisplacement, WindModel, sample_plan
from .traffic import traffic_settings
from .trajectory import TrueTrajectory, truth_frame

__all__ = ["SimulatedDataset", "simulate_operations", "simulate_dataset"]


@dataclass
class SimulatedDataset:
    """A simulated data set.

    Attributes
    ----------
    reports : DataFrame
        Canonical reports table (``hier_intent.measurement.REPORT_COLUMNS``).
    truth : DataFrame
        Truth table (:data:`~hier_intent.simulator.trajectory.TRUTH_COLUMNS`).
    meta : dict
        JSON-serialisable description (airport, counts, settings, error model, version).
    trajectories : list of TrueTrajectory
        Airport operations first, then random flights.
    """

    reports: pd.DataFrame
    truth: pd.DataFrame
    meta: dict
    trajectories: list[TrueTrajectory] = field(default_factory=list)


def simulate_operations(airport: Airport, n: int, rng: np.random.Generator, *,
                        limits: AircraftLimits = AircraftLimits(),
                        settings: GuidanceSettings = GuidanceSettings(),
                        mix: OperationMix = OperationMix(),
                        displacement: VFRDisplacement = VFRDisplacement(),
                        pilot_model: PilotModel = PilotModel(),
                        wind_model: WindModel = WindModel(),
                        wind=None, runway: str | None = None, sequences=None,
                        id_prefix: str = "ops", progress: bool = False,
                        winds: Sequence[tuple[float, float]] | None = None,
                        runways: Sequence[str] | None = None) -> list[TrueTrajectory]:
    """Simulate ``n`` airport-operations flights (thesis appendix A.3).

    Parameters
    ----------
    airport : Airport
    n : int
        Number of flights (≥ 0).
    rng : numpy.random.Generator
    limits, settings, mix, displacement, pilot_model, wind_model
        See :mod:`~hier_intent.simulator.guidance` and :mod:`~hier_intent.simulator.operations`.
    wind : (float, float), optional, m/s
        One wind for every flight (default: drawn per flight).
    runway : str, optional
        Runway end in use for every flight (default: into the wind).
    sequences : list of sequences of str, optional
        Behavior chains, one per flight (then ``n`` must equal ``len(sequences)``); default drawn.
    id_prefix : str
        Flight ids are ``f"{id_prefix}-{k:04d}"``.
    progress : bool
    winds : sequence of (float, float), optional, m/s
        One wind per flight (``len == n``; replaces ``wind``), e.g. the daily traffic's wind at
        each flight's start (:mod:`~hier_intent.simulator.daily`).
    runways : sequence of str, optional
        One runway end in use per flight (``len == n``; replaces ``runway``).

    Returns
    -------
    list of TrueTrajectory
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    for name, per_flight in (("sequences", sequences), ("winds", winds), ("runways", runways)):
        if per_flight is not None and len(per_flight) != n:
            raise ValueError(f"got {len(per_flight)} {name} for n = {n} flights")
    plans = [sample_plan(airport, rng, flight_id=f"{id_prefix}-{k:04d}", mix=mix,
                         sequence=None if sequences is None else sequences[k],
                         wind=wind if winds is None else winds[k], runway=runway if runways is None else runways[k],
                         displacement=displacement, pilot_model=pilot_model, wind_model=wind_model,
                         limits=limits)
             for k in range(n)]
    return fly_plans(plans, limits, settings, airspace_radius_m=airport.airspace_radius_m, progress=progress)


def simulate_dataset(airport: Airport, n_ops: int, n_random: int, rng: np.random.Generator,
                     error_model: ADSBErrorModel | None = None, progress: bool = False, *,
                     limits: AircraftLimits = AircraftLimits(),
                     settings: GuidanceSettings = GuidanceSettings(),
                     mix: OperationMix = OperationMix(),
                     displacement: VFRDisplacement = VFRDisplacement(),
                     pilot_model: PilotModel = PilotModel(),
                     wind_model: WindModel = WindModel(),
                     traffic: str | None = None, sequences: Sequence[Sequence[str]] | None = None,
                     winds: Sequence[tuple[float, float]] | None = None,
                     runways: Sequence[str] | None = None) -> SimulatedDataset:
    """Simulate airport operations, random maneuvering flights and their ADS-B reports.

    The draws happen in a fixed order from ``rng`` (operations, random flights, then the
    measurement errors), so a seed fixes the whole data set.

    Parameters
    ----------
    airport : Airport
    n_ops : int
        Airport-operations flights (:func:`simulate_operations`), ids ``ops-0000``…
    n_random : int
        Random maneuvering flights
        (:func:`hier_intent.simulator.encounter.sample_random_trajectories`), ids ``rnd-0000``…
    rng : numpy.random.Generator
    error_model : ADSBErrorModel, optional
        Default ``ADSBErrorModel()`` (table 3.1).
    progress : bool
    limits, settings, mix, displacement, pilot_model, wind_model
        Passed to :func:`simulate_operations` (``limits`` also to the random flights).
    traffic : {"thesis", "windy", "daily"}, optional
        A named traffic (:func:`hier_intent.simulator.traffic.traffic_settings`): its settings,
        displacement, pilot and wind models, wind and runway replace the keywords' (which are the
        ``windy`` traffic's by default). None: the keywords as given. ``"daily"`` without
        ``sequences``: :func:`hier_intent.simulator.daily.simulate_daily` with its defaults (7
        days from ``DEFAULT_START``; the keywords other than ``error_model`` are not used).
    sequences, winds, runways : sequences of length ``n_ops``, optional
        Per-flight behavior chains, winds (m/s) and runway ends, passed to
        :func:`simulate_operations` (the daily traffic's schedule,
        :func:`hier_intent.simulator.daily.simulate_daily`).

    Returns
    -------
    SimulatedDataset
    """
    if n_ops < 0 or n_random < 0:
        raise ValueError(f"n_ops and n_random must be >= 0, got {n_ops}, {n_random}")
    if traffic == "daily" and sequences is None:  # the daily schedule draws the chains, winds and runways
        from .daily import simulate_daily
        return simulate_daily(airport, n_ops, n_random, rng, error_model=error_model, progress=progress)
    from ..measurement import simulate_reports  # lazy: optional heavy imports stay out of the package import
    model = ADSBErrorModel() if error_model is None else error_model
    wind = runway = None
    if traffic is not None:
        named = traffic_settings(traffic, airport)
        settings, displacement, pilot_model, wind_model = (named.settings, named.displacement, named.pilot_model,
                                                           named.wind_model)
        wind, runway = named.wind, named.runway
    ops = simulate_operations(airport, n_ops, rng, limits=limits, settings=settings, mix=mix,
                              displacement=displacement, pilot_model=pilot_model, wind_model=wind_model,
                              wind=wind, runway=runway, progress=progress, sequences=sequences, winds=winds,
                              runways=runways)
    rnd: list[TrueTrajectory] = []
    if n_random:
        from .encounter import sample_random_trajectories
        rnd = sample_random_trajectories(airport, n_random, rng, limits=limits, progress=progress)
        for k, tr in enumerate(rnd):
            tr.flight_id = f"rnd-{k:04d}"
    trajectories = ops + rnd
    ids = [tr.flight_id for tr in trajectories]
    if len(set(ids)) != len(ids):
        raise RuntimeError("duplicate flight ids in the simulated data set")
    reports = simulate_reports(trajectories, rng, model=model, elevation_m=airport.elevation_m)
    truth = truth_frame(trajectories)
    from .. import __version__
    meta = {
        "airport": airport.name,
        "package_version": __version__,
        "n_ops": int(n_ops),
        "n_random": int(n_random),
        "n_flights": len(trajectories),
        "n_reports": int(len(reports)),
        "operations": dict(Counter(tr.operation for tr in ops)),
        "runways_in_use": dict(Counter(str(tr.runway) for tr in ops)),
        "truncated_flights": [tr.flight_id for tr in ops if tr.extra.get("truncated")],
        "error_model": asdict(model),
        "limits": asdict(limits),
        "traffic": traffic,
        "simulator": {
            "wind": None if wind is None else list(wind), "runway": runway,
            "guidance": asdict(settings),
            "operation_mix": asdict(mix),
            "waypoint_displacement": asdict(displacement),
            "pilot_model": asdict(pilot_model),
            "wind_model": asdict(wind_model),
            "random_flights": "hier_intent.simulator.encounter.sample_random_trajectories (defaults)",
        },
    }
    return SimulatedDataset(reports=reports, truth=truth, meta=meta, trajectories=trajectories)
