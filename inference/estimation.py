"""State and mode estimation of many aircraft from ADS-B reports (thesis ch. 3): IMM + CUSUM MCPs.

Two APIs over the same batched kernels (:mod:`hier_intent.inference.imm`, :mod:`hier_intent.inference.kalman`,
:mod:`hier_intent.inference.changepoints`):

* streaming — :class:`FleetEstimator`: ``update(flight_ids, t, east, north, alt, v_east, v_north)``
  for any set of aircraft at a time; aircraft appear (first report initialises them) and leave
  (:meth:`FleetEstimator.remove`, :meth:`FleetEstimator.prune`); their states live in batched
  arrays, one slot per aircraft.
* offline — :func:`estimate_track` (one flight → :class:`TrackEstimate`) and
  :func:`estimate_tracks` (B aligned flights → :class:`BatchEstimate`, fully vectorised).

Per report and aircraft: horizontal IMM (CV/CT, correlated-noise filter), vertical IMM (CH/CD,
quantized-altitude filter), horizontal and vertical CUSUM (alg. 1) and the argmax detector.

Measurement configurations (:class:`HorizontalMeasurement`, :class:`AltitudeMeasurement`):

* ``HorizontalMeasurement.adsb(model)`` — position + velocity, Gauss–Markov errors, the default
  (M = diag(a, a, a, a), N = diag(σ_pos², σ_vel², σ_pos², σ_vel²), R = diag(0, 0.6², 0, 0.6²));
* ``HorizontalMeasurement.position_only(model)`` — position only with Gauss–Markov errors (velocity
  columns ignored, the filter estimates velocity);
* ``HorizontalMeasurement.position_white(sd)`` — position only with white noise of s.d. ``sd``
  (resampled real data; M = 0, i.e. the standard filter);
* ``AltitudeMeasurement(quantum_m=7.62, white_var_m2=2, n_cells=L)`` — quantized altitude
  (``quantum_m=0`` for an unquantized source).

Time handling and bad input (every case is counted in :attr:`FleetEstimator.counts` by its
:class:`ReportStatus` name; the filter state never becomes NaN):

* irregular steps: dt from the timestamps; A(dt), Q(dt), M = a^(dt/T), N = σ_rad² (1 − M²) and
  Π^(dt/T) follow it;
* gap: dt > ``max_gap_s`` → the aircraft is re-initialised from this report (``REINIT_GAP``);
* a report older than the aircraft's previous accepted one → rejected (``REJECT_OUT_OF_ORDER``);
  the same time again → rejected (``REJECT_DUPLICATE``); a non-finite time → ``REJECT_BAD_TIME``;
* a jump no aircraft can fly — horizontal distance from the last accepted position
  > ``max_speed_mps`` · Δt + ``jump_slack_m`` (250 kt + 100 m by default), or altitude change
  > ``max_vertical_speed_mps`` · Δt + ``vertical_jump_slack_m`` — → rejected as an outlier
  (``REJECT_OUTLIER``); after ``max_consecutive_outliers`` consecutive outliers the next
  inconsistent report re-initialises the aircraft (``REINIT_JUMP``: the "outliers" were the truth);
* NaN measurement values: the NaN components are skipped (predict only for them). Because the
  horizontal filter differences consecutive reports, a component must be finite in this *and* the
  previous accepted report to be used; a report whose values are all NaN is a pure prediction
  (``PREDICTED``; the CUSUM and argmax detectors skip reports of a plane without any measurement);
* a first report (or one after a gap) without a finite horizontal position and altitude cannot
  initialise the aircraft and is rejected (``REJECT_NO_POSITION``).

Rejected reports leave the aircraft's state untouched; the output row of a rejected report carries
the aircraft's current (unchanged) estimate, or NaN if it has none yet.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from enum import IntEnum

import numpy as np

from hier_intent.model import ADSBErrorModel
from hier_intent.units import DEG, FPM, KT, time_seconds

from .changepoints import (
    HORIZONTAL_CUSUM,
    VERTICAL_CUSUM,
    CusumParams,
    CusumState,
    cusum_step_bl,
    make_mode_change_points,
)
from .imm import (
    C_POS,
    C_POS_VEL,
    PlaneModel,
    horizontal_plane,
    imm_cycle_correlated_bl,
    imm_cycle_quantized_bl,
    vertical_plane,
)

__all__ = [
    "ReportStatus",
    "HorizontalMeasurement",
    "AltitudeMeasurement",
    "EstimatorConfig",
    "EstimateArrays",
    "ESTIMATE_FIELDS",
    "FleetUpdate",
    "FleetEstimator",
    "SlotPool",
    "TrackEstimate",
    "BatchEstimate",
    "estimate_track",
    "estimate_tracks",
    "DEFAULT_N_CELLS",
    "DEFAULT_MIN_TURN_RATE",
]

#: Quantization cells L of the Duan filter (a design choice). L = 1 (the cell centre as the measurement) gives
#: 30% false vertical detections; L = 4, 8, 16, 32 agree within Monte Carlo noise (P_detect at
#: 150 ft/min 0.29, 0.25, 0.24, 0.23; 200 runs): 8 (docs/estimation.md, "Tuning").
DEFAULT_N_CELLS = 8

#: Turn gate of CV→CT changes, rad/s [extension of alg. 1]. Without it a 2 kt/s longitudinal
#: acceleration is declared a turn after ≈ 10 s (goal: not within 25 s; thesis fig. 3-11). At the
#: CUSUM's detections (50 kt, 200 runs) the CT-mode turn rate is ≥ 1.2 °/s (1st percentile) for 2 °/s
#: turns and ≥ 2.1 °/s for 3 °/s, but ≤ 0.6 °/s (99th percentile of ≈ 2,000 gate calls; max 1.34) under
#: 2 kt/s; adding the mean heading rate since k_c removes the outliers: 300 runs each at 2 and 3 kt/s
#: without a false turn, turn detection at 50 kt unchanged (docs/estimation.md, "Turn gate").
DEFAULT_MIN_TURN_RATE = 1.0 * DEG


class ReportStatus(IntEnum):
    """What happened to a report (see the module docstring)."""

    UPDATED = 0
    INITIALISED = 1
    REINIT_GAP = 2
    REINIT_JUMP = 3
    PREDICTED = 4
    REJECT_OUT_OF_ORDER = 5
    REJECT_DUPLICATE = 6
    REJECT_OUTLIER = 7
    REJECT_BAD_TIME = 8
    REJECT_NO_POSITION = 9
    NO_REPORT = 10  # offline padding: the track has no report at this step


#: Storage suffixes of the CUSUM state, in :class:`hier_intent.inference.changepoints.CusumState` field order.
_CUSUM_KEYS = ("_mode", "_S", "_Smax", "_tmax", "_x", "_P", "_t0", "_musum", "_n", "_thi", "_xhi", "_Phi", "_D")

_ACCEPTED = (ReportStatus.UPDATED, ReportStatus.INITIALISED, ReportStatus.REINIT_GAP,
             ReportStatus.REINIT_JUMP, ReportStatus.PREDICTED)


@dataclass(frozen=True)
class HorizontalMeasurement:
    """Horizontal measurement model: y = C x + v_c + v_w with Gauss–Markov v_c (docs/thesis.md §2–§3).

    Attributes
    ----------
    kind : str
        ``"pos_vel"`` (y = [ξ, ξ̇, η, η̇]) or ``"pos"`` (y = [ξ, η]).
    correlation : tuple
        a per report period T for each component (0: white).
    stationary_var : tuple
        σ_rad² of each correlated component; N(dt) = σ_rad² (1 − a^(2 dt/T)) (= σ_pos², σ_vel² at T).
    white_var : tuple
        Diagonal of R (white noise the filter assumes; 0.6² on velocity in the thesis).
    period_s : float
        T.
    """

    kind: str
    correlation: tuple
    stationary_var: tuple
    white_var: tuple
    period_s: float = 1.0

    def __post_init__(self):
        if self.kind not in ("pos_vel", "pos"):
            raise ValueError(f"horizontal measurement kind must be 'pos_vel' or 'pos', got {self.kind!r}")
        m = 4 if self.kind == "pos_vel" else 2
        for name in ("correlation", "stationary_var", "white_var"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (m,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"{name} must be {m} finite non-negative values, got {getattr(self, name)}")
        a = np.asarray(self.correlation)
        if np.any(a >= 1.0):
            raise ValueError("Gauss–Markov correlations must be < 1")
        if np.any(self.noise(self.period_s)[1] + np.asarray(self.white_var) <= 0):
            raise ValueError("every measured component needs some noise (driving or white)")

    @property
    def C(self) -> np.ndarray:
        return C_POS_VEL if self.kind == "pos_vel" else C_POS

    @property
    def m(self) -> int:
        return 4 if self.kind == "pos_vel" else 2

    @property
    def has_velocity(self) -> bool:
        return self.kind == "pos_vel"

    def noise(self, dt):
        """M, N, R diagonals over dt: shape dt.shape + (m,)."""
        s = np.asarray(dt, float)[..., None] / self.period_s
        a = np.asarray(self.correlation)
        with np.errstate(divide="ignore"):
            M = np.where(a > 0, np.exp(s * np.log(np.where(a > 0, a, 1.0))), 0.0)  # a^(dt/T)
        N = np.asarray(self.stationary_var) * (1.0 - M * M)
        R = np.broadcast_to(np.asarray(self.white_var, float), M.shape)
        return M, N, R

    def initial_var(self) -> np.ndarray:
        """Variance of a single report's error, σ_rad² + R (initialisation)."""
        return np.asarray(self.stationary_var) + np.asarray(self.white_var)

    @classmethod
    def adsb(cls, model: ADSBErrorModel = ADSBErrorModel()) -> "HorizontalMeasurement":
        """The thesis's ADS-B model: position + velocity (or position only if the model has none)."""
        a = model.correlation
        sp, sv = model.position_radial_sd ** 2, model.velocity_radial_sd ** 2
        if not model.has_velocity:
            return cls.position_only(model)
        wv = model.velocity_white_sd_mps ** 2
        return cls("pos_vel", (a, a, a, a), (sp, sv, sp, sv), (0.0, wv, 0.0, wv), model.report_period_s)

    @classmethod
    def position_only(cls, model: ADSBErrorModel = ADSBErrorModel()) -> "HorizontalMeasurement":
        """Position only, Gauss–Markov errors of the model's NACp."""
        a = model.correlation
        sp = model.position_radial_sd ** 2
        return cls("pos", (a, a), (sp, sp), (0.0, 0.0), model.report_period_s)

    @classmethod
    def position_white(cls, sd_m: float, period_s: float = 1.0) -> "HorizontalMeasurement":
        """Position only with white noise of s.d. ``sd_m`` per axis (standard filter, M = 0)."""
        if not sd_m > 0:
            raise ValueError(f"position noise s.d. must be > 0, got {sd_m}")
        return cls("pos", (0.0, 0.0), (0.0, 0.0), (sd_m ** 2, sd_m ** 2), period_s)


@dataclass(frozen=True)
class AltitudeMeasurement:
    """Vertical measurement: y = z + v, v ~ N(0, R_v), reported quantized (Duan filter).

    Attributes
    ----------
    quantum_m : float
        Δ (25 ft = 7.62 m); 0 for an unquantized altitude.
    white_var_m2 : float
        R_v (2 m²).
    n_cells : int
        L cells of the Duan filter (:data:`DEFAULT_N_CELLS`).
    """

    quantum_m: float = 25.0 * 0.3048
    white_var_m2: float = 2.0
    n_cells: int = DEFAULT_N_CELLS

    def __post_init__(self):
        if not (self.quantum_m >= 0 and np.isfinite(self.quantum_m)):
            raise ValueError(f"altitude quantum must be ≥ 0, got {self.quantum_m}")
        if not self.white_var_m2 > 0:
            raise ValueError(f"altitude white noise variance must be > 0, got {self.white_var_m2}")
        if int(self.n_cells) < 1:
            raise ValueError(f"n_cells must be ≥ 1, got {self.n_cells}")

    @classmethod
    def adsb(cls, model: ADSBErrorModel = ADSBErrorModel(), n_cells: int = DEFAULT_N_CELLS):
        return cls(model.altitude_quantum_m, model.altitude_noise_var_m2, n_cells)

    def initial_var(self) -> float:
        return self.white_var_m2 + self.quantum_m ** 2 / 12.0


@dataclass(frozen=True)
class EstimatorConfig:
    """Everything the estimator needs; :meth:`thesis` gives the thesis's configuration.

    Attributes
    ----------
    horizontal, vertical : PlaneModel
        Hybrid models (:func:`hier_intent.inference.imm.horizontal_plane`,
        :func:`hier_intent.inference.imm.vertical_plane`).
    h_meas : HorizontalMeasurement
    v_meas : AltitudeMeasurement
    cusum_h, cusum_v : CusumParams
        Table 3.2.
    mu0_h, mu0_v : tuple or None
        Initial mode probabilities (None: the chain's stationary distribution). The CUSUM starts in
        argmax μ0 (ties → CV / CH), alg. 1 line 2.
    init_velocity_sd : float, m/s
        Prior s.d. of each velocity component when the first report has none (position-only).
    init_acceleration_sd : float, m/s²
        Prior s.d. of each acceleration component.
    init_vertical_speed_sd : float, m/s
        Prior s.d. of ż.
    max_gap_s : float, s
        Re-initialise after a longer gap between reports.
    max_speed_mps, jump_slack_m, max_vertical_speed_mps, vertical_jump_slack_m, max_consecutive_outliers :
        Outlier test (module docstring).
    covariance_form : {"standard", "joseph"}
        Covariance update of the correlated-noise filter (:mod:`hier_intent.inference.kalman`): P⁻ − K S Kᵀ
        symmetrised (default; tested symmetric PSD over 10,000 mixed IMM cycles) or Joseph form.
    min_turn_rate_rad_s : float or None, rad/s
        Turn gate ω_min (:data:`DEFAULT_MIN_TURN_RATE`): a CV→CT change the CUSUM declares is vetoed
        (no MCP; the CUSUM restarts in CV) unless the CT-mode filter's turn rate
        |ψ̇| = |ξ̇ η̈ − η̇ ξ̈| / V² and the mean turn rate since the change time, |ψ̂(k) − ψ̂(k_c)| / (k − k_c),
        both reach ω_min — so that sustained *longitudinal* acceleration, which a linear
        Wiener-acceleration CT fits as well as a turn, is not declared a turn. None: alg. 1 without gate.
    """

    horizontal: PlaneModel = field(default_factory=horizontal_plane)
    vertical: PlaneModel = field(default_factory=vertical_plane)
    h_meas: HorizontalMeasurement = field(default_factory=HorizontalMeasurement.adsb)
    v_meas: AltitudeMeasurement = field(default_factory=AltitudeMeasurement)
    cusum_h: CusumParams = HORIZONTAL_CUSUM
    cusum_v: CusumParams = VERTICAL_CUSUM
    mu0_h: tuple | None = None
    mu0_v: tuple | None = None
    init_velocity_sd: float = 50.0
    init_acceleration_sd: float = 1.0
    init_vertical_speed_sd: float = 1000.0 * FPM
    max_gap_s: float = 10.0
    max_speed_mps: float = 250.0 * KT
    jump_slack_m: float = 100.0
    max_vertical_speed_mps: float = 6000.0 * FPM
    vertical_jump_slack_m: float = 30.0
    max_consecutive_outliers: int = 3
    covariance_form: str = "standard"
    min_turn_rate_rad_s: float | None = DEFAULT_MIN_TURN_RATE

    def __post_init__(self):
        if self.covariance_form not in ("standard", "joseph"):
            raise ValueError(f"covariance_form must be 'standard' or 'joseph', got {self.covariance_form!r}")
        if self.horizontal.n != 6 or self.horizontal.r != 2:
            raise ValueError("the horizontal plane must have two modes on [ξ, ξ̇, ξ̈, η, η̇, η̈]")
        if self.vertical.n != 2 or self.vertical.r != 2:
            raise ValueError("the vertical plane must have two modes on [z, ż]")
        for name in ("init_velocity_sd", "init_acceleration_sd", "init_vertical_speed_sd", "max_gap_s",
                     "max_speed_mps", "max_vertical_speed_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.jump_slack_m < 0 or self.vertical_jump_slack_m < 0 or self.max_consecutive_outliers < 0:
            raise ValueError("jump slacks and max_consecutive_outliers must be ≥ 0")
        g = self.min_turn_rate_rad_s
        if g is not None and not (np.isfinite(g) and g >= 0):
            raise ValueError(f"min_turn_rate_rad_s must be ≥ 0 or None, got {g}")

    @classmethod
    def thesis(cls, error_model: ADSBErrorModel = ADSBErrorModel(), **overrides) -> "EstimatorConfig":
        """The thesis's estimator for an ADS-B error model (table 3.1), with optional overrides."""
        cfg = cls(h_meas=HorizontalMeasurement.adsb(error_model), v_meas=AltitudeMeasurement.adsb(error_model))
        return replace(cfg, **overrides) if overrides else cfg

    def log_mu0(self, plane: str) -> np.ndarray:
        mu0 = self.mu0_h if plane == "h" else self.mu0_v
        pm = self.horizontal if plane == "h" else self.vertical
        mu = pm.chain.stationary() if mu0 is None else np.asarray(mu0, float)
        if mu.shape != (2,) or np.any(mu <= 0) or not np.isclose(mu.sum(), 1.0):
            raise ValueError(f"initial mode probabilities must be two positive values summing to 1, got {mu0}")
        return np.log(mu)


@dataclass
class EstimateArrays:
    """The per-report estimator outputs every result class carries (leading axes: see the subclass).

    :class:`FleetUpdate` has one row per aircraft of a call (B,), :class:`TrackEstimate` one per
    report of a flight (K,), :class:`BatchEstimate` both (B, K); the trailing shapes below follow.

    Attributes
    ----------
    t : s
        Report times.
    status : int8
        :class:`ReportStatus` codes.
    x_h : (…, 6); P_h : (…, 6, 6) or None; mu_h : (…, 2)
        Combined horizontal estimate [ξ, ξ̇, ξ̈, η, η̇, η̈], covariance (None if not stored), P(CV), P(CT).
    x_v : (…, 2); P_v : (…, 2, 2) or None; mu_v : (…, 2)
        Vertical [z, ż], covariance, P(CH), P(CD).
    mode_h, mode_v : int8
        CUSUM steady-state modes after the report.
    argmax_h, argmax_v : int8
        Maximum-probability modes (eq. 3.71).
    argmax_changed_h, argmax_changed_v : bool
        The argmax detector declared a change at the report.
    """

    t: np.ndarray
    status: np.ndarray
    x_h: np.ndarray
    P_h: np.ndarray | None
    mu_h: np.ndarray
    x_v: np.ndarray
    P_v: np.ndarray | None
    mu_v: np.ndarray
    mode_h: np.ndarray
    mode_v: np.ndarray
    argmax_h: np.ndarray
    argmax_v: np.ndarray
    argmax_changed_h: np.ndarray
    argmax_changed_v: np.ndarray


#: Names of the :class:`EstimateArrays` fields, in order.
ESTIMATE_FIELDS = tuple(f.name for f in fields(EstimateArrays))


@dataclass
class FleetUpdate(EstimateArrays):
    """Result of :meth:`FleetEstimator.update`: :class:`EstimateArrays` of shape (B, …), rows in the
    order of the call's flight ids.

    Attributes
    ----------
    flight_ids : list of str
    mcps : list of ModeChangePoint
        CUSUM mode change points declared at this call (both planes).
    """

    flight_ids: list = field(default_factory=list)
    mcps: list = field(default_factory=list)


def _as_1d(name, v, B):
    if v is None:
        return np.full(B, np.nan)
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        a = np.full(B, float(a))
    if a.shape != (B,):
        raise ValueError(f"{name} must have shape ({B},), got {a.shape}")
    return a


_NO_SLOTS = np.empty(0, dtype=np.intp)


class SlotPool:
    """Aircraft ids ↔ slot indices of an owner's batched arrays (slots reused, capacity doubles).

    Used by :class:`FleetEstimator` and :class:`hier_intent.inference.tracker.IntentTracker`.

    Parameters
    ----------
    grow : callable ``(old_capacity, new_capacity) -> None``
        Resizes the owner's arrays along their slot axis, keeping slots ``[0, old_capacity)``.
    capacity : int
        Initial number of slots (at least 1).

    Attributes
    ----------
    slot : dict
        Id → slot of every aircraft held.
    ids : list
        Slot → id (``None`` for a free slot).
    """

    def __init__(self, grow, capacity: int):
        self._grow = grow
        self.slot: dict = {}
        self.ids: list = []
        self._free: list = []
        self.capacity = 0
        self._last = None
        self.grow(max(int(capacity), 1))

    def grow(self, new_capacity: int) -> None:
        """Enlarge to ``new_capacity`` slots."""
        old = self.capacity
        self._grow(old, new_capacity)
        self.ids.extend([None] * (new_capacity - old))
        self._free.extend(range(new_capacity - 1, old - 1, -1))
        self.capacity = new_capacity
        self._last = None

    def same_as_last(self, ids: list) -> bool:
        """True when ``ids`` equals the previous :meth:`assign` call's (common in streaming)."""
        return self._last is not None and ids == self._last[0]

    def assign(self, ids: list):
        """Slots of ``ids``, giving free slots to unknown ids.

        Returns
        -------
        slots : ndarray, shape (B,), intp
        fresh : ndarray, shape (F,), intp
            The slots newly given in this call (the owner resets their contents).
        """
        if self.same_as_last(ids):
            return self._last[1], _NO_SLOTS
        slots = np.empty(len(ids), dtype=np.intp)
        fresh = []
        get = self.slot.get
        for i, f in enumerate(ids):
            s = get(f)
            if s is None:
                if not self._free:
                    self.grow(2 * self.capacity)
                s = self._free.pop()
                self.slot[f] = s
                self.ids[s] = f
                fresh.append(s)
            slots[i] = s
        self._last = (list(ids), slots)
        return slots, np.asarray(fresh, dtype=np.intp)

    def release(self, ids) -> np.ndarray:
        """Free the slots of ``ids`` (unknown ids raise ``KeyError``); returns the freed slots."""
        freed = []
        for f in list(ids):
            s = self.slot.pop(f)
            self.ids[s] = None
            self._free.append(s)
            freed.append(s)
        self._last = None
        return np.asarray(freed, dtype=np.intp)


def _same_dt_groups(rows: np.ndarray, dt: np.ndarray) -> list:
    """The stepping rows split so that the rows at the batch's most common dt step together.

    One dt for the whole call takes the cached scalar-dt matrices (:meth:`FleetEstimator._mats`),
    several take the per-aircraft (B,) path, and the two round differently (≈ 1e-13). Stepping the
    rows at the common dt (1 s for ADS-B) apart from the others keeps each aircraft's result the
    same whatever other aircraft its call holds (e.g. one with a gap or a clock fault).
    """
    if not len(rows):
        return []
    d = dt[rows]
    if np.all(d == d[0]):
        return [rows]
    vals, counts = np.unique(d, return_counts=True)
    common = d == vals[np.argmax(counts)]
    return [rows[common], rows[~common]]


class FleetEstimator:
    """Streaming IMM + CUSUM estimator of a fleet of aircraft (batched arrays, one slot per aircraft).

    States live in batch-last arrays (aircraft axis last; :mod:`hier_intent.inference.kalman`), one slot per
    aircraft; every :meth:`update` runs the two planes' IMM cycles, both CUSUM detectors and the argmax
    detector for all its aircraft in O(1) numpy calls.

    Parameters
    ----------
    config : EstimatorConfig, optional
        Default :meth:`EstimatorConfig.thesis`.
    capacity : int
        Initial number of slots (grows by doubling).

    Examples
    --------
    >>> est = FleetEstimator()
    >>> out = est.update(["a", "b"], 0.0, east=[0, 500], north=[0, 0], alt=[300, 300],
    ...                  v_east=[25, 0], v_north=[0, 25])
    >>> out = est.update(["a", "b"], 1.0, east=[25, 500], north=[0, 25], alt=[300, 300],
    ...                  v_east=[25, 0], v_north=[0, 25])
    >>> out.status.tolist()
    [0, 0]
    """

    def __init__(self, config: EstimatorConfig | None = None, capacity: int = 64):
        self.config = config if config is not None else EstimatorConfig.thesis()
        self._a: dict = {}
        self._cache: dict = {}
        self.counts = {s.name: 0 for s in ReportStatus}
        self._lmu0_h = self.config.log_mu0("h")
        self._lmu0_v = self.config.log_mu0("v")
        # alg. 1 line 2: m_s(0) = argmax μ(0), ties (within rounding) → CV / CH
        self._m0_h = np.int8(0 if self._lmu0_h[0] >= self._lmu0_h[1] - 1e-9 else 1)
        self._m0_v = np.int8(0 if self._lmu0_v[0] >= self._lmu0_v[1] - 1e-9 else 1)
        self._h_idx = np.array([0, 1, 3, 4]) if self.config.h_meas.has_velocity else np.array([0, 3])
        self._gate_rate = self.config.min_turn_rate_rad_s
        #: CUSUM changes vetoed by the turn gate, per plane (:attr:`EstimatorConfig.min_turn_rate_rad_s`).
        self.vetoed = {"horizontal": 0, "vertical": 0}
        self._pool = SlotPool(self._grow_arrays, capacity)

    # ------------------------------------------------------------------ storage (slot axis last)
    def _spec(self):
        m = self.config.h_meas.m
        return {
            "init": ((), bool), "t_last": ((), float),
            "lmu_h": ((2,), float), "xh": ((2, 6), float), "Ph": ((2, 6, 6), float),
            "xh_c": ((6,), float), "Ph_c": ((6, 6), float), "yprev": ((m,), float),
            "lmu_v": ((2,), float), "xv": ((2, 2), float), "Pv": ((2, 2, 2), float),
            "xv_c": ((2,), float), "Pv_c": ((2, 2), float),
            "last_pos": ((2,), float), "last_pos_t": ((), float), "last_alt": ((), float),
            "last_alt_t": ((), float), "n_out": ((), np.int64),
            "ch_mode": ((), np.int8), "ch_S": ((), float), "ch_Smax": ((), float), "ch_tmax": ((), float),
            "ch_x": ((6,), float), "ch_P": ((6, 6), float), "ch_t0": ((), float),
            "ch_musum": ((), float), "ch_n": ((), float), "ch_thi": ((), float),
            "ch_xhi": ((6,), float), "ch_Phi": ((6, 6), float), "ch_D": ((), float),
            "cv_mode": ((), np.int8), "cv_S": ((), float), "cv_Smax": ((), float), "cv_tmax": ((), float),
            "cv_x": ((2,), float), "cv_P": ((2, 2), float), "cv_t0": ((), float),
            "cv_musum": ((), float), "cv_n": ((), float), "cv_thi": ((), float),
            "cv_xhi": ((2,), float), "cv_Phi": ((2, 2), float), "cv_D": ((), float),
            "am_h": ((), np.int8), "am_v": ((), np.int8),
        }

    def _grow_arrays(self, old, new_cap):
        for k, (shape, dt) in self._spec().items():
            arr = np.zeros(shape + (new_cap,), dtype=dt)
            if old:
                arr[..., :old] = self._a[k]
            self._a[k] = arr

    def _slots_for(self, flight_ids):
        slots, fresh = self._pool.assign(flight_ids)
        if fresh.size:
            self._a["init"][fresh] = False
        return slots

    @property
    def flight_ids(self) -> list:
        """Ids of the aircraft currently tracked."""
        return list(self._pool.slot)

    def __len__(self) -> int:
        return len(self._pool.slot)

    def __contains__(self, flight_id) -> bool:
        return flight_id in self._pool.slot

    def remove(self, flight_ids) -> None:
        """Forget aircraft (their slots are reused). Unknown ids raise ``KeyError``."""
        self._a["init"][self._pool.release(flight_ids)] = False

    def prune(self, t_now: float, max_age_s: float) -> list:
        """Remove aircraft whose last accepted report is older than ``t_now − max_age_s``; return their ids."""
        a = self._a
        old = [f for f, s in self._pool.slot.items() if (not a["init"][s]) or a["t_last"][s] < t_now - max_age_s]
        self.remove(old)
        return old

    def state(self, flight_id) -> dict:
        """Copy of one aircraft's estimator state (combined estimates, mode probabilities, CUSUM)."""
        s = self._pool.slot[flight_id]
        a = self._a
        return {"t": float(a["t_last"][s]), "initialised": bool(a["init"][s]),
                "x_h": a["xh_c"][:, s].copy(), "P_h": a["Ph_c"][:, :, s].copy(), "mu_h": np.exp(a["lmu_h"][:, s]),
                "x_v": a["xv_c"][:, s].copy(), "P_v": a["Pv_c"][:, :, s].copy(), "mu_v": np.exp(a["lmu_v"][:, s]),
                "mode_h": int(a["ch_mode"][s]), "mode_v": int(a["cv_mode"][s]),
                "cusum_h": float(a["ch_S"][s]), "cusum_v": float(a["cv_S"][s]),
                "x_h_modes": a["xh"][..., s].copy(), "P_h_modes": a["Ph"][..., s].copy(),
                "x_v_modes": a["xv"][..., s].copy(), "P_v_modes": a["Pv"][..., s].copy()}

    # ------------------------------------------------------------------ public update
    def update(self, flight_ids, t, east, north, alt, v_east=None, v_north=None) -> FleetUpdate:
        """Process one report of each of several aircraft.

        Parameters
        ----------
        flight_ids : sequence of hashable (B,)
            Distinct ids; unknown ids start new tracks.
        t : float or (B,) s
            Report times (per aircraft, or one for all).
        east, north, alt : (B,) m
            Reported ENU position and altitude (altitude above the field, quantized as reported).
        v_east, v_north : (B,) m/s, optional
            Reported velocity (None or NaN where the source has none).

        Returns
        -------
        FleetUpdate

        Raises
        ------
        ValueError
            Duplicate ids within the call, or array shapes that do not match the ids.
        """
        ids = flight_ids if isinstance(flight_ids, list) else list(flight_ids)
        B = len(ids)
        if not self._pool.same_as_last(ids) and len(set(ids)) != B:
            raise ValueError("flight_ids of one update must be distinct")
        t = _as_1d("t", t, B)
        cols = [_as_1d(n, v, B) for n, v in
                (("east", east), ("north", north), ("alt", alt), ("v_east", v_east), ("v_north", v_north))]
        slots = self._slots_for(ids)
        return self._update_slots(slots, t, *cols, ids=ids)

    # ------------------------------------------------------------------ core
    def _mats(self, dt):
        """Per-step model matrices for the batch-last cores; dt scalar (cached) or (B,)."""
        cfg = self.config
        if np.ndim(dt) == 0:
            key = float(dt)
            hit = self._cache.get(key)
            if hit is not None:
                return hit
        Ah, Qh = cfg.horizontal.transition_bl(dt)
        Av, Qv = cfg.vertical.transition_bl(dt)
        Pih = cfg.horizontal.chain.power_bl(dt)
        Piv = cfg.vertical.chain.power_bl(dt)
        M, N, R = cfg.h_meas.noise(dt)
        if np.ndim(dt) != 0:
            M, N, R = (np.ascontiguousarray(v.T) for v in (M, N, R))
        out = (Ah, Qh, Av, Qv, Pih, Piv, M, N, R)
        if np.ndim(dt) == 0:
            if len(self._cache) > 256:
                self._cache.clear()
            self._cache[key] = out
        return out

    def _h_meas_vec(self, e, n, ve, vn):
        """(m, B) horizontal measurement vectors."""
        if self.config.h_meas.has_velocity:
            return np.stack([e, ve, n, vn])
        return np.stack([e, n])

    def _turn_gate(self, x_ct, x_now, t_now, rr):
        """Gate of CV→CT changes (:attr:`EstimatorConfig.min_turn_rate_rad_s`): ``gate(d, old_mode, t_c, x_c)``
        for :func:`hier_intent.inference.changepoints.cusum_step_bl`, from the CT-mode posterior ``x_ct (6, B)`` and the
        combined estimate ``x_now (6, B)`` at ``t_now (B,)``. Both turn-rate tests must pass; below 1 m/s
        the heading is undefined and nothing is vetoed."""
        w_min = self._gate_rate

        def gate(d, old_mode, t_c, x_c):
            xc = x_ct[:, rr][:, d]
            ve, ae, vn, an = xc[1], xc[2], xc[4], xc[5]
            v2 = ve * ve + vn * vn
            rate_ok = np.abs(ve * an - vn * ae) >= w_min * v2  # CT filter: |ψ̇| = |ξ̇ η̈ − η̇ ξ̈| / V² ≥ ω_min
            xn = x_now[:, rr][:, d]
            dpsi = np.abs(np.angle(np.exp(1j * (np.arctan2(xn[1], xn[4]) - np.arctan2(x_c[1], x_c[4])))))
            heading_ok = dpsi >= w_min * np.maximum(t_now[rr][d] - t_c, 1.0)  # mean |ψ̇| since k_c ≥ ω_min
            slow = (v2 < 1.0) | (xn[1] ** 2 + xn[4] ** 2 < 1.0) | (x_c[1] ** 2 + x_c[4] ** 2 < 1.0)
            return (old_mode != 0) | slow | (rate_ok & heading_ok)

        return gate

    def _initialise(self, s, t, e, n, z, ve, vn):
        """Initialise slots ``s`` (index array) from their reports."""
        cfg = self.config
        a = self._a
        k = len(s)
        iv = cfg.h_meas.initial_var()
        x = np.zeros((6, k))
        P = np.zeros((6, 6, k))
        x[0], x[3] = e, n
        P[0, 0] = P[3, 3] = iv[0]
        vel_var_default = cfg.init_velocity_sd ** 2
        if cfg.h_meas.has_velocity:
            for v, col in ((ve, 1), (vn, 4)):
                ok = np.isfinite(v)
                x[col] = np.where(ok, v, 0.0)
                P[col, col] = np.where(ok, iv[1], vel_var_default)
        else:
            P[1, 1] = P[4, 4] = vel_var_default
        P[2, 2] = P[5, 5] = cfg.init_acceleration_sd ** 2
        xv = np.stack([z, np.zeros(k)])
        Pv = np.zeros((2, 2, k))
        Pv[0, 0] = cfg.v_meas.initial_var()
        Pv[1, 1] = cfg.init_vertical_speed_sd ** 2
        a["init"][s] = True
        a["t_last"][s] = t
        a["lmu_h"][:, s] = self._lmu0_h[:, None]
        a["lmu_v"][:, s] = self._lmu0_v[:, None]
        a["xh"][..., s] = x[None]
        a["Ph"][..., s] = P[None]
        a["xh_c"][..., s] = x
        a["Ph_c"][..., s] = P
        a["xv"][..., s] = xv[None]
        a["Pv"][..., s] = Pv[None]
        a["xv_c"][..., s] = xv
        a["Pv_c"][..., s] = Pv
        a["yprev"][:, s] = self._h_meas_vec(e, n, ve, vn)
        a["last_pos"][:, s] = np.stack([e, n])
        a["last_pos_t"][s] = t
        a["last_alt"][s] = z
        a["last_alt_t"][s] = t
        a["n_out"][s] = 0
        for p, m0, xx, PP in (("ch", self._m0_h, x, P), ("cv", self._m0_v, xv, Pv)):
            a[p + "_mode"][s] = m0
            a[p + "_S"][s] = 0.0
            a[p + "_Smax"][s] = 0.0
            a[p + "_tmax"][s] = t
            a[p + "_t0"][s] = t
            a[p + "_musum"][s] = 0.0
            a[p + "_n"][s] = 0.0
            a[p + "_thi"][s] = t
            a[p + "_xhi"][..., s] = xx
            a[p + "_Phi"][..., s] = PP
            a[p + "_D"][s] = 0.0
            a[p + "_x"][..., s] = xx
            a[p + "_P"][..., s] = PP
        a["am_h"][s] = self._m0_h
        a["am_v"][s] = self._m0_v

    def _classify(self, slots, t, e, n, z):
        """Status of each report before the jump test (module docstring) and dt since the slot's last one.

        Returns ``status (B,) int8``, ``normal`` ((B,) bool of the reports that step, or None when all
        do — the common case) and ``dt (B,)``.
        """
        cfg = self.config
        a = self._a
        B = len(slots)
        init = a["init"][slots]
        finite_t = np.isfinite(t)
        with np.errstate(invalid="ignore"):
            dt = t - a["t_last"][slots]
        if init.all() and finite_t.all() and np.all(dt > 0) and np.all(dt <= cfg.max_gap_s):
            return np.zeros(B, dtype=np.int8), None, dt  # the common case: every aircraft steps
        status = np.full(B, ReportStatus.UPDATED, dtype=np.int8)
        has_fix = np.isfinite(e) & np.isfinite(n) & np.isfinite(z)
        status[~finite_t] = ReportStatus.REJECT_BAD_TIME
        ok = finite_t & init
        status[ok & (dt < 0)] = ReportStatus.REJECT_OUT_OF_ORDER
        status[ok & (dt == 0)] = ReportStatus.REJECT_DUPLICATE
        gap = ok & (dt > cfg.max_gap_s)
        want_init = (finite_t & ~init) | gap
        wi = want_init & has_fix
        status[wi] = np.where(gap[wi], ReportStatus.REINIT_GAP, ReportStatus.INITIALISED)
        status[want_init & ~has_fix] = ReportStatus.REJECT_NO_POSITION
        return status, ok & (dt > 0) & ~gap, dt

    def _jump_test(self, rows_n, slots, t, e, n, z, status):
        """Outlier (jump) test of the stepping rows against the last accepted position / altitude.

        Marks ``REJECT_OUTLIER`` / ``REINIT_JUMP`` in ``status`` and returns the rows that step.
        """
        if not len(rows_n):
            return rows_n
        cfg = self.config
        a = self._a
        s_n = slots[rows_n]
        lp = a["last_pos"][:, s_n]
        tn = t[rows_n]
        with np.errstate(invalid="ignore"):
            de, dn_ = e[rows_n] - lp[0], n[rows_n] - lp[1]
            lim = cfg.max_speed_mps * (tn - a["last_pos_t"][s_n]) + cfg.jump_slack_m
            jump = de * de + dn_ * dn_ > lim * lim
            limz = cfg.max_vertical_speed_mps * (tn - a["last_alt_t"][s_n]) + cfg.vertical_jump_slack_m
            jump |= np.abs(z[rows_n] - a["last_alt"][s_n]) > limz  # NaN compares False: no test
        if not jump.any():
            a["n_out"][s_n] = 0
            return rows_n
        nout = np.where(jump, a["n_out"][s_n] + 1, 0)
        fix = np.isfinite(e[rows_n]) & np.isfinite(n[rows_n]) & np.isfinite(z[rows_n])
        reinit = jump & (nout > cfg.max_consecutive_outliers) & fix
        a["n_out"][s_n] = np.where(reinit, 0, nout)
        status[rows_n[jump & ~reinit]] = ReportStatus.REJECT_OUTLIER
        status[rows_n[reinit]] = ReportStatus.REINIT_JUMP
        return rows_n[~jump]

    def _update_slots(self, slots, t, e, n, z, ve, vn, ids=None) -> FleetUpdate:
        a = self._a
        B = len(slots)
        status, normal, dt = self._classify(slots, t, e, n, z)
        step_rows = self._jump_test(np.arange(B) if normal is None else np.flatnonzero(normal), slots, t, e, n, z,
                                    status)
        mcps: list = []
        am_changed = (np.zeros(B, bool), np.zeros(B, bool))
        for rows in _same_dt_groups(step_rows, dt):  # issue #17: an aircraft's step never depends on the batch
            mcps += self._step(rows, slots, t, dt, e, n, z, ve, vn, status, ids, am_changed)
        if normal is not None:
            do_init = (status == ReportStatus.INITIALISED) | (status == ReportStatus.REINIT_GAP) | \
                (status == ReportStatus.REINIT_JUMP)
        else:
            do_init = status == ReportStatus.REINIT_JUMP
        if do_init.any():
            i = np.flatnonzero(do_init)
            self._initialise(slots[i], t[i], e[i], n[i], z[i], ve[i], vn[i])
        # ---- counts and outputs (leading-batch copies)
        bc = np.bincount(status, minlength=len(ReportStatus))
        for s_, c in zip(ReportStatus, bc, strict=True):
            if c:
                self.counts[s_.name] += int(c)
        sl = slots
        if B > 1 and slots[-1] - slots[0] == B - 1 and np.all(np.diff(slots) == 1):
            sl = slice(int(slots[0]), int(slots[-1]) + 1)
        out = {k: np.moveaxis(a[k][..., sl].copy() if isinstance(sl, slice) else a[k][..., sl], -1, 0)
               for k in ("xh_c", "Ph_c", "lmu_h", "xv_c", "Pv_c", "lmu_v")}
        init_now = a["init"][slots]
        if not init_now.all():
            for k in out:
                out[k][~init_now] = np.nan
        return FleetUpdate(
            flight_ids=ids if ids is not None else [self._pool.ids[s] for s in slots], t=t, status=status,
            x_h=out["xh_c"], P_h=out["Ph_c"], mu_h=np.exp(out["lmu_h"]),
            x_v=out["xv_c"], P_v=out["Pv_c"], mu_v=np.exp(out["lmu_v"]),
            mode_h=a["ch_mode"][slots], mode_v=a["cv_mode"][slots], argmax_h=a["am_h"][slots],
            argmax_v=a["am_v"][slots], argmax_changed_h=am_changed[0], argmax_changed_v=am_changed[1],
            mcps=mcps)

    def _step(self, rows, slots, t, dt, e, n, z, ve, vn, status, ids, am_changed):
        """IMM + CUSUM + argmax for the report rows ``rows`` (all valid, 0 < dt ≤ max gap)."""
        cfg = self.config
        a = self._a
        s = slots[rows]
        if len(s) == 1 or (s[-1] - s[0] == len(s) - 1 and np.all(np.diff(s) == 1)):
            sel = slice(int(s[0]), int(s[-1]) + 1)  # contiguous slots → views, no gathers
        else:
            sel = s
        tr = t[rows]
        dtr = dt[rows]
        d0 = dtr[0]
        dt_arg = float(d0) if np.all(dtr == d0) else dtr
        Ah, Qh, Av, Qv, Pih, Piv, M, N, R = self._mats(dt_arg)
        er, nr, zr = e[rows], n[rows], z[rows]
        y = self._h_meas_vec(er, nr, ve[rows], vn[rows])
        yprev = a["yprev"][:, sel]
        hres = imm_cycle_correlated_bl(a["lmu_h"][:, sel], a["xh"][..., sel], a["Ph"][..., sel], Pih, Ah, Qh,
                                       y, yprev, self._h_idx, M, N, R, form=cfg.covariance_form)
        vm = cfg.v_meas
        vres = imm_cycle_quantized_bl(a["lmu_v"][:, sel], a["xv"][..., sel], a["Pv"][..., sel], Piv, Av, Qv, zr,
                                      vm.white_var_m2, vm.quantum_m, int(vm.n_cells))
        for pl, res in (("h", hres), ("v", vres)):
            a["lmu_" + pl][:, sel] = res.log_mu
            a["x" + pl][..., sel] = res.x
            a["P" + pl][..., sel] = res.P
            a[f"x{pl}_c"][..., sel] = res.x_comb
            a[f"P{pl}_c"][..., sel] = res.P_comb
        a["t_last"][sel] = tr
        # planes that used a measurement this report (before yprev is overwritten)
        fin_y = np.isfinite(y)
        used_h = np.any(fin_y & np.isfinite(yprev), axis=0)
        a["yprev"][:, sel] = y
        used_v = np.isfinite(zr)
        self._record_fixes(sel, s, tr, er, nr, zr, fin_y[0] & fin_y[2 if cfg.h_meas.has_velocity else 1], used_v)
        pred_only = ~used_h & ~used_v
        if pred_only.any():
            status[rows[pred_only]] = ReportStatus.PREDICTED
        gate = None
        if self._gate_rate is not None:
            gate = lambda rr: self._turn_gate(hres.x[1], hres.x_comb, tr, rr)  # noqa: E731
        ctx = (sel, s, rows, slots, t, ids, am_changed)
        return (self._detect("ch", "horizontal", hres, used_h, cfg.cusum_h, 0, gate, ctx)
                + self._detect("cv", "vertical", vres, used_v, cfg.cusum_v, 1, None, ctx))

    def _record_fixes(self, sel, s, tr, er, nr, zr, fin, finz):
        """Last accepted finite position / altitude and their times, for the jump test."""
        a = self._a
        if fin.all():
            a["last_pos"][:, sel] = np.stack([er, nr])
            a["last_pos_t"][sel] = tr
        elif fin.any():
            a["last_pos"][:, s[fin]] = np.stack([er[fin], nr[fin]])
            a["last_pos_t"][s[fin]] = tr[fin]
        if finz.all():
            a["last_alt"][sel] = zr
            a["last_alt_t"][sel] = tr
        elif finz.any():
            a["last_alt"][s[finz]] = zr[finz]
            a["last_alt_t"][s[finz]] = tr[finz]

    def _detect(self, p, plane, res, used, params, ami, gate, ctx) -> list:
        """The argmax detector and the CUSUM (alg. 1) of one plane for the rows whose plane was measured.

        ``p`` is the storage prefix (``"ch"`` / ``"cv"``), ``res`` the plane's IMM result, ``used`` (n,)
        the rows that used a measurement, ``ami`` 0 / 1 the plane's slot in ``am_changed``, ``gate``
        None or ``gate(rr)`` building the CUSUM's turn gate for the used rows. Returns the plane's MCPs.
        """
        sel, s, rows, slots, t, ids, am_changed = ctx
        a = self._a
        tr = t[rows]
        amk = ("am_h", "am_v")[ami]
        mu = np.exp(res.log_mu)
        am = (res.log_mu[1] > res.log_mu[0]).astype(np.int8)  # argmax μ (ties → CV / CH)
        prev = a[amk][sel]
        changed = (am != prev) & used
        a[amk][sel] = np.where(used, am, prev)
        am_changed[ami][rows] = changed
        if used.all():
            ss, rr = sel, slice(None)
        else:
            ss, rr = s[used], used
        st = CusumState(*(a[p + k_][..., ss] for k_ in _CUSUM_KEYS))
        st, det, ch = cusum_step_bl(st, tr[rr], mu[:, rr], res.x_comb[:, rr], res.P_comb[..., rr], params,
                                    gate=None if gate is None else gate(rr))
        if not isinstance(ss, slice):  # gathered copies: write back
            for k_, arr in zip(_CUSUM_KEYS, st, strict=True):
                a[p + k_][..., ss] = arr
        if "vetoed" in ch:
            self.vetoed[plane] += len(ch["vetoed"])
        if not det.any():
            return []
        di = np.flatnonzero(det)
        grow = rows[di] if isinstance(rr, slice) else rows[np.flatnonzero(used)[di]]
        fids = [ids[g] if ids is not None else self._pool.ids[slots[g]] for g in grow]
        return make_mode_change_points(fids, plane, ch["old_mode"], ch["new_mode"], ch["t_change"], t[grow], ch["x"],
                                       ch["P"])


# ====================================================================== offline API
@dataclass
class TrackEstimate(EstimateArrays):
    """Per-report estimates of one flight: :class:`EstimateArrays` of K reports, in input order
    (rows of rejected reports repeat the current estimate).

    Attributes
    ----------
    flight_id : str
    mcps : list of ModeChangePoint
        CUSUM MCPs of both planes, in order of detection.
    counts : dict
        Reports per :class:`ReportStatus` name.
    """

    flight_id: str = "0"
    mcps: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def position(self) -> np.ndarray:
        """(K, 3) estimated [east, north, altitude], m."""
        return np.column_stack([self.x_h[:, 0], self.x_h[:, 3], self.x_v[:, 0]])

    @property
    def velocity(self) -> np.ndarray:
        """(K, 3) estimated [v_east, v_north, v_up], m/s."""
        return np.column_stack([self.x_h[:, 1], self.x_h[:, 4], self.x_v[:, 1]])

    def mcps_of(self, plane: str) -> list:
        """CUSUM MCPs of one plane (``"horizontal"`` or ``"vertical"``)."""
        return [m for m in self.mcps if m.plane == plane]

    def argmax_mcps(self, plane: str) -> list:
        """The argmax detector's change points (t_change = t_detect = the report's time)."""
        if plane == "horizontal":
            ch, modes, x, P = self.argmax_changed_h, self.argmax_h, self.x_h, self.P_h
        elif plane == "vertical":
            ch, modes, x, P = self.argmax_changed_v, self.argmax_v, self.x_v, self.P_v
        else:
            raise ValueError(f"plane must be 'horizontal' or 'vertical', got {plane!r}")
        k = np.flatnonzero(ch)
        if not len(k):
            return []
        cov = P[k] if P is not None else np.full((len(k),) + (x.shape[1],) * 2, np.nan)
        return make_mode_change_points([self.flight_id] * len(k), plane, 1 - modes[k], modes[k], self.t[k],
                                       self.t[k], x[k], cov)


@dataclass
class BatchEstimate(EstimateArrays):
    """Estimates of B flights over K aligned steps: :class:`EstimateArrays` of shape (B, K, …);
    steps without a report have status ``NO_REPORT`` and NaN estimates.

    Attributes
    ----------
    flight_ids : list of str
    mcps : list of list of ModeChangePoint
        Per flight.
    counts : list of dict
        Per flight, reports per :class:`ReportStatus` name.
    """

    flight_ids: list = field(default_factory=list)
    mcps: list = field(default_factory=list)
    counts: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.flight_ids)

    def track(self, i: int) -> TrackEstimate:
        """Flight i as a :class:`TrackEstimate` (all K steps, including ``NO_REPORT`` rows)."""
        rows = {k: None if getattr(self, k) is None else getattr(self, k)[i] for k in ESTIMATE_FIELDS}
        return TrackEstimate(**rows, flight_id=self.flight_ids[i], mcps=list(self.mcps[i]),
                             counts=dict(self.counts[i]))


#: Offline storage of :func:`estimate_tracks`: field → (trailing shape, dtype, value of a step without a report).
_OFFLINE_STORAGE = {
    "status": ((), np.int8, ReportStatus.NO_REPORT), "x_h": ((6,), float, np.nan), "P_h": ((6, 6), float, np.nan),
    "mu_h": ((2,), float, np.nan), "x_v": ((2,), float, np.nan), "P_v": ((2, 2), float, np.nan),
    "mu_v": ((2,), float, np.nan), "mode_h": ((), np.int8, 0), "mode_v": ((), np.int8, 0),
    "argmax_h": ((), np.int8, 0), "argmax_v": ((), np.int8, 0), "argmax_changed_h": ((), bool, False),
    "argmax_changed_v": ((), bool, False),
}


def estimate_tracks(t, east, north, alt, v_east=None, v_north=None, *, config: EstimatorConfig | None = None,
                    flight_ids=None, store_covariances: bool = True) -> BatchEstimate:
    """Run the estimator over B flights in lockstep (one batched update per step).

    Parameters
    ----------
    t : (K,) or (B, K) s
        Report times (shared or per flight); NaN = no report at that step (padding).
    east, north, alt : (B, K) m
    v_east, v_north : (B, K) m/s, optional
    config : EstimatorConfig, optional
    flight_ids : list of str, optional
        Default ``"0", "1", ...``.
    store_covariances : bool
        Keep P_h, P_v per step (B K 40 floats); False for long runs.

    Returns
    -------
    BatchEstimate
    """
    east = np.atleast_2d(np.asarray(east, float))
    B, K = east.shape
    north, alt = (np.asarray(v, float).reshape(B, K) for v in (north, alt))
    v_east = np.full((B, K), np.nan) if v_east is None else np.asarray(v_east, float).reshape(B, K)
    v_north = np.full((B, K), np.nan) if v_north is None else np.asarray(v_north, float).reshape(B, K)
    t = time_seconds(t)
    t = np.broadcast_to(t, (B, K)) if t.ndim == 1 else np.asarray(t).reshape(B, K)
    ids = [str(i) for i in range(B)] if flight_ids is None else [str(f) for f in flight_ids]
    if len(ids) != B:
        raise ValueError(f"{len(ids)} flight ids for {B} flights")
    est = FleetEstimator(config, capacity=B)
    slots = est._slots_for(ids)
    pos = {f: i for i, f in enumerate(ids)}
    out = {name: np.full((B, K) + shape, fill, dtype) for name, (shape, dtype, fill) in _OFFLINE_STORAGE.items()
           if store_covariances or name not in ("P_h", "P_v")}
    mcps = [[] for _ in range(B)]
    for k in range(K):
        tk = t[:, k]
        have = np.isfinite(tk)
        if have.all():
            r = slice(None)
            sl = slots
            rid = ids
        elif have.any():
            r = np.flatnonzero(have)
            sl = slots[r]
            rid = [ids[i] for i in r]
        else:
            continue
        u = est._update_slots(sl, tk[r], east[r, k], north[r, k], alt[r, k], v_east[r, k], v_north[r, k], ids=rid)
        for name, arr in out.items():
            arr[r, k] = getattr(u, name)
        for m in u.mcps:
            mcps[pos[m.flight_id]].append(m)
    counts = []
    for i in range(B):
        bc = np.bincount(out["status"][i], minlength=len(ReportStatus))
        counts.append({s.name: int(c) for s, c in zip(ReportStatus, bc, strict=True) if s != ReportStatus.NO_REPORT})
    return BatchEstimate(t=np.array(t, float), **{k: out.get(k) for k in ESTIMATE_FIELDS if k != "t"},
                         flight_ids=ids, mcps=mcps, counts=counts)


def estimate_track(track=None, *, t=None, east=None, north=None, alt=None, v_east=None, v_north=None,
                   config: EstimatorConfig | None = None, flight_id: str | None = None,
                   store_covariances: bool = True) -> TrackEstimate:
    """Estimate one flight offline, report by report in the given order.

    Parameters
    ----------
    track : hier_intent.io.Track, DataFrame or mapping, optional
        One flight: a ``Track``, or a canonical reports table (columns ``t``, ``east_m``,
        ``north_m``, ``alt_m``, optional ``v_east_mps``, ``v_north_mps``, ``flight_id``); or pass
        the arrays by keyword.
    t, east, north, alt, v_east, v_north : (K,) arrays, optional
        Used when ``track`` is None.
    config : EstimatorConfig, optional
    flight_id : str, optional
    store_covariances : bool

    Returns
    -------
    TrackEstimate

    Raises
    ------
    ValueError
        If the table holds several flights or misses a column.
    """
    if track is not None and hasattr(track, "east") and hasattr(track, "v_north"):  # hier_intent.io.Track
        flight_id = flight_id or str(track.flight_id)
        t, east, north, alt = track.t, track.east, track.north, track.alt
        v_east, v_north = track.v_east, track.v_north
        track = None
    if track is not None:
        cols = track.columns if hasattr(track, "columns") else track.keys()
        for c in ("t", "east_m", "north_m", "alt_m"):
            if c not in cols:
                raise ValueError(f"track is missing column {c!r}")
        if "flight_id" in cols:
            fl = np.unique(np.asarray(track["flight_id"]).astype(str))
            if len(fl) > 1:
                raise ValueError(f"track holds {len(fl)} flights; pass one flight (or use estimate_tracks)")
            flight_id = flight_id or (str(fl[0]) if len(fl) else None)
        t = time_seconds(track["t"])
        east, north, alt = (np.asarray(track[c], float) for c in ("east_m", "north_m", "alt_m"))
        v_east = np.asarray(track["v_east_mps"], float) if "v_east_mps" in cols else None
        v_north = np.asarray(track["v_north_mps"], float) if "v_north_mps" in cols else None
    if t is None or east is None or north is None or alt is None:
        raise ValueError("pass a track table or the arrays t, east, north, alt")
    t = time_seconds(t)
    K = len(t)
    b = estimate_tracks(t[None, :], np.reshape(east, (1, K)), np.reshape(north, (1, K)), np.reshape(alt, (1, K)),
                        None if v_east is None else np.reshape(v_east, (1, K)),
                        None if v_north is None else np.reshape(v_north, (1, K)), config=config,
                        flight_ids=[flight_id or "0"], store_covariances=store_covariances)
    return b.track(0)
