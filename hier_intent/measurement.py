"""ADS-B measurement model (docs/thesis.md §2, thesis ch. 3.2, table 3.1), vectorised over aircraft.

Reports every T = 1 s. Per horizontal axis (east, north), position and velocity errors are
first-order Gauss–Markov processes,

    v(k) = a v(k−1) + w(k),   v(0) ~ N(0, σ_rad²),   w ~ N(0, σ_rad² (1 − a²)),

with a = exp(−T/τ) = 0.9966 (τ = 300 s) and σ_rad = r95 / sqrt(−2 ln 0.05) from the NACp /
NACv 95% radial bound (12.26 m and 1.23 m/s at NACp 9 / NACv 2). The process is stationary,
so the radial error at any time is Rayleigh with 95% quantile r95.

The vertical report is barometric altitude: a constant per-flight bias β ~ Laplace(0, b = 18 m),
white noise ν ~ N(0, R_v = 2 m²), then midpoint rounding to 25 ft of the pressure altitude in
feet MSL (field elevation + height above the field), converted back to metres above the field.

Every function takes a :class:`numpy.random.Generator`; the order of the draws is fixed
(position errors, velocity errors, altitude bias, altitude noise) so that a seed reproduces a
data set exactly.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from .model import ADSBErrorModel
from .units import ft_to_m, m_to_ft

__all__ = ["gauss_markov", "measure_batch", "measure", "simulate_reports", "quantize_altitude",
           "REPORT_COLUMNS"]

#: Columns of the canonical reports table (docs/interfaces.md "Data").
REPORT_COLUMNS = ("flight_id", "t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")


def gauss_markov(rng: np.random.Generator, n_steps: int, batch_shape, a: float,
                 stationary_sd: float) -> np.ndarray:
    """Stationary first-order Gauss–Markov sequences (docs/thesis.md §2).

    v(0) ~ N(0, σ²), v(k) = a v(k−1) + w(k), w ~ N(0, σ² (1 − a²)), so Var v(k) = σ² for all k
    and the lag-ℓ autocorrelation is a^ℓ.

    Parameters
    ----------
    rng : numpy.random.Generator
    n_steps : int
        Number of time steps K (≥ 0).
    batch_shape : int or tuple of int
        Shape of the independent sequences (e.g. ``(N, 2)`` for N aircraft × 2 axes).
    a : float
        Correlation coefficient, |a| < 1 (0.9966 for τ = 300 s at T = 1 s).
    stationary_sd : float
        σ, the stationary standard deviation (≥ 0).

    Returns
    -------
    ndarray, shape (n_steps, *batch_shape)
    """
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    if not (abs(a) < 1.0):
        raise ValueError(f"Gauss–Markov correlation must satisfy |a| < 1, got {a}")
    if not (stationary_sd >= 0.0):
        raise ValueError(f"stationary_sd must be >= 0, got {stationary_sd}")
    batch_shape = (batch_shape,) if np.isscalar(batch_shape) else tuple(batch_shape)
    x = rng.standard_normal((n_steps, *batch_shape))
    if n_steps == 0:
        return x
    x[1:] *= stationary_sd * np.sqrt(1.0 - a * a)  # driving noise w(k), k ≥ 1
    x[0] *= stationary_sd  # v(0) ~ N(0, σ²)
    # v(k) − a v(k−1) = x(k): an all-pole filter along the time axis.
    return lfilter([1.0], [1.0, -a], x, axis=0)


def quantize_altitude(alt_m, elevation_m: float = 0.0, quantum_m: float = ft_to_m(25.0)):
    """Midpoint rounding of barometric altitude to a quantum of feet MSL (docs/thesis.md §2).

    Parameters
    ----------
    alt_m : array_like, m
        Altitude above the field (before quantization).
    elevation_m : float, m
        Field elevation MSL; the quantization grid is in feet MSL (the transponder's grid).
    quantum_m : float, m
        Quantization step (25 ft = 7.62 m).

    Returns
    -------
    ndarray, m above the field
        ``ft_to_m(q · round(h_ft / q)) − elevation_m`` with h_ft the pressure altitude in feet MSL
        and halves rounded up (midpoint rounding), so the error is uniform on [−q/2, q/2).
    """
    q_ft = float(m_to_ft(quantum_m))
    h_ft = m_to_ft(np.asarray(alt_m, dtype=float) + elevation_m)
    return ft_to_m(q_ft * np.floor(h_ft / q_ft + 0.5)) - elevation_m


def measure_batch(rng: np.random.Generator, pos, vel, model: ADSBErrorModel = ADSBErrorModel(),
                  elevation_m: float = 0.0) -> dict[str, np.ndarray]:
    """ADS-B reports of N independent aircraft at K report times (docs/thesis.md §2, table 3.1).

    Parameters
    ----------
    rng : numpy.random.Generator
    pos : array_like, shape (K, N, 3), m
        True ENU position (east, north, altitude above the field) at each report time.
    vel : array_like, shape (K, N, 2), m/s
        True ground velocity (east, north).
    model : ADSBErrorModel
        NACp / NACv, τ, T, altitude bias scale b, white noise R_v, quantum; with
        ``model.has_velocity`` False the velocity outputs are NaN (position-only source).
    elevation_m : float, m
        Field elevation MSL (sets the 25 ft quantization grid of pressure altitude).

    Returns
    -------
    dict of str → ndarray, shape (K, N)
        ``east_m``, ``north_m`` (position + Gauss–Markov error, a = exp(−T/τ), σ_rad,p per axis),
        ``alt_m`` (quantized(alt + β + ν), m above the field, β ~ Laplace(0, b) per aircraft,
        ν ~ N(0, R_v) per report), ``v_east_mps``, ``v_north_mps`` (velocity + Gauss–Markov
        error with σ_rad,v, or NaN).
    """
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    if pos.ndim != 3 or pos.shape[-1] != 3:
        raise ValueError(f"pos must have shape (K, N, 3), got {pos.shape}")
    if vel.shape != pos.shape[:2] + (2,):
        raise ValueError(f"vel must have shape (K, N, 2) = {pos.shape[:2] + (2,)}, got {vel.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise ValueError("true positions and velocities must be finite")
    k, n = pos.shape[:2]
    a = model.correlation
    e_pos = gauss_markov(rng, k, (n, 2), a, model.position_radial_sd)  # (K, N, 2)
    out = {"east_m": pos[..., 0] + e_pos[..., 0], "north_m": pos[..., 1] + e_pos[..., 1]}
    if model.has_velocity:
        e_vel = gauss_markov(rng, k, (n, 2), a, model.velocity_radial_sd)
        out["v_east_mps"] = vel[..., 0] + e_vel[..., 0]
        out["v_north_mps"] = vel[..., 1] + e_vel[..., 1]
    else:
        out["v_east_mps"] = np.full((k, n), np.nan)
        out["v_north_mps"] = np.full((k, n), np.nan)
    bias = rng.laplace(0.0, model.altitude_bias_scale_m, size=n)  # β, constant per flight
    noise = rng.normal(0.0, np.sqrt(model.altitude_noise_var_m2), size=(k, n))  # ν ~ N(0, R_v)
    out["alt_m"] = quantize_altitude(pos[..., 2] + bias[None, :] + noise, elevation_m,
                                     model.altitude_quantum_m)
    return {c: out[c] for c in ("east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps")}


def measure(rng: np.random.Generator, pos, vel, model: ADSBErrorModel = ADSBErrorModel(),
            elevation_m: float = 0.0) -> dict[str, np.ndarray]:
    """ADS-B reports of one flight: :func:`measure_batch` with N = 1.

    Parameters
    ----------
    pos : array_like, shape (K, 3), m
    vel : array_like, shape (K, 2), m/s

    Returns
    -------
    dict of str → ndarray, shape (K,)
    """
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    if pos.ndim != 2 or vel.ndim != 2:
        raise ValueError(f"pos must be (K, 3) and vel (K, 2), got {pos.shape} and {vel.shape}")
    out = measure_batch(rng, pos[:, None, :], vel[:, None, :], model, elevation_m)
    return {c: v[:, 0] for c, v in out.items()}


def simulate_reports(trajectories: Sequence, rng: np.random.Generator,
                     model: ADSBErrorModel = ADSBErrorModel(), elevation_m: float = 0.0) -> pd.DataFrame:
    """Canonical reports table of many simulated flights (one vectorised measurement pass).

    The flights are padded to the longest one, measured together by :func:`measure_batch`
    (padding is measured too and discarded: each flight's errors depend only on its own draws
    and the padding length), and concatenated in the input order.

    Parameters
    ----------
    trajectories : sequence of TrueTrajectory
        True flights; each must be sampled every ``model.report_period_s`` (1 s).
    rng : numpy.random.Generator
    model : ADSBErrorModel
    elevation_m : float, m
        Field elevation MSL (altitude quantization grid).

    Returns
    -------
    DataFrame
        Columns :data:`REPORT_COLUMNS` (flight_id, t, east_m, north_m, alt_m, v_east_mps,
        v_north_mps), one row per report.
    """
    trajectories = list(trajectories)
    if not trajectories:
        return pd.DataFrame({c: pd.Series(dtype=object if c == "flight_id" else float)
                             for c in REPORT_COLUMNS})
    lengths = np.array([len(tr.t) for tr in trajectories])
    if np.any(lengths == 0):
        raise ValueError("a trajectory has no samples")
    T = model.report_period_s
    for tr in trajectories:
        dt = np.diff(np.asarray(tr.t, dtype=float))
        if dt.size and not np.allclose(dt, T, rtol=0.0, atol=1e-6 * T):
            raise ValueError(f"flight {tr.flight_id}: report times must be spaced by T = {T} s "
                             "(the Gauss–Markov errors are defined per report)")
    kmax, n = int(lengths.max()), len(trajectories)
    pos = np.zeros((kmax, n, 3))
    vel = np.zeros((kmax, n, 2))
    valid = np.arange(kmax)[:, None] < lengths[None, :]  # (K, N)
    for j, tr in enumerate(trajectories):  # one slice copy per flight, no per-sample work
        m = lengths[j]
        pos[:m, j] = np.column_stack([tr.east, tr.north, tr.alt])
        vel[:m, j] = np.column_stack([tr.v_east, tr.v_north])
    out = measure_batch(rng, pos, vel, model, elevation_m)
    # Column-major selection of valid entries → flights in input order, time-ordered within.
    sel = valid.T
    cols = {"flight_id": np.repeat(np.array([str(tr.flight_id) for tr in trajectories], dtype=object),
                                   lengths),
            "t": np.concatenate([np.asarray(tr.t, dtype=float) for tr in trajectories])}
    for c, v in out.items():
        cols[c] = v.T[sel]
    return pd.DataFrame(cols)[list(REPORT_COLUMNS)]
