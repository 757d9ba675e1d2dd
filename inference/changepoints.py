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

Change time (extension). The thesis's k_c = argmax S is the last report with μ_{m_s} > λ before the
decline, late for gentle maneuvers whose μ_{m_s} falls slowly from its steady level (≈ 0.91 for CV)
through λ (turn start-time error 4.2 s at 2 °/s). With ``CusumParams.date_fraction`` f the stored
change time is instead the last report κ ≤ argmax S at which μ_{m_s} was still at its steady level,
h(κ) = λ + f (μ̄(κ) − λ), μ̄ the mean of μ_{m_s} since k_s: by Page's lower CUSUM
D = min(0, D + μ_{m_s} − h) being 0 (``date_method="page"``), or by μ_{m_s} ≥ h (``"last"``).
The state at that report is kept (like x̂ at the argmax), so the MCP's state is x̂(k_c) still; the
detection rule (eq. 3.76) is unchanged. O(1) per report.

Gate (extension). ``cusum_step_bl(..., gate=f)`` lets the caller veto a detected change
(:class:`hier_intent.inference.estimation.EstimatorConfig` uses it for CV→CT: the CT-mode filter's turn rate must
reach ``min_turn_rate_rad_s``, so that sustained longitudinal acceleration is not a turn). A vetoed
change declares nothing and restarts the CUSUM in the same mode (S ← 0, k_s ← k).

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
    """Sensitivity λ and threshold τ per mode of a two-mode plane (table 3.2), and the change dating.

    Attributes
    ----------
    lam : tuple of float
        λ_m ∈ (0, 1) for mode codes 0, 1.
    tau : tuple of float or None
        τ_m; default 3 λ_m (eq. 3.81).
    date_fraction : tuple of (float or None), or None
        Per steady mode, f_m ∈ [0, 1] of the *dated* change time (module docstring, "Change
        time"): k_c is the last report κ ≤ argmax S with μ_{m_s}(κ) ≥ h(κ) = λ + f (μ̄ − λ),
        μ̄ the mean of μ_{m_s} since k_s. None (the default, or per mode): the thesis's
        k_c = argmax S (eq. 3.77).
    date_method : {"page", "last"}
        How the dated time looks back: ``"page"`` — the last report at which Page's lower CUSUM
        D(k) = min(0, D(k−1) + μ_{m_s}(k) − h(k)) was 0 (a single report back above h does not
        reset it); ``"last"`` — the last report with μ_{m_s} ≥ h.
    """

    lam: tuple
    tau: tuple | None = None
    date_fraction: tuple | None = None
    date_method: str = "page"

    def __post_init__(self):
        lam = tuple(float(v) for v in self.lam)
        if len(lam) != 2 or not all(0.0 < v < 1.0 for v in lam):
            raise ValueError(f"CUSUM sensitivities must be two values in (0, 1), got {self.lam}")
        tau = tuple(3.0 * v for v in lam) if self.tau is None else tuple(float(v) for v in self.tau)
        if len(tau) != 2 or not all(v > 0 for v in tau):
            raise ValueError(f"CUSUM thresholds must be two positive values, got {self.tau}")
        df = self.date_fraction
        if df is not None:
            df = tuple(None if v is None else float(v) for v in df)
            if len(df) != 2 or not all(v is None or 0.0 <= v <= 1.0 for v in df):
                raise ValueError(f"date_fraction must be two values in [0, 1] or None, got {self.date_fraction}")
            if all(v is None for v in df):
                df = None
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "tau", tau)
        object.__setattr__(self, "date_fraction", df)
        if self.date_method not in ("page", "last"):
            raise ValueError(f"date_method must be 'page' or 'last', got {self.date_method!r}")

    @property
    def lam_array(self) -> np.ndarray:
        return np.asarray(self.lam)

    @property
    def tau_array(self) -> np.ndarray:
        return np.asarray(self.tau)

    @property
    def dates(self) -> bool:
        """True if some mode uses the dated change time."""
        return self.date_fraction is not None

    @property
    def date_array(self) -> np.ndarray:
        """f_m per mode; NaN where the mode uses argmax S (no dating)."""
        df = self.date_fraction or (None, None)
        return np.array([np.nan if v is None else v for v in df])


#: Table 3.2, horizontal: λ_CV = 0.7, λ_CT = 0.3, τ = 3 λ; turn starts dated with Page's statistic at
#: f = 0.9 (200 runs, 50 kt, CV–CT–CV 20 s phases; mean start-time error on detected runs, thesis
#: fig. 3-14): 1.75 °/s 2.3 s (k_c = argmax S: 6.1 s), 2 °/s 1.3 s (4.2), 2.5 °/s 0.7 s (2.5), 3 °/s 0.3 s
#: (1.7); after 300 s of straight flight 1.0, 0.9, 0.4, 0.3 s. f = 0.75: 3.3, 2.1, 1.2, 0.8 s; f = 1
#: dates changes 30 s early after long straight segments (μ̄ → the steady mean: a driftless walk).
HORIZONTAL_CUSUM = CusumParams((0.7, 0.3), date_fraction=(0.9, None), date_method="page")
#: Table 3.2, vertical: λ_CH = 0.5, λ_CD = 0.6, τ = 3 λ; climb/descent starts dated by the last report
#: with μ_CH ≥ h, f = 0.9: start-time error 200 ft/min 3.7 s (argmax S: 4.8 s), 250 2.7 s (3.5),
#: 300 2.0 s (2.8), 500 1.4 s (1.7). Page's statistic fails here: quantization makes μ_CH dip in level
#: flight (1st percentile 0.31, median 0.71), D wanders, and starts after 300 s of level flight are
#: dated 13–17 s early.
VERTICAL_CUSUM = CusumParams((0.5, 0.6), date_fraction=(0.9, None), date_method="last")


class CusumState(NamedTuple):
    """Batched CUSUM state of one plane for B aircraft (aircraft axis last).

    Attributes
    ----------
    mode : (B,) int8      steady-state mode m_s
    S : (B,)              CUSUM statistic S(k)
    S_max : (B,)          max_{k_s ≤ κ ≤ k} S(κ)
    t_max : (B,) s        change time k_c the current maximum dates (argmax S, or the dated time)
    x_max : (n, B)        estimate at k_c
    P_max : (n, n, B)     its covariance
    t_start : (B,) s      k_s
    mu_sum : (B,)         Σ μ_{m_s} since k_s (for the dating level h; None without dating)
    n_since : (B,)        reports since k_s
    t_hi : (B,) s         last report with μ_{m_s} ≥ h
    x_hi : (n, B)         estimate there
    P_hi : (n, n, B)      its covariance
    D : (B,)              Page's lower CUSUM of μ_{m_s} − h (``date_method="page"``)
    """

    mode: np.ndarray
    S: np.ndarray
    S_max: np.ndarray
    t_max: np.ndarray
    x_max: np.ndarray
    P_max: np.ndarray
    t_start: np.ndarray
    mu_sum: np.ndarray | None = None
    n_since: np.ndarray | None = None
    t_hi: np.ndarray | None = None
    x_hi: np.ndarray | None = None
    P_hi: np.ndarray | None = None
    D: np.ndarray | None = None


def cusum_init(mode, t, x, P) -> CusumState:
    """Start the CUSUM in ``mode (B,)`` at ``t`` with S = S_max = 0 (eq. 3.74, alg. 1 lines 1–2).

    x : (B, n) and P : (B, n, n) are the estimates at the start (stored as the first argmax).
    """
    mode = np.asarray(mode, dtype=np.int8)
    B = mode.shape[0]
    t = np.broadcast_to(np.asarray(t, float), (B,)).copy()
    xb = np.ascontiguousarray(np.moveaxis(np.asarray(x, float), 0, -1))
    Pb = np.ascontiguousarray(np.moveaxis(np.asarray(P, float), 0, -1))
    return CusumState(mode.copy(), np.zeros(B), np.zeros(B), t.copy(), xb, Pb, t, np.zeros(B), np.zeros(B),
                      t.copy(), xb.copy(), Pb.copy(), np.zeros(B))


def _restart(state: CusumState, d, t, x, P, new_mode=None):
    """Alg. 1 line 11 for the aircraft ``d``: S(k) ← 0, S_max ← 0, k_s ← k, stored estimate ← x̂(k)."""
    if new_mode is not None:
        state.mode[d] = new_mode
    state.S[d] = 0.0
    state.S_max[d] = 0.0
    state.t_max[d] = t[d]
    state.t_start[d] = t[d]
    state.x_max[:, d] = x[:, d]
    state.P_max[:, :, d] = P[:, :, d]
    if state.mu_sum is not None:
        state.mu_sum[d] = 0.0
        state.n_since[d] = 0.0
        state.t_hi[d] = t[d]
        state.x_hi[:, d] = x[:, d]
        state.P_hi[:, :, d] = P[:, :, d]
        state.D[d] = 0.0


def cusum_step_bl(state: CusumState, t, mu, x, P, params: CusumParams, gate=None):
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
    gate : callable, optional
        ``gate(d, old_mode, t_change, x_change) -> (len(d),) bool``: called with the indices ``d`` of the
        aircraft whose CUSUM rejects "no change" at this report, their steady modes, change times k_c
        and estimates x̂(k_c) (n, len(d)); a False entry *vetoes* the change (module docstring, "Gate"):
        no MCP, the CUSUM restarts in the same mode at k.

    Returns
    -------
    state, detected (B,) bool, change : dict
        For the detected (not vetoed) aircraft, in the order of ``np.flatnonzero(detected)``:
        ``old_mode``, ``new_mode``, ``t_change`` (k_c), ``x`` (nd, n) = x̂(k_c), ``P`` (nd, n, n);
        empty if none. ``vetoed`` (indices) when the gate vetoed some change.
    """
    B = state.S.shape[0]
    t = np.broadcast_to(np.asarray(t, float), (B,))
    m = state.mode
    lam = params.lam_array[m]
    tau = params.tau_array[m]
    mu_s = np.where(m == 0, mu[0], mu[1])
    S = state.S + mu_s - lam  # eq. 3.75
    new_max = S > state.S_max  # alg. 1 line 5
    if params.dates and state.mu_sum is not None:
        src_t, src_x, src_P = _dated_source(state, params, m, lam, mu_s, t, x, P)
    else:
        src_t, src_x, src_P = t, x, P
    if new_max.any():
        np.copyto(state.S_max, S, where=new_max)  # lines 6–7: S_max and x̂(k_c)
        np.copyto(state.t_max, src_t, where=new_max)
        np.copyto(state.x_max, src_x, where=new_max)
        np.copyto(state.P_max, src_P, where=new_max)
    state.S[:] = S
    detected = (S - state.S_max) < -tau  # eq. 3.76
    change = _declare(state, detected, t, x, P, gate) if detected.any() else {}
    return state, detected, change


def _dated_source(state: CusumState, params: CusumParams, m, lam, mu_s, t, x, P):
    """Dated change time (module docstring): the last report with μ_s ≥ h = λ + f (μ̄ − λ)
    (``date_method="last"``) or with Page's lower CUSUM of μ_s − h at 0 (``"page"``). Updates the
    dating memory of ``state``; returns the (t, x, P) an S maximum at this report records."""
    state.mu_sum[:] += mu_s
    state.n_since[:] += 1.0
    h = lam + params.date_array[m] * (state.mu_sum / state.n_since - lam)
    if params.date_method == "page":
        # Page's lower CUSUM of μ_s − h: D ≤ 0, the dated time is the last report with D = 0
        state.D[:] = np.minimum(0.0, state.D + np.where(np.isnan(h), 0.0, mu_s - h))
        hi = state.D >= 0.0
    else:  # "last": the last report with μ_s ≥ h
        hi = ~(mu_s < h)  # NaN level (mode without dating): every report → k_c = argmax S
    if not hi.all():
        np.copyto(state.t_hi, t, where=hi)
        np.copyto(state.x_hi, x, where=hi)
        np.copyto(state.P_hi, P, where=hi)
        return state.t_hi, state.x_hi, state.P_hi
    state.t_hi[:] = t
    state.x_hi[:] = x
    state.P_hi[:] = P
    return t, x, P


def _declare(state: CusumState, detected, t, x, P, gate) -> dict:
    """The changes of the ``detected`` aircraft (alg. 1 lines 8–12), after the ``gate``'s vetoes
    (``detected`` is cleared where vetoed); each restarts at k, in the new mode or, vetoed, the old
    one. Returns :func:`cusum_step_bl`'s ``change`` dict."""
    change = {}
    d = np.flatnonzero(detected)
    if gate is not None:
        ok = np.asarray(gate(d, state.mode[d], state.t_max[d], state.x_max[:, d]), bool)
        if not ok.all():
            v = d[~ok]
            change["vetoed"] = v
            _restart(state, v, t, x, P)  # the steady mode is confirmed: restart in it
            detected[v] = False
            d = d[ok]
    if len(d):
        old = state.mode[d].copy()
        change.update(old_mode=old, new_mode=(1 - old).astype(np.int8), t_change=state.t_max[d].copy(),
                      x=state.x_max[:, d].T.copy(), P=np.moveaxis(state.P_max[:, :, d], -1, 0).copy())
        _restart(state, d, t, x, P, new_mode=1 - old)  # restart at k in the new mode (alg. 1 line 11)
    return change


def cusum_step(state: CusumState, t, mu, x, P, params: CusumParams, gate=None):
    """:func:`cusum_step_bl` with leading-batch inputs mu (B, 2), x (B, n), P (B, n, n)."""
    return cusum_step_bl(state, t, np.asarray(mu, float).T, np.moveaxis(np.asarray(x, float), 0, -1),
                         np.moveaxis(np.asarray(P, float), 0, -1), params, gate=gate)


def argmax_step(prev_mode, mu):
    """Maximum-probability mode (eq. 3.71) and whether it changed since the previous report.

    Returns
    -------
    mode : (B,) int8; changed : (B,) bool
    """
    mode = np.argmax(mu, axis=-1).astype(np.int8)
    return mode, mode != prev_mode


def mcp_kind(plane: str, old_mode: int, new_mode: int) -> TCPKind | None:
    """TCP kind of a mode change (docs/thesis.md §5): CV→CT, CH→CD, CD→CH; CT→CV is ``None``."""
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
