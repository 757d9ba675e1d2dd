"""Hidden Markov models: the forward-filter kernel, batched scaled forward–backward, the online step.

One kernel filters every chain of the project: :func:`forward_filter` ``(init, trans, log_lik[N, T, K],
lengths)`` — the scaled forward recursion on ragged sequences, longest first. The discrete-symbol
:func:`forward` (learning, eq. 5.5 offline), the behavior filter
(:func:`hier_intent.inference.behavior_hmm.behavior_filter`) and the exact DBN filter
(:func:`hier_intent.inference.dbn_exact.exact_posterior_batch`) are adapters of it, and
:func:`forward_filter_step` (one online step) shares its scaling step.

The navigation model (docs/thesis.md §5, thesis ch. 4) is an HMM whose hidden states are navigation
states and whose observations are matched navigation-state labels. This module holds the
inference half: learning (``hier_intent.learning.baum_welch``) and online intent inference (thesis eq. 5.5)
both call it.

Notation (Rabiner 1989; thesis eqs. 4.7–4.10)::

    π0_i      = p(s_1 = i)                        startprob, shape (S,)
    π_ij      = p(s_{t+1} = j | s_t = i)          transmat, shape (S, S), rows sum to 1
    φ_j(k)    = p(y_t = k | s_t = j)              emissionprob, shape (S, M)
    α̂_t(i)    = p(s_t = i | y_1..y_t)             scaled forward variable (rows sum to 1)
    c_t       = p(y_t | y_1..y_{t-1})             scale, log p(Y) = Σ_t log c_t
    β̂_t(i)    = p(y_{t+1}..y_T | s_t = i) / Π_{u>t} c_u
    γ_t(i)    = α̂_t(i) β̂_t(i) = p(s_t = i | Y)
    ξ_t(i, j) = α̂_t(i) π_ij φ_j(y_{t+1}) β̂_{t+1}(j) / c_{t+1}

Many variable-length sequences are processed at once: they are right-padded into an (N, T)
array with a boolean mask (:class:`PaddedSequences`), then sorted by decreasing length and
stored time-major (:class:`TimeMajorBatch`), so that the sequences alive at step t are a
contiguous prefix. Every step is vectorised over the sequences (the only Python loop runs
over the T time steps) and works in preallocated buffers. The scaling keeps every quantity O(1), so no likelihood
underflows; a zero scale c_t means the observation is impossible under the model and gives a
log-likelihood of −inf for that sequence (reported, never hidden).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = [
    "PaddedSequences",
    "pad_sequences",
    "ForwardBackwardResult",
    "forward",
    "forward_backward",
    "forward_filter",
    "forward_filter_step",
    "emission_counts",
    "expected_counts",
    "log_likelihood",
    "TimeMajorBatch",
    "sample_sequences",
]


@dataclass(frozen=True)
class PaddedSequences:
    """Variable-length label sequences, right-padded.

    Attributes
    ----------
    obs : ndarray of int64, shape (N, T)
        Labels in 0..M−1; padded entries are 0 (never read: see ``mask``).
    mask : ndarray of bool, shape (N, T)
        True where ``obs`` holds a real observation.
    lengths : ndarray of int64, shape (N,)
        Sequence lengths (≥ 1).
    n_symbols : int
        M, the size of the label alphabet.
    """

    obs: np.ndarray
    mask: np.ndarray
    lengths: np.ndarray
    n_symbols: int

    @property
    def n_sequences(self) -> int:
        return int(self.obs.shape[0])

    @property
    def n_observations(self) -> int:
        return int(self.lengths.sum())


def pad_sequences(sequences, n_symbols: int | None = None) -> PaddedSequences:
    """Right-pad a list of integer label sequences.

    Parameters
    ----------
    sequences : sequence of array_like of int, or PaddedSequences
        L sequences, each of length ≥ 1, labels in 0..M−1. A ``PaddedSequences`` is returned
        unchanged (after checking ``n_symbols``).
    n_symbols : int, optional
        M. Default: 1 + the largest label.

    Returns
    -------
    PaddedSequences

    Raises
    ------
    ValueError
        If there are no sequences, a sequence is empty or not 1-D, a label is not an integer
        or lies outside 0..M−1.
    """
    if isinstance(sequences, PaddedSequences):
        if n_symbols is not None and n_symbols < sequences.n_symbols:
            raise ValueError(f"sequences use {sequences.n_symbols} symbols, more than n_symbols={n_symbols}")
        if n_symbols is not None and n_symbols != sequences.n_symbols:
            return PaddedSequences(sequences.obs, sequences.mask, sequences.lengths, int(n_symbols))
        return sequences
    seqs = [np.asarray(s) for s in sequences]
    if len(seqs) == 0:
        raise ValueError("no sequences given")
    for i, s in enumerate(seqs):
        if s.ndim != 1:
            raise ValueError(f"sequence {i} must be 1-D, got shape {s.shape}")
        if s.size == 0:
            raise ValueError(f"sequence {i} is empty")
        if not (np.issubdtype(s.dtype, np.integer) or (np.issubdtype(s.dtype, np.floating)
                                                        and np.all(s == np.round(s)))):
            raise ValueError(f"sequence {i} holds non-integer labels")
    lengths = np.array([s.size for s in seqs], dtype=np.int64)
    flat = np.concatenate(seqs).astype(np.int64)
    if flat.min() < 0:
        raise ValueError(f"labels must be ≥ 0, got {flat.min()}")
    m = int(flat.max()) + 1 if n_symbols is None else int(n_symbols)
    if flat.max() >= m:
        raise ValueError(f"label {flat.max()} outside 0..{m - 1} (n_symbols={m})")
    n, t = len(seqs), int(lengths.max())
    mask = np.arange(t)[None, :] < lengths[:, None]
    obs = np.zeros((n, t), dtype=np.int64)
    obs[mask] = flat  # row-major fill matches the concatenation order
    return PaddedSequences(obs, mask, lengths, m)


def _dense(a) -> np.ndarray:
    return a.toarray() if sp.issparse(a) else np.asarray(a, dtype=float)


def _check_params(startprob, transmat, emissionprob, n_symbols: int):
    pi0 = np.asarray(startprob, dtype=float)
    P = _dense(transmat)
    B = _dense(emissionprob)
    S = pi0.shape[0]
    if pi0.ndim != 1 or P.shape != (S, S) or B.ndim != 2 or B.shape[0] != S:
        raise ValueError(f"inconsistent shapes: startprob {pi0.shape}, transmat {P.shape}, "
                         f"emissionprob {B.shape}")
    if B.shape[1] < n_symbols:
        raise ValueError(f"emissionprob has {B.shape[1]} symbols, sequences use {n_symbols}")
    for name, a in (("startprob", pi0), ("transmat", P), ("emissionprob", B)):
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"{name} must be finite and non-negative")
    return pi0, P, B


class TimeMajorBatch:
    """Sequences sorted by decreasing length and stored time-major (internal fast layout).

    At time t the sequences still running are the prefix ``0 .. n_alive[t] − 1``, so every
    step works on contiguous slices without masks. Build once, reuse over EM iterations: the
    batch also owns the work arrays of the forward–backward pass (allocated on first use), so
    one batch must not be used by two threads at once.

    Attributes
    ----------
    order : ndarray, shape (N,)
        Sorted position → original sequence index.
    obs : ndarray of int64, shape (T, N)
        Labels in sorted order (0 on padded steps).
    n_alive : ndarray of int64, shape (T,)
        Number of sequences with length > t.
    indicator : scipy.sparse.csr_array, shape (M, T·N)
        [y = k] over the real observations of the flattened (T, N) layout.
    sequences : PaddedSequences
    """

    def __init__(self, sequences: PaddedSequences):
        self.sequences = sequences
        self.order = np.argsort(-sequences.lengths, kind="stable")
        lengths = sequences.lengths[self.order]
        T = sequences.obs.shape[1]
        self.obs = np.ascontiguousarray(sequences.obs[self.order].T)
        self.n_alive = (lengths[None, :] > np.arange(T)[:, None]).sum(axis=1)
        valid = np.flatnonzero(sequences.mask[self.order].T.ravel())
        y = self.obs.ravel()[valid]
        self.indicator = sp.csr_array((np.ones(valid.size), (y, valid)),
                                      shape=(sequences.n_symbols, self.obs.size))
        self._work: dict[str, np.ndarray] = {}
        self._work_states = -1

    def work(self, n_states: int) -> dict[str, np.ndarray]:
        """Reusable zero-initialised work arrays for S states (rows past ``n_alive`` stay 0)."""
        if self._work_states != n_states:
            T, N = self.obs.shape
            S = n_states
            self._work = {name: np.zeros((T, N, S)) for name in ("Bt", "alpha", "W", "gamma")}
            self._work["c"] = np.ones((T, N))
            self._work["logc"] = np.zeros((T, N))
            self._work["beta"] = np.ones((2, N, S))
            self._work_states = S
        return self._work

    def to_sequence_major(self, a: np.ndarray) -> np.ndarray:
        """(T, N, ...) sorted → (N, T, ...) in the original sequence order (a new array)."""
        out = np.empty_like(a)
        out[:, self.order] = a
        return np.ascontiguousarray(np.swapaxes(out, 0, 1))

    def per_sequence(self, v: np.ndarray) -> np.ndarray:
        """(N,) sorted → (N,) in the original order (a new array)."""
        out = np.empty_like(v)
        out[self.order] = v
        return out


def _normalise_rows(u, c, logc) -> None:
    """The scaling step of the forward filter, in place: u (n, S) unnormalised → α̂ = u / c.

    Writes c = Σ_i u_i (n,) and log c (n,). A row with c = 0 (an observation impossible under the
    model) becomes α̂ = 0 with log c = −inf (reported, never hidden).
    """
    np.matmul(u, np.ones(u.shape[1]), out=c)
    if c.min(initial=1.0) > 0:
        u /= c[:, None]
        np.log(c, out=logc)
        return
    ok = c > 0
    np.divide(u, c[:, None], out=u, where=ok[:, None])
    u[~ok] = 0.0
    with np.errstate(divide="ignore"):
        np.log(c, out=logc)


def _forward_scaled_tm(init, P, lik, n_alive, alpha, c, logc) -> None:
    """The scaled forward recursion in the time-major layout, longest sequence first (in place).

    α_1 = π0 ⊙ φ(y_1); α_t = (α̂_{t−1} Π) ⊙ φ(y_t); α̂_t = α_t / c_t (thesis eq. 5.5 per step).

    Parameters
    ----------
    init : (S,); P : (S, S) dense, ``P[i, j] = p(next = j | now = i)``
    lik : (T, N, S)
        φ(y_t) per step and sequence (any positive scale per step and sequence).
    n_alive : (T,) int
        Sequences alive at t: the prefix 0..n_alive[t] − 1 (sorted by decreasing length).
    alpha : (T, N, S); c, logc : (T, N)
        Outputs, written on the alive prefix only (padded entries keep their contents).
    """
    for t in range(lik.shape[0]):
        n = n_alive[t]
        if n == 0:
            break
        a = alpha[t, :n]
        if t == 0:
            np.multiply(init[None, :], lik[0, :n], out=a)
        else:
            np.matmul(alpha[t - 1, :n], P, out=a)
            np.multiply(a, lik[t, :n], out=a)
        _normalise_rows(a, c[t, :n], logc[t, :n])


def forward_filter(init, trans, log_lik, lengths=None):
    """The forward-filter kernel: filtered posteriors of N ragged sequences of any emission model.

    Scaled forward algorithm (Rabiner 1989; thesis eq. 5.5 at every step), vectorised over the
    sequences: they are sorted longest first so that the ones alive at step t are a prefix, and each
    step's likelihoods are scaled by their maximum over the states (log-sum-exp shift: nothing
    underflows; the shift is added back to the log-evidence). :func:`forward` (discrete symbols),
    :func:`hier_intent.inference.behavior_hmm.behavior_filter` and
    :func:`hier_intent.inference.dbn_exact.exact_posterior_batch` are adapters of it.

    Parameters
    ----------
    init : (K,)
        π0_i = p(z_1 = i).
    trans : (K, K) array or sparse
        ``trans[i, j] = p(z_{t+1} = j | z_t = i)`` (rows sum to 1).
    log_lik : (N, T, K)
        log p(y_t | z_t = k); entries past a sequence's length are ignored. −inf allowed (a
        structural zero); NaN and +inf are not.
    lengths : (N,) int, optional
        Steps per sequence, 0..T (default T each).

    Returns
    -------
    filtered : (N, T, K)
        α̂_t(k) = p(z_t = k | y_1..y_t); 0 on padded steps and from an impossible step on.
    log_evidence : (N, T)
        log p(y_t | y_1..y_{t−1}) (its sum over t is log p(Y)); 0 on padded steps, −inf at an
        impossible step (every state has zero probability) and after it.

    Raises
    ------
    ValueError
        On inconsistent shapes, lengths outside 0..T, NaN or +inf log-likelihoods.
    """
    ll = np.asarray(log_lik, dtype=float)
    if ll.ndim != 3:
        raise ValueError(f"log_lik must have shape (N, T, K), got {ll.shape}")
    N, T, K = ll.shape
    pi0, P = np.asarray(init, dtype=float), _dense(trans)
    if pi0.shape != (K,) or P.shape != (K, K):
        raise ValueError(f"init {pi0.shape} / trans {P.shape} do not match K = {K}")
    L = np.full(N, T, np.int64) if lengths is None else np.asarray(lengths, np.int64)
    if L.shape != (N,) or L.min(initial=0) < 0 or L.max(initial=0) > T:
        raise ValueError(f"lengths must be ({N},) integers in 0..{T}")
    order = np.argsort(-L, kind="stable")
    Ls = L[order]
    valid = np.arange(T)[:, None] < Ls[None, :]  # (T, N) time-major, sorted
    lls = np.ascontiguousarray(np.swapaxes(ll[order], 0, 1))  # (T, N, K)
    if np.isnan(lls[valid]).any() or (lls[valid] == np.inf).any():
        raise ValueError("log-likelihoods must not be NaN or +inf")
    with np.errstate(invalid="ignore"):
        m = lls.max(axis=2, initial=-np.inf)
        m = np.where(valid & np.isfinite(m), m, 0.0)  # scale (0 on padding and at all-zero steps)
        lik = np.exp(lls - m[:, :, None])  # read on the alive prefix only
    alpha = np.zeros((T, N, K))
    c, logc = np.ones((T, N)), np.zeros((T, N))
    _forward_scaled_tm(pi0, P, lik, valid.sum(axis=1), alpha, c, logc)
    filtered = np.empty((N, T, K))
    filtered[order] = np.swapaxes(alpha, 0, 1)
    log_ev = np.empty((N, T))
    log_ev[order] = np.where(valid, logc + m, 0.0).T
    return filtered, log_ev


def _forward_tm(pi0, P, B, batch: TimeMajorBatch):
    """Scaled forward pass of discrete symbols in the time-major layout, into the batch's work arrays.

    The adapter of the kernel's recursion (:func:`forward_filter`) for Baum–Welch: fills ``Bt`` =
    φ(y_t) (T, N, S), ``alpha`` = α̂ (T, N, S) (zero on padded steps), ``c`` (T, N) (1 on padded
    steps, 0 at an impossible observation) and ``logc`` (0 on padded steps, −inf at an impossible
    observation). Returns the work dict.
    """
    w = batch.work(pi0.shape[0])
    np.take(np.ascontiguousarray(B.T), batch.obs, axis=0, out=w["Bt"])
    _forward_scaled_tm(pi0, P, w["Bt"], batch.n_alive, w["alpha"], w["c"], w["logc"])
    return w


def _forward_backward_tm(pi0, P, B, batch: TimeMajorBatch):
    """E-step in the time-major layout.

    Returns loglik (N,) in sorted order and the work dict, whose ``gamma`` (T, N, S) holds γ
    and ``alpha`` α̂, plus Σξ (S, S). The work arrays are overwritten by the next call.
    """
    w = _forward_tm(pi0, P, B, batch)
    Bt, alpha, c, logc, W, gamma, beta = (w[k] for k in ("Bt", "alpha", "c", "logc", "W",
                                                          "gamma", "beta"))
    T, N, S = alpha.shape
    loglik = logc.sum(axis=0)
    ok = np.isfinite(loglik)
    if not ok.all():
        alpha[:, ~ok] = 0.0  # impossible sequences contribute nothing to γ, ξ
        c[:, ~ok] = 1.0
    # Backward with a rolling β̂: β̂_T = 1; β̂_{t−1} = Π (φ(y_t) ⊙ β̂_t) / c_t = Π W_t.
    PT = np.ascontiguousarray(P.T)
    cur, prev = beta[0], beta[1]
    cur[:] = 1.0
    np.copyto(gamma[T - 1], alpha[T - 1])  # γ_T = α̂_T
    for t in range(T - 1, 0, -1):
        n = batch.n_alive[t]
        wt = W[t, :n]
        np.multiply(Bt[t, :n], cur[:n], out=wt)
        wt /= c[t, :n, None]
        np.matmul(wt, PT, out=prev[:n])
        prev[n:] = 1.0  # sequences that end at t − 1
        np.multiply(alpha[t - 1], prev, out=gamma[t - 1])  # γ_t = α̂_t ⊙ β̂_t
        cur, prev = prev, cur
    # Σ_t ξ_t(i, j) = π_ij Σ_t α̂_{t−1}(i) W_t(j): one (S × N(T−1)) @ (N(T−1) × S) product
    # (W is zero on padded steps).
    if T > 1:
        xi_sum = (alpha[:-1].reshape(-1, S).T @ W[1:].reshape(-1, S)) * P
    else:
        xi_sum = np.zeros((S, S))
    return loglik, w, xi_sum


def _prepare(sequences, n_symbols=None) -> TimeMajorBatch:
    if isinstance(sequences, TimeMajorBatch):
        return sequences
    return TimeMajorBatch(pad_sequences(sequences, n_symbols))


def forward(startprob, transmat, emissionprob, sequences):
    """Forward pass only: filtered posteriors and log-likelihoods of many sequences.

    Parameters
    ----------
    startprob : array_like, shape (S,)
        π0.
    transmat : array_like or sparse, shape (S, S)
        π_ij = p(next = j | now = i).
    emissionprob : array_like or sparse, shape (S, M)
        φ_j(k) = p(y = k | s = j); rows may sum to < 1 (the missing mass is for labels that
        never occur in the sequences).
    sequences : list of int arrays, PaddedSequences or TimeMajorBatch

    Returns
    -------
    alpha : ndarray, shape (N, T, S)
        α̂_t(i) = p(s_t = i | y_1..y_t); zero on padded steps and after an impossible
        observation.
    log_likelihood : ndarray, shape (N,)
        log p(Y^l | λ) = Σ_t log c_t (−inf if a sequence is impossible).
    """
    batch = _prepare(sequences)
    pi0, P, B = _check_params(startprob, transmat, emissionprob, batch.sequences.n_symbols)
    w = _forward_tm(pi0, P, B, batch)
    return batch.to_sequence_major(w["alpha"]), batch.per_sequence(w["logc"].sum(axis=0))


def log_likelihood(startprob, transmat, emissionprob, sequences) -> np.ndarray:
    """log p(Y^l | λ) per sequence, shape (N,) (forward pass only)."""
    batch = _prepare(sequences)
    pi0, P, B = _check_params(startprob, transmat, emissionprob, batch.sequences.n_symbols)
    w = _forward_tm(pi0, P, B, batch)
    return batch.per_sequence(w["logc"].sum(axis=0))


@dataclass(frozen=True)
class ForwardBackwardResult:
    """Output of :func:`forward_backward` for N sequences, S states.

    Attributes
    ----------
    log_likelihood : ndarray, shape (N,)
        log p(Y^l | λ) per sequence (−inf when impossible).
    gamma : ndarray, shape (N, T, S)
        γ_t(i) = p(s_t = i | Y^l); zero on padded steps and for impossible sequences.
    xi_sum : ndarray, shape (S, S)
        Σ_l Σ_{t<T_l} ξ^l_t(i, j), the expected transition counts (possible sequences only).
    alpha : ndarray, shape (N, T, S)
        Filtered posteriors α̂_t(i).
    sequences : PaddedSequences
    """

    log_likelihood: np.ndarray
    gamma: np.ndarray
    xi_sum: np.ndarray
    alpha: np.ndarray
    sequences: PaddedSequences

    @property
    def total_log_likelihood(self) -> float:
        """Σ_l log p(Y^l | λ) (thesis eq. 4.6, in logs)."""
        return float(self.log_likelihood.sum())


def forward_backward(startprob, transmat, emissionprob, sequences) -> ForwardBackwardResult:
    """Batched scaled forward–backward (Rabiner's multiple-sequence E-step, thesis eqs. 4.7–4.10).

    Parameters
    ----------
    startprob, transmat, emissionprob
        As in :func:`forward`. Sparse matrices are densified (S is small).
    sequences : list of int arrays, PaddedSequences or TimeMajorBatch

    Returns
    -------
    ForwardBackwardResult
    """
    batch = _prepare(sequences)
    pi0, P, B = _check_params(startprob, transmat, emissionprob, batch.sequences.n_symbols)
    loglik, w, xi_sum = _forward_backward_tm(pi0, P, B, batch)
    return ForwardBackwardResult(batch.per_sequence(loglik), batch.to_sequence_major(w["gamma"]),
                                 xi_sum, batch.to_sequence_major(w["alpha"]), batch.sequences)


def expected_counts(startprob, transmat, emissionprob, batch: TimeMajorBatch):
    """Sufficient statistics of one E-step (for Baum–Welch), without re-ordering the output.

    Returns
    -------
    loglik : ndarray, shape (N,)
        Per sequence, in the original order.
    start : ndarray, shape (S,)
        Σ_l γ^l_1(i).
    trans : ndarray, shape (S, S)
        Σ_l Σ_t ξ^l_t(i, j).
    emit : ndarray, shape (S, M)
        Σ_l Σ_t γ^l_t(j) [y^l_t = k].
    """
    pi0, P, B = _check_params(startprob, transmat, emissionprob, batch.sequences.n_symbols)
    loglik, w, xi_sum = _forward_backward_tm(pi0, P, B, batch)
    gamma = w["gamma"]
    S = pi0.shape[0]
    emit = (batch.indicator @ gamma.reshape(-1, S)).T
    if emit.shape[1] < B.shape[1]:
        emit = np.hstack([emit, np.zeros((S, B.shape[1] - emit.shape[1]))])
    return batch.per_sequence(loglik), gamma[0].sum(axis=0), xi_sum, emit


def emission_counts(gamma, sequences: PaddedSequences, n_symbols: int | None = None) -> np.ndarray:
    """Expected emission counts Σ_l Σ_t γ^l_t(j) [y^l_t = k] (numerator of thesis eq. 4.10).

    Parameters
    ----------
    gamma : ndarray, shape (N, T, S)
    sequences : PaddedSequences
    n_symbols : int, optional
        M (default ``sequences.n_symbols``).

    Returns
    -------
    ndarray, shape (S, M)
    """
    m = sequences.n_symbols if n_symbols is None else int(n_symbols)
    y = sequences.obs[sequences.mask]
    g = gamma[sequences.mask]  # (n_obs, S)
    ind = sp.csr_array((np.ones(y.size), (y, np.arange(y.size))), shape=(m, y.size))
    return (ind @ g).T


def forward_filter_step(belief, transmat, likelihood):
    """One online step of the forward filter (thesis eq. 5.5).

    p(s(0) = j | Y) ∝ φ_j(y) Σ_i π_ij p(s(−1) = i | Y).

    Parameters
    ----------
    belief : array_like, shape (S,) or (N, S)
        p(s(−1) = i | Y) for one or N aircraft. To start a chain, pass the initial
        distribution π0 with ``transmat=None`` (no transition is applied).
    transmat : array_like or sparse, shape (S, S), or None
        π_ij = p(next = j | now = i).
    likelihood : array_like, shape (S,) or (N, S)
        φ_j(y) for the new observation (a column of the observation model), per aircraft.

    Returns
    -------
    posterior : ndarray, same shape as ``belief``
        p(s(0) = j | Y). All zeros where the observation does not fit the model (every
        unnormalised entry is 0, docs/thesis.md §6).
    log_norm : float or ndarray, shape (N,)
        log Σ_j φ_j(y) Σ_i π_ij p_i = log p(y | past); −inf where the observation does not fit.
    """
    b = np.asarray(belief, dtype=float)
    one = b.ndim == 1
    b2 = np.atleast_2d(b)
    if transmat is None:
        pred = b2
    elif sp.issparse(transmat):
        pred = np.asarray((transmat.T @ b2.T).T)  # Σ_i π_ij b_i without densifying Π
    else:
        pred = b2 @ np.asarray(transmat, dtype=float)
    post = pred * np.broadcast_to(np.asarray(likelihood, dtype=float), pred.shape)
    z, log_norm = np.empty(post.shape[0]), np.empty(post.shape[0])
    _normalise_rows(post, z, log_norm)  # the kernel's scaling step (forward_filter)
    if one:
        return post[0], float(log_norm[0])
    return post, log_norm


def sample_sequences(startprob, transmat, emissionprob, lengths, rng: np.random.Generator):
    """Draw label sequences from a discrete HMM (vectorised over sequences; for tests, benchmarks).

    Parameters
    ----------
    startprob : array_like, shape (S,)
    transmat : array_like or sparse, shape (S, S)
        π_ij = p(next = j | now = i).
    emissionprob : array_like or sparse, shape (S, M)
        Rows must sum to 1.
    lengths : array_like of int, shape (N,)
        Sequence lengths (≥ 1).
    rng : numpy.random.Generator

    Returns
    -------
    sequences : list of N int64 arrays
    states : list of N int64 arrays
        The hidden state paths.
    """
    pi0, P, B = _check_params(startprob, transmat, emissionprob, 0)
    for name, a in (("startprob", pi0), ("transmat", P), ("emissionprob", B)):
        if not np.allclose(a.sum(axis=-1), 1.0, atol=1e-8):
            raise ValueError(f"{name} rows must sum to 1 to sample")
    lengths = np.asarray(lengths, dtype=np.int64)
    if lengths.ndim != 1 or lengths.size == 0 or lengths.min() < 1:
        raise ValueError("lengths must be a non-empty 1-D array of integers ≥ 1")
    N, T = lengths.size, int(lengths.max())
    cP, cB = np.cumsum(P, axis=1), np.cumsum(B, axis=1)

    def draw(cdf_rows):  # inverse CDF, one uniform per row
        u = rng.random(cdf_rows.shape[0])[:, None]
        return np.minimum((cdf_rows < u).sum(axis=1), cdf_rows.shape[1] - 1)

    s = np.empty((N, T), dtype=np.int64)
    y = np.empty((N, T), dtype=np.int64)
    s[:, 0] = draw(np.broadcast_to(np.cumsum(pi0), (N, pi0.size)))
    for t in range(T):
        if t > 0:
            s[:, t] = draw(cP[s[:, t - 1]])
        y[:, t] = draw(cB[s[:, t]])
    return ([y[i, :L].copy() for i, L in enumerate(lengths)],
            [s[i, :L].copy() for i, L in enumerate(lengths)])
