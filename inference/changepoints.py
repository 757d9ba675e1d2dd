"""Mode change point (MCP) detection: CUSUM (thesis alg. 1, §3.4) and the argmax comparison.

CUSUM per plane and aircraft, batched, O(1) per report. The steady-state mode m_s starts at k_s with
S(k_s) = 0 (eq. 3.74) and

    S(k) = S(k−1) + μ_{m_s}(k) − λ_{m_s}                                      (eq. 3.75)

"no change" is rejected when S(k) − max_{k_s ≤ κ ≤ k} S(κ) < −τ_{m_s} (eq. 3.76); the change time is
k_c = argmax S(κ) (eq. 3.77); the new mode is the plane's other mode. The estimate at the running
argmax is stored whenever S(k) > S_max (alg. 1 lines 5–7), so the MCP carries x̂(k_c), P(k_c) without
any history buffer. After a detection at k the CUSUM restarts at k (alg. 1 line 11: S(k) ← 0,
S_max ← 0, k_s ← k, the stored estimate ← x̂(k)) in the new mode.

Table 3.2: λ_CV = 0.7, λ_CT = 0.3, λ_CH = 0.5, λ_CD = 0.6, τ = 3 λ for every mode (eq. 3.81).

The argmax detector (eq. 3.71) declares a change whenever argmax_j μ_j(k) differs from the previous
report's; its change time is the report itself.

MCP kinds (:class:`hier_intent.model.TCPKind`): CV→CT turn start, CH→CD climb/descent start,
CD→CH climb/descent end; CT→CV has kind ``None`` (not a navigation state).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hier_intent.model import HorizontalMode, ModeChangePoint, TCPKind, VerticalMode

__all__ = [
    "CusumParams",
    "HORIZONTAL_CUSUM",
    "VERTICAL_CUSUM",
    "CusumState",
    "cusum_init",
    "cusum_step",
    "cusum_step_bl",
    "argmax_step",
    "mcp_kind",
    "make_mode_change_points",
]


@dataclass(frozen=True)
class CusumParams:
    """Sensitivity λ and threshold τ per mode of a two-mode plane (table 3.2).

    Attributes
    ----------
    lam : tuple of float
        λ_m ∈ (0, 1) for mode codes 0, 1.
    tau : tuple of float or None
        τ_m; default 3 λ_m (eq. 3.81).
    """

    lam: tuple
    tau: tuple | None = None

    def __post_init__(self):
        lam = tuple(float(v) for v in self.lam)
        if len(lam) != 2 or not all(0.0 < v < 1.0 for v in lam):
            raise ValueError(f"CUSUM sensitivities must be two values in (0, 1), got {self.lam}")
        tau = tuple(3.0 * v for v in lam) if self.tau is None else tuple(float(v) for v in self.tau)
        if len(tau) != 2 or not all(v > 0 for v in tau):
            raise ValueError(f"CUSUM thresholds must be two positive values, got {self.tau}")
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "tau", tau)

    @property
    def lam_array(self) -> np.ndarray:
        return np.asarray(self.lam)

    @property
    def tau_array(self) -> np.ndarray:
        return np.asarray(self.tau)


#: Table 3.2, horizontal: λ_CV = 0.7, λ_CT = 0.3, τ = 3 λ.
HORIZONTAL_CUSUM = CusumParams((0.7, 0.3))
#: Table 3.2, vertical: λ_CH = 0.5, λ_CD = 0.6, τ = 3 λ.
VERTICAL_CUSUM = CusumParams((0.5, 0.6))


class CusumState(NamedTuple):
    """Batched CUSUM state of one plane for B aircraft (aircraft axis last).

    Attributes
    ----------
    mode : (B,) int8      steady-state mode m_s
    S : (B,)              CUSUM statistic S(k)
    S_max : (B,)          max_{k_s ≤ κ ≤ k} S(κ)
    t_max : (B,) s        time of the argmax, k_c
    x_max : (n, B)        estimate at k_c
    P_max : (n, n, B)     its covariance
    t_start : (B,) s      k_s
    """

    mode: np.ndarray
    S: np.ndarray
    S_max: np.ndarray
    t_max: np.ndarray
    x_max: np.ndarray
    P_max: np.ndarray
    t_start: np.ndarray


def cusum_init(mode, t, x, P) -> CusumState:
    """Start the CUSUM in ``mode (B,)`` at ``t`` with S = S_max = 0 (eq. 3.74, alg. 1 lines 1–2).

    x : (B, n) and P : (B, n, n) are the estimates at the start (stored as the first argmax).
    """
    mode = np.asarray(mode, dtype=np.int8)
    B = mode.shape[0]
    t = np.broadcast_to(np.asarray(t, float), (B,)).copy()
    return CusumState(mode.copy(), np.zeros(B), np.zeros(B), t.copy(),
                      np.ascontiguousarray(np.moveaxis(np.asarray(x, float), 0, -1)),
                      np.ascontiguousarray(np.moveaxis(np.asarray(P, float), 0, -1)), t)


def cusum_step_bl(state: CusumState, t, mu, x, P, params: CusumParams):
    """One CUSUM report for B aircraft (alg. 1 lines 4–13), batch-last, O(1) per aircraft.

    Parameters
    ----------
    state : CusumState
        Updated in place (its arrays are overwritten) and returned.
    t : float or (B,) s
    mu : (2, B)
        IMM mode probabilities μ_j(k).
    x : (n, B); P : (n, n, B)
        Combined IMM estimate at k (eqs. 3.24–3.25).
    params : CusumParams

    Returns
    -------
    state, detected (B,) bool, change : dict
        For the detected aircraft (in the order of ``np.flatnonzero(detected)``): ``old_mode``,
        ``new_mode``, ``t_change`` (k_c), ``x`` (nd, n) = x̂(k_c), ``P`` (nd, n, n).
    """
    B = state.S.shape[0]
    t = np.broadcast_to(np.asarray(t, float), (B,))
    m = state.mode
    lam = params.lam_array[m]
    tau = params.tau_array[m]
    mu_s = np.where(m == 0, mu[0], mu[1])
    S = state.S + mu_s - lam  # eq. 3.75
    new_max = S > state.S_max  # alg. 1 line 5
    if new_max.any():
        np.copyto(state.S_max, S, where=new_max)  # lines 6–7: S_max and x̂(k_c)
        np.copyto(state.t_max, t, where=new_max)
        np.copyto(state.x_max, x, where=new_max)
        np.copyto(state.P_max, P, where=new_max)
    state.S[:] = S
    detected = (S - state.S_max) < -tau  # eq. 3.76
    change = {}
    if detected.any():
        d = np.flatnonzero(detected)
        old = state.mode[d].copy()
        change = {"old_mode": old, "new_mode": (1 - old).astype(np.int8), "t_change": state.t_max[d].copy(),
                  "x": state.x_max[:, d].T.copy(), "P": np.moveaxis(state.P_max[:, :, d], -1, 0).copy()}
        # restart at k in the new mode (alg. 1 line 11)
        state.mode[d] = 1 - old
        state.S[d] = 0.0
        state.S_max[d] = 0.0
        state.t_max[d] = t[d]
        state.t_start[d] = t[d]
        state.x_max[:, d] = x[:, d]
        state.P_max[:, :, d] = P[:, :, d]
    return state, detected, change


def cusum_step(state: CusumState, t, mu, x, P, params: CusumParams):
    """:func:`cusum_step_bl` with leading-batch inputs mu (B, 2), x (B, n), P (B, n, n)."""
    return cusum_step_bl(state, t, np.asarray(mu, float).T, np.moveaxis(np.asarray(x, float), 0, -1),
                         np.moveaxis(np.asarray(P, float), 0, -1), params)


def argmax_step(prev_mode, mu):
    """Maximum-probability mode (eq. 3.71) and whether it changed since the previous report.

    Returns
    -------
    mode : (B,) int8; changed : (B,) bool
    """
    mode = np.argmax(mu, axis=-1).astype(np.int8)
    return mode, mode != prev_mode


def mcp_kind(plane: str, old_mode: int, new_mode: int) -> TCPKind | None:
    """TCP kind of a mode change (THESIS.md §5): CV→CT, CH→CD, CD→CH; CT→CV is ``None``."""
    if plane == "horizontal":
        if old_mode == HorizontalMode.CV and new_mode == HorizontalMode.CT:
            return TCPKind.TURN_START
        return None
    if plane == "vertical":
        if old_mode == VerticalMode.CH and new_mode == VerticalMode.CD:
            return TCPKind.CLIMB_DESCENT_START
        if old_mode == VerticalMode.CD and new_mode == VerticalMode.CH:
            return TCPKind.CLIMB_DESCENT_END
        return None
    raise ValueError(f"plane must be 'horizontal' or 'vertical', got {plane!r}")


def make_mode_change_points(flight_ids, plane, old_mode, new_mode, t_change, t_detect, x, P):
    """Build :class:`hier_intent.model.ModeChangePoint` objects for detected changes (lists/arrays)."""
    out = []
    for i, fid in enumerate(flight_ids):
        o, nm = int(old_mode[i]), int(new_mode[i])
        out.append(ModeChangePoint(flight_id=str(fid), plane=plane, kind=mcp_kind(plane, o, nm), new_mode=nm,
                                   t_change=float(t_change[i]), t_detect=float(t_detect[i]),
                                   state=np.array(x[i]), covariance=np.array(P[i])))
    return out
