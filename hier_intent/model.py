"""The hierarchical intent model (docs/thesis.md §1, thesis ch. 2) as explicit, typed objects.

One slice of the dynamic Bayesian network per ADS-B report k::

    behavior b(k) ──► goal g(k) ──► navigation intent n(k) ──► maneuver mode m(k) = (m_h, m_v)
                                                                   │
                                                     state x(k) ◄──┘ ──► observation y(k)

Generation is top-down, inference bottom-up. This module defines the variables of every layer
and the parameter containers each layer is conditioned on, so that the simulator, the
estimators (``inference``), the learners (``learning``) and the Pyro model refer to the same
definitions. :data:`DBN_STRUCTURE` lists the parents of each variable.

Transition convention (used everywhere in the library): ``P[i, j] = p(next = j | now = i)``;
rows sum to one. :func:`check_transition_matrix` enforces it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, IntEnum

import numpy as np

from .units import DEG, FPM, FT, KT

__all__ = [
    "Behavior",
    "HorizontalMode",
    "VerticalMode",
    "ManeuverMode",
    "TCPKind",
    "KIND_CODES",
    "NavigationState",
    "NavigationIntent",
    "ModeChangePoint",
    "AircraftLimits",
    "ADSBErrorModel",
    "ModeTransitionModel",
    "DBN_STRUCTURE",
    "check_transition_matrix",
    "mode_from_rates",
    "CT_TURN_RATE_THRESHOLD",
    "CD_VERTICAL_SPEED_THRESHOLD",
]


class Behavior(str, Enum):
    """Layer 1, b(k): does the pilot follow the airport's procedures (the navigation model)?"""

    COMPLYING = "complying"
    NON_COMPLYING = "non-complying"


class HorizontalMode(IntEnum):
    """Horizontal maneuver mode m_h: constant velocity (CV) or constant turn (CT)."""

    CV = 0
    CT = 1


class VerticalMode(IntEnum):
    """Vertical maneuver mode m_v: constant height (CH) or constant descent/climb rate (CD)."""

    CH = 0
    CD = 1


@dataclass(frozen=True)
class ManeuverMode:
    """Layer 4, m(k) = (m_h, m_v)."""

    horizontal: HorizontalMode
    vertical: VerticalMode

    def __str__(self) -> str:
        return f"{self.horizontal.name}/{self.vertical.name}"


class TCPKind(str, Enum):
    """Kinds of navigation state (docs/thesis.md §5). CT→CV is deliberately *not* a TCP."""

    TURN_START = "CV->CT"
    CLIMB_DESCENT_START = "CH->CD"
    CLIMB_DESCENT_END = "CD->CH"
    GOAL = "goal"


#: Integer codes of the navigation-state kinds, in the order of :class:`TCPKind` (array code).
KIND_CODES = {TCPKind.TURN_START: 0, TCPKind.CLIMB_DESCENT_START: 1, TCPKind.CLIMB_DESCENT_END: 2,
              TCPKind.GOAL: 3}


#: Truth-labelling rule for the simulator (thesis §3.4 definitions of the modes):
#: a report is CT when |turn rate| > 1.5 °/s, CD when |vertical speed| > 200 ft/min.
CT_TURN_RATE_THRESHOLD = 1.5 * DEG  # rad/s
CD_VERTICAL_SPEED_THRESHOLD = 200.0 * FPM  # m/s


def mode_from_rates(turn_rate, vertical_speed):
    """True maneuver modes from true rates, by the documented thresholds.

    Parameters
    ----------
    turn_rate : array_like, rad/s
    vertical_speed : array_like, m/s

    Returns
    -------
    (m_h, m_v) : tuple of int ndarrays
        ``HorizontalMode`` and ``VerticalMode`` codes (CT when |ψ̇| > 1.5 °/s; CD when
        |ż| > 200 ft/min).
    """
    m_h = (np.abs(np.asarray(turn_rate, float)) > CT_TURN_RATE_THRESHOLD).astype(np.int8)
    m_v = (np.abs(np.asarray(vertical_speed, float)) > CD_VERTICAL_SPEED_THRESHOLD).astype(np.int8)
    return m_h, m_v


@dataclass(frozen=True)
class NavigationState:
    """A navigation state: a trajectory change point s = (x_pos, m) or a goal state s_g = x_pos.

    Attributes
    ----------
    index : int
        Position in the navigation model's state list.
    kind : TCPKind
    mean : ndarray, shape (3,), m
        ENU mean position.
    var_h : float, m²
        Horizontal variance (spherical in the horizontal plane, thesis §4.2).
    var_v : float, m²
        Vertical variance.
    name : str
    """

    index: int
    kind: TCPKind
    mean: np.ndarray
    var_h: float
    var_v: float
    name: str = ""


@dataclass(frozen=True)
class NavigationIntent:
    """Layer 3, n(k): a path of navigation states (indices) with its probability.

    ``states[0]`` is the first state after the aircraft's current position s_0.
    """

    states: tuple[int, ...]
    probability: float


@dataclass(frozen=True)
class ModeChangePoint:
    """A detected mode change point (MCP, thesis alg. 1): the new mode, time and state at k_c.

    Attributes
    ----------
    flight_id : str
    plane : str
        ``"horizontal"`` or ``"vertical"``.
    kind : TCPKind or None
        The TCP kind (``None`` for CT→CV, which is not a navigation state).
    new_mode : int
        The mode entered at k_c (a ``HorizontalMode`` or ``VerticalMode`` code).
    t_change : float, s
        Change time k_c (argmax of the CUSUM statistic).
    t_detect : float, s
        Time of the report at which the change was declared.
    state : ndarray, m, m/s, m/s²
        State estimate at k_c: horizontal [ξ, ξ̇, ξ̈, η, η̇, η̈] or vertical [z, ż].
    covariance : ndarray
        Its covariance.
    """

    flight_id: str
    plane: str
    kind: TCPKind | None
    new_mode: int
    t_change: float
    t_detect: float
    state: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True)
class AircraftLimits:
    """Dynamic limits of the simulated aircraft (thesis table A.1, Cessna-172-like), SI units.

    Attributes
    ----------
    v_min, v_max : float, m/s
        Airspeed limits in the air (50 and 130 kt).
    v_takeoff : float, m/s
        Take-off (rotation) speed, 55 kt.
    accel_air, accel_ground : float, m/s²
        |V̇| limits in the air (1 kt/s) and on the ground (3 kt/s).
    climb_max, descent_max : float, m/s
        Vertical speed limits: ż ≤ 700 ft/min, ż ≥ −1000 ft/min.
    vert_accel_max : float, m/s²
        |z̈| ≤ 200 ft/min/s.
    turn_rate_max : float, rad/s
        |ψ̇| ≤ 10 °/s.
    turn_accel_max : float, rad/s²
        |ψ̈| ≤ 5 °/s².
    """

    v_min: float = 50.0 * KT
    v_max: float = 130.0 * KT
    v_takeoff: float = 55.0 * KT
    accel_air: float = 1.0 * KT
    accel_ground: float = 3.0 * KT
    climb_max: float = 700.0 * FPM
    descent_max: float = 1000.0 * FPM
    vert_accel_max: float = 200.0 * FPM
    turn_rate_max: float = 10.0 * DEG
    turn_accel_max: float = 5.0 * DEG


#: 95% horizontal position bound (m) for each Navigation Accuracy Category for position (DO-260B).
NACP_R95_M = {11: 3.0, 10: 10.0, 9: 30.0, 8: 92.6, 7: 185.2, 6: 555.6, 5: 926.0}
#: 95% horizontal velocity bound (m/s) for each Navigation Accuracy Category for velocity.
NACV_R95_MPS = {4: 0.3, 3: 1.0, 2: 3.0, 1: 10.0}


@dataclass(frozen=True)
class ADSBErrorModel:
    """Parameters of the ADS-B measurement model (docs/thesis.md §2, thesis table 3.1).

    Position and velocity errors per horizontal axis are first-order Gauss–Markov:
    v(k) = a v(k−1) + w(k), v(0) ~ N(0, σ_rad²), w ~ N(0, σ_rad² (1 − a²)), a = exp(−T/τ).

    Attributes
    ----------
    nacp, nacv : int
        Navigation accuracy categories (defaults 9 and 2: 30 m and 3 m/s 95% radial bounds).
    time_constant_s : float, s
        Correlation time τ of the Gauss–Markov errors (300 s → a = 0.9966 at T = 1 s).
    report_period_s : float, s
        T, 1 s.
    altitude_bias_scale_m : float, m
        Laplace scale b of the per-flight barometric altitude bias (18 m).
    altitude_noise_var_m2 : float, m²
        White altitude noise R_v before quantization (2 m², reconstructed).
    altitude_quantum_m : float, m
        Quantization step (25 ft), midpoint rounding.
    velocity_white_sd_mps : float, m/s
        Artificial white velocity noise the *filter* assumes (0.6 m/s, docs/thesis.md §3).
    has_velocity : bool
        False for position-only sources (e.g. TrajAir).
    """

    nacp: int = 9
    nacv: int = 2
    time_constant_s: float = 300.0
    report_period_s: float = 1.0
    altitude_bias_scale_m: float = 18.0
    altitude_noise_var_m2: float = 2.0
    altitude_quantum_m: float = 25.0 * FT
    velocity_white_sd_mps: float = 0.6
    has_velocity: bool = True

    @property
    def correlation(self) -> float:
        """a = exp(−T/τ), the lag-1 autocorrelation of the Gauss–Markov errors."""
        return float(np.exp(-self.report_period_s / self.time_constant_s))

    @property
    def position_radial_sd(self) -> float:
        """σ_rad,p = r95 / sqrt(−2 ln 0.05), m (Rayleigh radial error; 12.26 m at NACp 9)."""
        return NACP_R95_M[self.nacp] / np.sqrt(-2.0 * np.log(0.05))

    @property
    def velocity_radial_sd(self) -> float:
        """σ_rad,v = r95 / sqrt(−2 ln 0.05), m/s (1.23 m/s at NACv 2)."""
        return NACV_R95_MPS[self.nacv] / np.sqrt(-2.0 * np.log(0.05))

    @property
    def position_driving_sd(self) -> float:
        """σ_pos = σ_rad,p sqrt(1 − a²), m (1.01 m at NACp 9)."""
        return self.position_radial_sd * np.sqrt(1.0 - self.correlation**2)

    @property
    def velocity_driving_sd(self) -> float:
        """σ_vel = σ_rad,v sqrt(1 − a²), m/s (0.10 m/s at NACv 2)."""
        return self.velocity_radial_sd * np.sqrt(1.0 - self.correlation**2)


def check_transition_matrix(P, name: str = "transition matrix", atol: float = 1e-8) -> np.ndarray:
    """Validate a row-stochastic matrix in the library's convention.

    ``P[i, j] = p(next = j | now = i)``: non-negative entries, every row sums to 1.

    Returns
    -------
    ndarray, shape (n, n)
        ``P`` as a float array.

    Raises
    ------
    ValueError
        If ``P`` is not square, has negative or non-finite entries, or a row does not sum to 1.
    """
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise ValueError(f"{name} must be square, got shape {P.shape}")
    if not np.all(np.isfinite(P)) or np.any(P < 0):
        raise ValueError(f"{name} must have finite, non-negative entries")
    rows = P.sum(axis=1)
    if not np.allclose(rows, 1.0, atol=atol):
        raise ValueError(f"{name} rows must sum to 1 (P[i, j] = p(next=j | now=i)); row sums {rows}")
    return P


@dataclass(frozen=True)
class ModeTransitionModel:
    """Markov chains of the maneuver modes of a non-complying pilot (docs/thesis.md §3).

    Attributes
    ----------
    horizontal : ndarray, shape (2, 2)
        Π_h over (CV, CT), ``P[i, j] = p(m_h(k+1) = j | m_h(k) = i)``.
    vertical : ndarray, shape (2, 2)
        Π_v over (CH, CD).
    """

    horizontal: np.ndarray = field(default_factory=lambda: np.array([[0.95, 0.05], [0.05, 0.95]]))
    vertical: np.ndarray = field(default_factory=lambda: np.array([[0.9, 0.1], [0.1, 0.9]]))

    def __post_init__(self):
        check_transition_matrix(self.horizontal, "horizontal mode transition matrix")
        check_transition_matrix(self.vertical, "vertical mode transition matrix")


#: Parents of each DBN variable within a slice ("[k-1]" marks the previous slice).
DBN_STRUCTURE: dict[str, tuple[str, ...]] = {
    "behavior": ("behavior[k-1]",),
    "goal": ("behavior", "goal[k-1]"),
    "navigation_intent": ("behavior", "goal", "navigation_intent[k-1]", "state[k-1]"),
    "maneuver_mode": ("behavior", "navigation_intent", "maneuver_mode[k-1]", "state[k-1]"),
    "state": ("maneuver_mode", "state[k-1]"),
    "observation": ("state", "observation[k-1]"),  # ADS-B errors are time-correlated
}
