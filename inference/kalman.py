"""Batched Kalman-filter kernels: standard, time-correlated measurement error, quantized measurements.

Thesis ch. 3.3 (docs/thesis.md §3); equation numbers refer to the thesis.

* :func:`kf_predict`, :func:`kf_update` — the standard filter (eqs. 3.37–3.38, 3.49–3.51).
* :func:`correlated_kf_step` — the filter for time-correlated measurement error of Petovello et al.
  (eqs. 3.26–3.41), in an **inverse-free** form (below) that also works for models whose transition
  matrix A is singular (CV without acceleration, CH without vertical speed).
* :func:`correlated_kf_update_petovello` — the thesis's literal form with A⁻¹ (eqs. 3.33–3.41), kept
  as the reference the inverse-free form is tested against wherever A is invertible.
* :func:`quantized_kf_update` — the filter for quantized measurements of Duan et al.
  (eqs. 3.42–3.61), with the cell weights in log space.

Two layouts. The public functions take states with *leading* batch axes, ``x (..., n)``,
``P (..., n, n)``, ``y (..., m)``. Each is a thin wrapper around a **batch-last core** (``*_bl``),
where the aircraft axis is the last, contiguous one: ``x (r, n, B)``, ``P (r, n, n, B)``,
``y (m, B)`` with r a leading axis of filters sharing per-filter matrices ``A (r, n, n)`` (or
per-aircraft ``A (r, n, n, B)``). In that layout products with the shared matrices are BLAS calls and
every elementwise operation runs over the long aircraft axis, which is what makes the estimator
fast (thousands of 6-state filters per call). The IMM (:mod:`hier_intent.inference.imm`) and the estimator call
the cores directly; the wrappers and the cores are the same arithmetic.

Inverse-free correlated-noise step. With the differenced measurement y*(k) = y(k) − M y(k−1) and the
posterior x̂(k−1), P(k−1) of the previous report, eq. 3.32 reads

    y*(k) = G x(k−1) + C B w(k−1) + e(k),   G = C A − M C,   e = n(k) + v_w(k) − M v_w(k−1),

so (x(k), y*(k)) are jointly Gaussian with

    S   = G P Gᵀ + C Q Cᵀ + R_e,     R_e = N + R + M R Mᵀ,
    Pxy = A P Gᵀ + Q Cᵀ,             (Q ≡ B Q_w Bᵀ, the discrete process noise covariance)

which are *identical* to the thesis's C* P⁻ C*ᵀ + R* + C* H + Hᵀ C*ᵀ and P⁻ C*ᵀ + H (eqs. 3.33–3.36,
3.39) after substituting P⁻ = A P Aᵀ + Q — but need no A⁻¹. The gain is K = Pxy S⁻¹ (eq. 3.39), the
mean x = A x̂ + K (y* − G x̂) (eq. 3.40), the covariance P = P⁻ − K S Kᵀ (eq. 3.41, ``form="standard"``,
the estimator's choice) or the Joseph form of this parametrisation (``form="joseph"``)

    P(k) = (A − K G) P (A − K G)ᵀ + (I − K C) Q (I − K C)ᵀ + K R_e Kᵀ,

a sum of PSD terms for any K; both are symmetrised, and both are tested to stay symmetric PSD
over 10,000 IMM cycles with mode mixing (tests/test_kalman.py, tests/test_imm.py).

Missing components: a component of y*(k) whose y(k) or y(k−1) is NaN is *masked* (its residual is
zeroed, its block of S replaced by the identity), so K has a zero column for it and it contributes
nothing to the update or to the log-likelihood; with every component masked the step is a pure
prediction with log-likelihood 0.
"""

from __future__ import annotations

from typing import NamedTuple

import functools
from dataclasses import dataclass

import numpy as np

__all__ = [
    "symmetrize",
    "is_symmetric_psd",
    "spd_inverse",
    "KFResult",
    "kf_predict",
    "kf_update",
    "correlated_kf_step",
    "correlated_kf_update_petovello",
    "quantized_kf_update",
    "quantization_cells",
    "selection_index",
    "spd_inverse_bl",
    "contract_bl",
    "predict_bl",
    "standard_update_bl",
    "correlated_step_bl",
    "quantized_update_bl",
    "to_batch_last",
    "from_batch_last",
]

_LOG_2PI = float(np.log(2.0 * np.pi))


class KFResult(NamedTuple):
    """Result of a filter update.

    Attributes
    ----------
    x : posterior mean, (..., n)
    P : posterior covariance (symmetric PSD), (..., n, n)
    loglik : (...)
        Log-likelihood of the measurement under the prediction (the IMM's log Λ_j, eq. 3.22): the
        Gaussian log density of the residual for continuous measurements, the log probability of
        the reported cell for quantized ones (:func:`quantized_kf_update`).
    innovation : (..., m)
        Residual (0 for masked components).
    S : (..., m, m)
        Residual covariance (identity block for masked components).
    """

    x: np.ndarray
    P: np.ndarray
    loglik: np.ndarray
    innovation: np.ndarray
    S: np.ndarray


# ------------------------------------------------------------------------------------------ helpers
def _T(a):
    return np.swapaxes(a, -1, -2)


def symmetrize(P):
    """(P + Pᵀ) / 2 over the last two axes (leading-batch layout)."""
    return 0.5 * (P + _T(P))


def is_symmetric_psd(P, rtol: float = 1e-9, atol: float = 0.0) -> bool:
    """True if every matrix in ``P (..., n, n)`` is symmetric and positive semi-definite.

    Symmetric to ``rtol`` relative to the largest entry; PSD when the smallest eigenvalue is
    ≥ −rtol · (largest eigenvalue) − atol.
    """
    P = np.asarray(P, float)
    scale = np.max(np.abs(P), axis=(-1, -2), keepdims=True)
    if not np.all(np.abs(P - _T(P)) <= rtol * scale + atol):
        return False
    ev = np.linalg.eigvalsh(symmetrize(P))
    return bool(np.all(ev[..., 0] >= -rtol * np.maximum(ev[..., -1], 0.0) - atol))


def to_batch_last(a, n_mat: int):
    """Move the leading batch axes of ``a (..., *mat)`` (``n_mat`` trailing matrix axes) to one last axis.

    Returns ``(a_bl (*mat, B), batch_shape)``.
    """
    a = np.asarray(a, float)
    bshape = a.shape[: a.ndim - n_mat]
    flat = a.reshape((-1,) + a.shape[a.ndim - n_mat:])
    return np.ascontiguousarray(np.moveaxis(flat, 0, -1)), bshape


def from_batch_last(a_bl, batch_shape):
    """Inverse of :func:`to_batch_last`."""
    return np.ascontiguousarray(np.moveaxis(a_bl, -1, 0)).reshape(tuple(batch_shape) + a_bl.shape[:-1])


_SEL_CACHE: dict = {}


def selection_index(C):
    """Row indices of a 0/1 selection matrix: C = I[idx] → idx (the batch-last cores take idx).

    Parameters
    ----------
    C : (m, n) array_like
        Measurement matrix with one 1 per row, zeros elsewhere.

    Returns
    -------
    idx : (m,) int
        Measured state component of each row (cached for repeated matrices).

    Raises
    ------
    ValueError
        If C is not such a selection matrix.
    """
    C = np.asarray(C, float)
    key = (C.shape, C.tobytes())
    hit = _SEL_CACHE.get(key)
    if hit is not None:
        return hit
    if C.ndim == 2 and np.all((C == 0) | (C == 1)) and np.all(C.sum(axis=1) == 1):
        idx = np.argmax(C, axis=1)
        if len(_SEL_CACHE) < 64:
            _SEL_CACHE[key] = idx
        return idx
    raise ValueError("measurement matrix must select state components (one 1 per row)")


def _shared(A):
    """True if per-filter matrices ``A (r, p, q)`` are shared by the batch (no trailing B axis)."""
    return A.ndim == 3


def contract_bl(spec: str, *ops) -> np.ndarray:
    """``np.einsum(spec, *ops)`` summed in a fixed order, so that an aircraft's result does not depend on the batch.

    BLAS (``matmul``) and ``einsum`` choose their kernels by the array sizes — matrix-vector for a
    batch of one, blocked kernels with tails, a contiguous inner reduction when the aircraft axis
    has length 1 — and those kernels round differently, so the same aircraft's estimate differed
    (by ≈ 1e-13 m, enough to flip a CUSUM or matching decision later) with the other aircraft of
    its batch. Here every summed index value gives one elementwise product (no summation), and
    the products are added in index order: the result of each aircraft is the same whatever the
    batch holds.

    Parameters
    ----------
    spec : str
        An explicit einsum specification (``"...->..."``, no ellipsis).
    *ops : ndarray
    """
    plan = _contraction_plan(spec, tuple(o.shape for o in ops))
    if plan is None:
        return np.einsum(spec, *ops)
    if plan.products_spec is not None:  # small: every product at once, then the sums in order
        products = np.einsum(plan.products_spec, *ops)
        products = products.reshape((-1,) + products.shape[plan.n_summed:])
        total = products[0].copy()
        for k in range(1, products.shape[0]):
            np.add(total, products[k], out=total)
        return total
    total = None
    for index in plan.index_sets:
        t = np.einsum(plan.term, *[o[i] for o, i in zip(ops, index)])
        if total is None:
            total = t.copy() if len(ops) == 1 else t  # one operand: einsum may return a view of it
        else:
            np.add(total, t, out=total)
    return total


#: Largest number of elementwise products :func:`contract_bl` forms at once (else one summed index
#: value at a time); chosen by the shapes only, and both ways give the same bits.
CONTRACT_AT_ONCE_MAX = 32768


@dataclass(frozen=True)
class _ContractionPlan:
    term: str  # the elementwise product of one summed index value
    index_sets: list  # per summed index value (in order), each operand's index
    products_spec: str | None  # every product at once, summed indices leading (small contractions)
    n_summed: int


@functools.lru_cache(maxsize=512)
def _contraction_plan(spec: str, shapes: tuple) -> _ContractionPlan | None:
    """:func:`contract_bl`'s plan for ``spec`` on operands of ``shapes`` (None: nothing is summed)."""
    ins_s, out = spec.split("->")
    ins = ins_s.split(",")
    summed = [c for c in dict.fromkeys("".join(ins)) if c not in out]
    if not summed:
        return None
    size: dict[str, int] = {}
    for s, shape in zip(ins, shapes):
        for c, n in zip(s, shape):
            size[c] = max(size.get(c, 1), int(n))  # broadcast axes of length 1
    term = ",".join(s.translate({ord(c): None for c in summed}) for s in ins) + "->" + out
    index_sets = []
    for values in np.ndindex(*(size[c] for c in summed)):
        at = dict(zip(summed, values))
        index_sets.append(tuple(tuple(at.get(c, slice(None)) for c in s) for s in ins))
    n_products = int(np.prod([size[c] for c in summed + list(out)]))
    products_spec = ins_s + "->" + "".join(summed) + out if n_products <= CONTRACT_AT_ONCE_MAX else None
    return _ContractionPlan(term, index_sets, products_spec, len(summed))


def _mm(A, X):
    """A X for A (r, q, n) shared or (r, q, n, B), X (r, n, p, B) → (r, q, p, B)."""
    if _shared(A):
        return contract_bl("rik,rkjb->rijb", A, X)
    return contract_bl("rikb,rkjb->rijb", A, X)


def _mmt(X, A):
    """X Aᵀ for X (r, p, n, B), A (r, q, n) shared or (r, q, n, B) → (r, p, q, B)."""
    if _shared(A):
        return contract_bl("rikb,rjk->rijb", X, A)
    return contract_bl("rikb,rjkb->rijb", X, A)


def _mv(A, x):
    """A x for A (r, q, n) shared or (r, q, n, B), x (r, n, B) → (r, q, B)."""
    if _shared(A):
        return contract_bl("rik,rkb->rib", A, x)
    return contract_bl("rikb,rkb->rib", A, x)


def _sym_bl(P):
    """(P + Pᵀ) / 2 for (r, n, n, B) (one temporary)."""
    out = np.add(P, P.swapaxes(1, 2))
    out *= 0.5
    return out


# ------------------------------------------------------------------------------------------ SPD inverse
def spd_inverse_bl(S):
    """Inverse and log-determinant of SPD matrices in batch-last layout ``S (r, m, m, B)``.

    Cholesky S = L Lᵀ, X = L⁻¹, S⁻¹ = Xᵀ X unrolled over the (small) m on contiguous per-entry
    arrays — O(m³) numpy calls whatever B, elementwise, so an aircraft's result does not depend on
    the batch (the algorithm is chosen by m only; LAPACK on small batches rounded differently).

    Returns
    -------
    Sinv : (r, m, m, B); logdet : (r, B)

    Raises
    ------
    numpy.linalg.LinAlgError
        If some matrix is not positive definite.
    """
    r, m, _, B = S.shape
    if m <= 2:
        return _spd_inverse_closed(S)
    if m == 4:
        return _spd_inverse_4(S)
    s = [[S[:, i, j] for j in range(m)] for i in range(m)]
    L = [[None] * m for _ in range(m)]
    logdet = 0.0
    for j in range(m):
        d2 = s[j][j]
        for k in range(j):
            d2 = d2 - L[j][k] * L[j][k]
        if not np.all(d2 > 0.0):
            raise np.linalg.LinAlgError("matrix is not positive definite (residual covariance S)")
        d = np.sqrt(d2)
        logdet = logdet + np.log(d2)
        L[j][j] = d
        inv_d = 1.0 / d
        for i in range(j + 1, m):
            v = s[i][j]
            for k in range(j):
                v = v - L[i][k] * L[j][k]
            L[i][j] = v * inv_d
    X = [[None] * m for _ in range(m)]
    for i in range(m):
        X[i][i] = 1.0 / L[i][i]
        for j in range(i):
            v = L[i][j] * X[j][j]
            for k in range(j + 1, i):
                v = v + L[i][k] * X[k][j]
            X[i][j] = -v * X[i][i]
    Sinv = np.empty(S.shape)
    for i in range(m):
        for j in range(i + 1):
            v = X[i][i] * X[i][j]
            for k in range(i + 1, m):
                v = v + X[k][i] * X[k][j]
            Sinv[:, i, j] = v
            if i != j:
                Sinv[:, j, i] = v
    return Sinv, logdet


def _spd_inverse_closed(S):
    """Closed-form inverse and log-determinant for m = 1, 2 (batch-last ``S (r, m, m, B)``)."""
    m = S.shape[1]
    if m == 1:
        s = S[:, 0, 0]
        if not np.all(s > 0.0):
            raise np.linalg.LinAlgError("matrix is not positive definite (residual covariance S)")
        return (1.0 / s)[:, None, None], np.log(s)
    a, b, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    det = a * d - b * b
    if not (np.all(a > 0.0) and np.all(det > 0.0)):
        raise np.linalg.LinAlgError("matrix is not positive definite (residual covariance S)")
    inv = 1.0 / det
    Sinv = np.empty(S.shape)
    Sinv[:, 0, 0] = d * inv
    Sinv[:, 1, 1] = a * inv
    Sinv[:, 0, 1] = Sinv[:, 1, 0] = -b * inv
    return Sinv, np.log(det)


def _spd_inverse_4(S):
    """4×4 SPD inverse by 2×2 blocks (Schur complement), batch-last ``S (r, 4, 4, B)``.

    S = [[A, C], [Cᵀ, D]]: Y = A⁻¹ C, T = D − Cᵀ Y, S⁻¹ = [[A⁻¹ + Y T⁻¹ Yᵀ, −Y T⁻¹], [·, T⁻¹]],
    log det S = log det A + log det T; S is PD iff A and T are.
    """
    g = lambda i, j: S[:, i, j]  # noqa: E731
    s00, s01, s11 = g(0, 0), g(0, 1), g(1, 1)
    s02, s03, s12, s13 = g(0, 2), g(0, 3), g(1, 2), g(1, 3)
    s22, s23, s33 = g(2, 2), g(2, 3), g(3, 3)
    detA = s00 * s11 - s01 * s01
    ia = 1.0 / detA
    a00, a01, a11 = s11 * ia, -s01 * ia, s00 * ia
    y00 = a00 * s02 + a01 * s12
    y01 = a00 * s03 + a01 * s13
    y10 = a01 * s02 + a11 * s12
    y11 = a01 * s03 + a11 * s13
    t00 = s22 - (s02 * y00 + s12 * y10)
    t01 = s23 - (s02 * y01 + s12 * y11)
    t11 = s33 - (s03 * y01 + s13 * y11)
    detT = t00 * t11 - t01 * t01
    if not (np.all(s00 > 0.0) and np.all(detA > 0.0) and np.all(t00 > 0.0) and np.all(detT > 0.0)):
        raise np.linalg.LinAlgError("matrix is not positive definite (residual covariance S)")
    it = 1.0 / detT
    i00, i01, i11 = t11 * it, -t01 * it, t00 * it
    w00 = y00 * i00 + y01 * i01  # W = Y T⁻¹
    w01 = y00 * i01 + y01 * i11
    w10 = y10 * i00 + y11 * i01
    w11 = y10 * i01 + y11 * i11
    out = np.empty(S.shape)
    out[:, 0, 0] = a00 + w00 * y00 + w01 * y01
    out[:, 0, 1] = out[:, 1, 0] = a01 + w00 * y10 + w01 * y11
    out[:, 1, 1] = a11 + w10 * y10 + w11 * y11
    out[:, 0, 2] = out[:, 2, 0] = -w00
    out[:, 0, 3] = out[:, 3, 0] = -w01
    out[:, 1, 2] = out[:, 2, 1] = -w10
    out[:, 1, 3] = out[:, 3, 1] = -w11
    out[:, 2, 2] = i00
    out[:, 2, 3] = out[:, 3, 2] = i01
    out[:, 3, 3] = i11
    return out, np.log(detA) + np.log(detT)


def spd_inverse(S):
    """Inverse and log-determinant of SPD matrices ``S (..., m, m)`` (leading-batch wrapper).

    Returns
    -------
    Sinv : (..., m, m); logdet : (...)
    """
    Sb, bs = to_batch_last(S, 2)
    Si, ld = spd_inverse_bl(Sb[None])
    return from_batch_last(Si[0], bs), ld[0].reshape(bs)


def _mask_bl(ystar, nu, S, Pxy):
    """Mask components with non-finite y* (batch-last). Returns ν, S, Pxy, n_valid."""
    valid = np.isfinite(ystar)  # (m, B)
    m = ystar.shape[0]
    if valid.all():
        return nu, S, Pxy, float(m)
    v = valid.astype(float)
    nu = np.where(valid, nu, 0.0)
    S = S * v[:, None, :] * v[None, :, :] + (1.0 - v)[:, None, :] * np.eye(m)[:, :, None]
    Pxy = Pxy * v[None, :, :]
    return nu, S, Pxy, v.sum(axis=0)


def _loglik_bl(nu, Sinv, logdet, n_valid):
    """log N(ν; 0, S), ν (r, m, B), S⁻¹ (r, m, m, B)."""
    q = contract_bl("rib,rijb,rjb->rb", nu, Sinv, nu)
    return -0.5 * (q + logdet + n_valid * _LOG_2PI)


def _kgain_apply(Pxy, Sinv, nu):
    """K = Pxy S⁻¹ (r, n, m, B) and K ν (r, n, B) (:func:`contract_bl`: batch-independent)."""
    K = contract_bl("rikb,rkjb->rijb", Pxy, Sinv)
    return K, contract_bl("rikb,rkb->rib", K, nu)


def _kpt(K, Pxy, out=None, sign=1.0):
    """out + sign · K Pxyᵀ (r, n, n, B); a new array if ``out`` is None."""
    KP = contract_bl("rikb,rjkb->rijb", K, Pxy)
    if out is None:
        return KP if sign > 0 else np.negative(KP, out=KP)
    if sign > 0:
        out += KP
    else:
        out -= KP
    return out


# ------------------------------------------------------------------------------------------ cores
def predict_bl(x, P, A, Q):
    """x⁻ = A x, P⁻ = A P Aᵀ + Q (eqs. 3.37–3.38); batch-last, A, Q shared (r, n, n) or per aircraft."""
    xp = _mv(A, x)
    Pp = _mm(A, _mmt(P, A))
    Pp += Q[..., None] if _shared(Q) else Q
    return xp, Pp


def standard_update_bl(xp, Pp, y, idx, R):
    """Standard update (eqs. 3.49–3.51) with a selection measurement y = x[idx] + v, v ~ N(0, diag R).

    Parameters
    ----------
    xp : (r, n, B); Pp : (r, n, n, B)
    y : (m, B) (NaN components masked)
    idx : (m,) int
    R : (m,) or (m, B) variances

    Returns
    -------
    x, P, loglik (r, B), nu (r, m, B), S (r, m, m, B)
    """
    R = np.asarray(R, float)
    Pxy = Pp[:, :, idx, :]
    S = Pxy[:, idx, :, :].copy()
    m = len(idx)
    S[:, np.arange(m), np.arange(m)] += R if R.ndim == 2 else R[:, None]
    nu = y[None] - xp[:, idx, :]
    nu, S, Pxy, n_valid = _mask_bl(y, nu, S, Pxy)
    Sinv, logdet = spd_inverse_bl(S)
    K, Knu = _kgain_apply(Pxy, Sinv, nu)
    P = _sym_bl(_kpt(K, Pxy, out=Pp.copy(), sign=-1.0))
    return xp + Knu, P, _loglik_bl(nu, Sinv, logdet, n_valid), nu, S


def correlated_step_bl(x, P, y, y_prev, A, Q, idx, M, N, R, form: str = "standard"):
    """Inverse-free correlated-noise predict + update (module docstring), batch-last.

    Parameters
    ----------
    x : (r, n, B); P : (r, n, n, B)
        Posterior at the previous report (the IMM's mixed initial conditions).
    y, y_prev : (m, B)
        This and the previous report (NaN components masked).
    A, Q : (r, n, n) shared or (r, n, n, B)
    idx : (m,) int
        Measured state components (C = I[idx]).
    M, N, R : (m,) or (m, B)
        Diagonals of the correlation over the step, the correlated driving noise, the white noise.
    form : {"standard", "joseph"}

    Returns
    -------
    x, P, loglik (r, B), nu (r, m, B), S (r, m, m, B)
    """
    Mb, Nb, Rb = (np.asarray(v, float) for v in (M, N, R))
    Mb, Nb, Rb = (v if v.ndim == 2 else v[:, None] for v in (Mb, Nb, Rb))  # (m, B) or (m, 1)
    m = len(idx)
    n = x.shape[1]
    Qb = Q if not _shared(Q) else Q[..., None]
    Csel = np.eye(n)[idx]  # C (m, n)
    # G = C A − M C: shared by the batch when A and M are (uniform steps), else per aircraft
    if _shared(A) and Mb.shape[1] == 1:
        G = A[:, idx, :] - Mb[None, :, :] * Csel[None]  # (r, m, n)
    else:
        Ab = A[..., None] if _shared(A) else A
        G = Ab[:, idx] - Mb[None, :, None, :] * Csel[None, :, :, None]  # (r, m, n, B)
    PGt = _mmt(P, G)  # P Gᵀ (r, n, m, B)
    S = _mm(G, PGt)
    S += Qb[:, idx][:, :, idx]  # + C Q Cᵀ
    Re = Nb + Rb + Mb * Mb * Rb  # diagonal of R_e = N + R + M R Mᵀ
    S[:, np.arange(m), np.arange(m)] += Re
    Pxy = _mm(A, PGt)
    Pxy += Qb[:, :, idx]  # + Q Cᵀ
    ystar = y - Mb * y_prev
    Ax = _mv(A, x)
    nu = ystar[None] - (Ax[:, idx, :] - Mb[None] * x[:, idx, :])  # y* − G x
    nu, S, Pxy, n_valid = _mask_bl(ystar, nu, S, Pxy)
    Sinv, logdet = spd_inverse_bl(S)
    K, Knu = _kgain_apply(Pxy, Sinv, nu)
    if form == "standard":
        Pp = _mm(A, _mmt(P, A))
        Pp += Qb  # P⁻ = A P Aᵀ + Q
        P_new = _kpt(K, Pxy, out=Pp, sign=-1.0)  # P⁻ − K S Kᵀ = P⁻ − K Pxyᵀ
    elif form == "joseph":
        # F = A − K G = A − K C A + K M C;  W = I − K C;  P = F P Fᵀ + W Q Wᵀ + K R_e Kᵀ
        r, n, B = x.shape
        Ab = np.broadcast_to(A[..., None], A.shape + (B,)).copy() if _shared(A) else A.copy()
        CA = Ab[:, idx]
        F = Ab
        for k in range(m):
            F -= K[:, :, k, None, :] * CA[:, None, k, :, :]
        F[:, :, idx, :] += K * Mb[None, None]
        W = np.broadcast_to(np.eye(n)[None, :, :, None], (r, n, n, B)).copy()
        W[:, :, idx, :] -= K
        Qf = np.ascontiguousarray(np.broadcast_to(Qb, (r, n, n, B)))
        Kr = K * np.sqrt(Re)[None, None]
        P_new = _mm(F, _mmt(P, F)) + _mm(W, _mmt(Qf, W)) + _kpt(Kr, Kr)
    else:
        raise ValueError(f"form must be 'standard' or 'joseph', got {form!r}")
    return Ax + Knu, _sym_bl(P_new), _loglik_bl(nu, Sinv, logdet, n_valid), nu, S


def quantized_update_bl(xp, Pp, y_q, R, quantum, n_cells: int, z_index: int = 0):
    """Duan et al. quantized scalar update (eqs. 3.52–3.61), batch-last; see :func:`quantized_kf_update`.

    Parameters
    ----------
    xp : (r, n, B); Pp : (r, n, n, B)
    y_q : (B,) reported values (NaN → no update)
    R : float or (B,) white noise variance before quantization
    quantum : float; n_cells : int
    z_index : int
        Measured state component (y = x[z_index] + v).

    Returns
    -------
    x, P, loglik (r, B), r_hat (r, B) = ŷ − ŷ⁻, S (r, B)
    """
    y_q = np.asarray(y_q, float)
    Pc = Pp[:, :, z_index, :]  # P⁻ c (r, n, B)
    yp = xp[:, z_index, :]
    S = Pc[:, z_index, :] + R
    valid = np.isfinite(y_q)
    yq0 = np.where(valid, y_q, 0.0)
    if quantum > 0.0:
        off = quantization_cells(n_cells) * quantum  # g_j − y_q (L,)
        d = (yq0 - yp)[:, None, :] + off[None, :, None]  # (r, L, B)
        inv2S = -0.5 / S
        logw = d * d * inv2S[:, None, :]  # eq. 3.59 in log space
        lmax = logw.max(axis=1)
        w = np.exp(logw - lmax[:, None, :])
        wsum = contract_bl("rlb->rb", w)  # sums over the cells in a fixed order (batch-independent)
        w /= wsum[:, None, :]
        mo = contract_bl("rlb,l->rb", w, off)  # ŷ − y_q (eq. 3.60)
        dev = off[None, :, None] - mo[:, None, :]
        cov_y = contract_bl("rlb,rlb,rlb->rb", w, dev, dev)  # eq. 3.61, in a form that stays ≥ 0
        rh = yq0 + mo - yp
        loglik = np.log(wsum) + lmax - 0.5 * (np.log(S) + _LOG_2PI) + np.log(quantum / n_cells)
    else:
        rh = yq0 - yp
        cov_y = 0.0
        loglik = -0.5 * (rh * rh / S + np.log(S) + _LOG_2PI)
    if not valid.all():
        rh = np.where(valid, rh, 0.0)
        loglik = np.where(valid, loglik, 0.0)
        K = Pc / S[:, None, :] * valid
    else:
        K = Pc / S[:, None, :]
    x = xp + K * rh[:, None, :]
    # (I − K cᵀ) P⁻ (I − K cᵀ)ᵀ + K (R + cov y) Kᵀ = P⁻ − K Pcᵀ − Pc Kᵀ + K Kᵀ (S + cov y)
    KPc = K[:, :, None, :] * Pc[:, None, :, :]
    P = Pp - KPc - KPc.swapaxes(1, 2) + K[:, :, None, :] * K[:, None, :, :] * (S + cov_y)[:, None, None, :]
    return x, _sym_bl(P), loglik, rh, S


# ------------------------------------------------------------------------------------------ public
def _prep_matrix(A, bshape, nbatch):
    """Shared (n, n) → (1, n, n); batched (..., n, n) → (1, n, n, B)."""
    A = np.asarray(A, float)
    if A.ndim == 2:
        return A[None]
    Ab = np.broadcast_to(A, tuple(bshape) + A.shape[-2:]).reshape((nbatch,) + A.shape[-2:])
    return np.ascontiguousarray(np.moveaxis(Ab, 0, -1))[None]


def _prep_vec(v, bshape, nbatch, m):
    v = np.asarray(v, float)
    if v.ndim <= 1:
        return np.broadcast_to(v, (m,)).astype(float)
    vb = np.broadcast_to(v, tuple(bshape) + (m,)).reshape(nbatch, m)
    return np.ascontiguousarray(vb.T)


def kf_predict(x, P, A, Q):
    """Standard prediction x⁻ = A x, P⁻ = A P Aᵀ + Q (eqs. 3.37–3.38).

    Parameters
    ----------
    x : (..., n); P : (..., n, n)
    A : (n, n) or (..., n, n) transition over the step
    Q : (n, n) or (..., n, n) discrete process noise covariance B Q_w Bᵀ over the step
    """
    xb, bs = to_batch_last(x, 1)
    Pb, _ = to_batch_last(P, 2)
    nb = xb.shape[-1]
    xp, Pp = predict_bl(xb[None], Pb[None], _prep_matrix(A, bs, nb), _prep_matrix(Q, bs, nb))
    return from_batch_last(xp[0], bs), from_batch_last(Pp[0], bs)


def kf_update(x_pred, P_pred, y, C, R) -> KFResult:
    """Standard Kalman update (eqs. 3.49–3.51) for a selection measurement y = C x + v.

    Parameters
    ----------
    x_pred : (..., n); P_pred : (..., n, n)
    y : (..., m); NaN components are masked (ignored)
    C : (m, n) 0/1 selection matrix
    R : (m,) or (..., m) diagonal noise variances

    Returns
    -------
    KFResult
    """
    idx = selection_index(C)
    xb, bs = to_batch_last(x_pred, 1)
    Pb, _ = to_batch_last(P_pred, 2)
    nb = xb.shape[-1]
    m = len(idx)
    yb = np.ascontiguousarray(np.broadcast_to(np.asarray(y, float), tuple(bs) + (m,)).reshape(nb, m).T)
    x, P, ll, nu, S = standard_update_bl(xb[None], Pb[None], yb, idx, _prep_vec(R, bs, nb, m))
    return KFResult(from_batch_last(x[0], bs), from_batch_last(P[0], bs), ll[0].reshape(bs),
                    from_batch_last(nu[0], bs), from_batch_last(S[0], bs))


def correlated_kf_step(x, P, y, y_prev, A, Q, C, M, N, R, form: str = "standard") -> KFResult:
    """Predict and update with time-correlated measurement error (Petovello et al., inverse-free).

    Model (eqs. 3.26–3.31): x(k) = A x(k−1) + B w, Cov(B w) = Q; y(k) = C x(k) + v_c(k) + v_w(k);
    v_c(k) = M v_c(k−1) + n(k), n ~ N(0, N); v_w ~ N(0, R). The measurement is differenced,
    y*(k) = y(k) − M y(k−1); S, Pxy, K and the update are those of the module docstring
    (≡ eqs. 3.33–3.41 with P⁻ = A P Aᵀ + Q). A may be singular. With M = 0 this is exactly the
    standard filter with noise N + R.

    Parameters
    ----------
    x : (..., n); P : (..., n, n)
        Posterior at the previous report.
    y, y_prev : (..., m)
        This and the previous report (NaN components are masked).
    A, Q : (n, n) or (..., n, n)
        Transition and discrete process noise covariance over the step.
    C : (m, n)
        0/1 selection matrix.
    M, N, R : (m,) or (..., m)
        Diagonals of the correlation matrix over the step, of the driving covariance of the
        correlated error, and of the white measurement noise covariance.
    form : {"standard", "joseph"}

    Returns
    -------
    KFResult
        ``loglik`` is log N(y* − G x̂; 0, S).
    """
    idx = selection_index(C)
    xb, bs = to_batch_last(x, 1)
    Pb, _ = to_batch_last(P, 2)
    nb = xb.shape[-1]
    m = len(idx)
    yy = [np.ascontiguousarray(np.broadcast_to(np.asarray(v, float), tuple(bs) + (m,)).reshape(nb, m).T)
          for v in (y, y_prev)]
    out = correlated_step_bl(xb[None], Pb[None], yy[0], yy[1], _prep_matrix(A, bs, nb), _prep_matrix(Q, bs, nb),
                             idx, _prep_vec(M, bs, nb, m), _prep_vec(N, bs, nb, m), _prep_vec(R, bs, nb, m),
                             form=form)
    xn, Pn, ll, nu, S = out
    return KFResult(from_batch_last(xn[0], bs), from_batch_last(Pn[0], bs), ll[0].reshape(bs),
                    from_batch_last(nu[0], bs), from_batch_last(S[0], bs))


def correlated_kf_update_petovello(x_pred, P_pred, y, y_prev, A, Q, C, M, N, R) -> KFResult:
    """The thesis's literal correlated-noise update with A⁻¹ (eqs. 3.33–3.41); needs invertible A.

    C* = C − M C A⁻¹ (3.33); R* = N + R + M R Mᵀ + M C A⁻¹ Q A⁻ᵀ Cᵀ Mᵀ (3.35);
    H = Q A⁻ᵀ Cᵀ Mᵀ (3.36); K = (P⁻ C*ᵀ + H)(C* P⁻ C*ᵀ + R* + C* H + Hᵀ C*ᵀ)⁻¹ (3.39);
    x = x⁻ + K (y* − C* x⁻) (3.40); P = P⁻ − K (C* P⁻ C*ᵀ + R* + C* H + Hᵀ C*ᵀ) Kᵀ (3.41).
    Reference implementation for tests (dense numpy.linalg); production code uses
    :func:`correlated_kf_step`.

    Parameters
    ----------
    x_pred, P_pred : prediction A x̂(k−1), A P Aᵀ + Q, leading batch axes
    others
        As in :func:`correlated_kf_step` (M, N, R diagonal vectors).
    """
    C = np.asarray(C, float)
    eye = np.eye(C.shape[0])
    Md = np.asarray(M, float)[..., :, None] * eye
    Nd = np.asarray(N, float)[..., :, None] * eye
    Rd = np.asarray(R, float)[..., :, None] * eye
    Ai = np.linalg.inv(A)
    CAi = C @ Ai
    Cs = C - Md @ CAi
    Rs = Nd + Rd + Md @ Rd @ _T(Md) + Md @ CAi @ Q @ _T(CAi) @ _T(Md)
    H = Q @ _T(Ai) @ C.T @ _T(Md)
    S = Cs @ P_pred @ _T(Cs) + Rs + Cs @ H + _T(H) @ _T(Cs)
    K = (P_pred @ _T(Cs) + H) @ np.linalg.inv(S)
    nu = (y - np.asarray(M) * y_prev) - (Cs @ x_pred[..., None])[..., 0]
    x = x_pred + (K @ nu[..., None])[..., 0]
    P = P_pred - K @ S @ _T(K)
    _, logdet = np.linalg.slogdet(S)
    q = (nu[..., None, :] @ np.linalg.solve(S, nu[..., None]))[..., 0, 0]
    return KFResult(x, P, -0.5 * (q + logdet + C.shape[0] * _LOG_2PI), nu, S)


def quantization_cells(n_cells: int) -> np.ndarray:
    """Cell centres of [−½, ½) split into L equal cells (eq. 3.58), as fractions of the quantum."""
    return (np.arange(n_cells) + 0.5) / n_cells - 0.5


def quantized_kf_update(x_pred, P_pred, y_q, c, R, quantum, n_cells: int) -> KFResult:
    """Kalman update for a quantized scalar measurement (Duan et al., eqs. 3.52–3.61).

    The reported value y_q (midpoint rounding) says only that the true y = x[i] + v lies in
    [y_q − Δ/2, y_q + Δ/2). With ŷ⁻ = x⁻[i] and S = P⁻[i, i] + R (eqs. 3.56–3.57), the interval is
    split into L equal cells with centres g_j (eq. 3.58), weighted P(j) ∝ exp(−½ (g_j − ŷ⁻)² / S)
    (eq. 3.59, in log space), and

        ŷ = Σ P(j) g_j,  cov(y) = Σ P(j) g_j² − ŷ²                     (eqs. 3.60–3.61)
        x = x⁻ + K (ŷ − ŷ⁻),  K = P⁻ c / S                              (eqs. 3.49, 3.52)
        P = (I − K cᵀ) P⁻ (I − K cᵀ)ᵀ + K R Kᵀ + K cov(y) Kᵀ            (eqs. 3.51, 3.53)

    The log-likelihood is log P(y ∈ cell) ≈ log Σ_j N(g_j; ŷ⁻, S) Δ/L (the same midpoint rule), the
    IMM's mode likelihood for a quantized report. With Δ = 0 the update is the standard filter and
    the log-likelihood the Gaussian density.

    Parameters
    ----------
    x_pred : (..., n); P_pred : (..., n, n)
    y_q : (...) reported values; NaN → no update, log-likelihood 0
    c : (n,) unit vector selecting the measured component
    R : float, white noise variance before quantization (m²)
    quantum : float, Δ (m); 0 for an unquantized measurement
    n_cells : int, L ≥ 1

    Returns
    -------
    KFResult
        ``innovation`` (..., 1) is ŷ − ŷ⁻, ``S`` (..., 1, 1).
    """
    c = np.asarray(c, float)
    i = selection_index(c[None])[0]
    xb, bs = to_batch_last(x_pred, 1)
    Pb, _ = to_batch_last(P_pred, 2)
    yq = np.broadcast_to(np.asarray(y_q, float), bs).reshape(-1)
    x, P, ll, rh, S = quantized_update_bl(xb[None], Pb[None], yq, R, quantum, n_cells, z_index=i)
    return KFResult(from_batch_last(x[0], bs), from_batch_last(P[0], bs), ll[0].reshape(bs),
                    rh[0].reshape(tuple(bs) + (1,)), S[0].reshape(tuple(bs) + (1, 1)))
