"""Baum–Welch learning of the navigation-model HMM with transition pruning (thesis §4.4, §4.5.2).

Rabiner's multiple-sequence re-estimation (thesis eqs. 4.6, 4.9, 4.10) over the batched scaled
forward–backward of :mod:`hier_intent.inference.hmm`::

    π0_i  ← (1/L) Σ_l γ^l_1(i)
    π_ij  ← Σ_l Σ_{t<T_l} ξ^l_t(i, j) / Σ_l Σ_{t<T_l} γ^l_t(i)              (4.9)
    φ_j(k) ← Σ_l Σ_t γ^l_t(j) [y^l_t = k] / Σ_l Σ_t γ^l_t(j)                (4.10)

Procedure (docs/thesis.md §5): (1) start fully connected with uniform transitions and run EM to
convergence; (2) prune every transition with π_ij < ``prune_threshold`` (1e-6), renormalise the
rows; (3) re-estimate on the sparse structure (EM keeps a zero at zero, so the structure is
preserved). The transitions and observations are stored as ``scipy.sparse.csr_array``.

E-step as map-reduce (docs/scale.md): the sequences are cut, in the order given, into
partitions of ``partition_size`` sequences (:func:`partition_bounds`); each partition's
sufficient statistics (log-likelihood, Σγ_1, Σξ, Σγ[y = k]) are computed where the partition
lives (:func:`estep_partition`, on the executor's workers) and summed on the client in partition
order (:func:`sum_statistics`), where the M-step runs. The partitions depend only on the data and
``partition_size``, never on the executor or the number of workers, and the sum runs in a fixed
order, so a fit is reproducible bit for bit whatever runs it; another partitioning changes only
the rounding (relative log-likelihood ≈ 1e-15, the same structure). One partition (the default
for up to 5,000 sequences) is the single batched pass in this process.

Convergence (a design choice): the thesis gives none. EM stops when the gain of the total
log-likelihood over one iteration is below ``tol × (number of observations)``, i.e. the mean
log-likelihood per observation improves by less than ``tol`` nats (default 1e-4), or after
``max_iter`` iterations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from sklearn.base import BaseEstimator
from threadpoolctl import threadpool_limits

from hier_intent.inference.hmm import (
    PaddedSequences,
    TimeMajorBatch,
    expected_counts,
    forward,
    forward_backward,
    pad_sequences,
)
from hier_intent.parallel import LocalExecutor, TaskExecutor, active_executor

__all__ = ["BaumWelchHMM", "prune_transitions", "default_emission_init", "initial_emission", "initial_parameters",
           "EStepPartition", "EStepStatistics", "estep_partition", "sum_statistics", "partition_bounds",
           "DEFAULT_PARTITION_SIZE"]

#: Sequences per E-step partition of :class:`BaumWelchHMM` (module docstring): the work arrays of a
#: partition take 32 · S · T_max bytes per sequence (S states, T_max its longest sequence).
DEFAULT_PARTITION_SIZE = 5000


def initial_parameters(n_states: int, n_symbols, init_startprob, init_transmat, init_emissionprob,
                       n_symbols_data: int):
    """The starting (π0, Π, Φ) of an HMM fit (Baum–Welch or Pyro), checked.

    Parameters
    ----------
    n_states : int
        S ≥ 1.
    n_symbols, init_emissionprob, n_symbols_data
        As :func:`initial_emission`.
    init_startprob : array_like, shape (S,), or None
        π0; ``None`` → uniform.
    init_transmat : array_like or scipy.sparse matrix, shape (S, S), or None
        Π, ``P[i, j] = p(next = j | now = i)``; ``None`` → uniform.

    Returns
    -------
    pi0 : ndarray, shape (S,)
    P : ndarray, shape (S, S)
    B : ndarray, shape (S, M)
    M : int

    Raises
    ------
    ValueError
        S < 1, wrong shapes, or a distribution that is negative, not finite or whose rows do not
        sum to 1.
    """
    S = int(n_states)
    if S < 1:
        raise ValueError(f"n_states must be ≥ 1, got {n_states}")
    B, M = initial_emission(S, n_symbols, init_emissionprob, n_symbols_data)
    pi0 = np.full(S, 1.0 / S) if init_startprob is None else np.array(init_startprob, dtype=float)
    P = (np.full((S, S), 1.0 / S) if init_transmat is None
         else np.array(init_transmat.toarray() if sp.issparse(init_transmat) else init_transmat, dtype=float))
    if pi0.shape != (S,) or P.shape != (S, S):
        raise ValueError(f"init_startprob/init_transmat must have shapes {(S,)}, {(S, S)}")
    for name, a in (("init_startprob", pi0), ("init_transmat", P), ("init_emissionprob", B)):
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"{name} must be finite and non-negative")
        if not np.allclose(a.sum(axis=-1), 1.0, atol=1e-8):
            raise ValueError(f"{name} rows must sum to 1")
    return pi0, P, B, M


def initial_emission(n_states: int, n_symbols, init_emissionprob, n_symbols_data: int):
    """The starting observation model B (S × M) of an HMM fit, checked against the data.

    Parameters
    ----------
    n_states : int
        S.
    n_symbols : int or None
        M; ``None`` means M = S (labels are the states) or the width of ``init_emissionprob``.
    init_emissionprob : array_like or scipy.sparse matrix, shape (S, M), or None
        Given start; ``None`` → :func:`default_emission_init` (requires M = S).
    n_symbols_data : int
        One more than the largest label in the sequences.

    Returns
    -------
    B : ndarray, shape (S, M)
    M : int
    """
    S = int(n_states)
    if init_emissionprob is None:
        M = S if n_symbols is None else int(n_symbols)
        if M != S:
            raise ValueError("init_emissionprob is required when n_symbols != n_states")
        B = default_emission_init(S)
    else:
        B = np.array(init_emissionprob.toarray() if sp.issparse(init_emissionprob)
                     else init_emissionprob, dtype=float)
        M = B.shape[1] if n_symbols is None else int(n_symbols)
        if B.shape != (S, M):
            raise ValueError(f"init_emissionprob must have shape {(S, M)}, got {B.shape}")
    if n_symbols_data > M:
        raise ValueError(f"sequences use label {n_symbols_data - 1}, outside 0..{M - 1}")
    return B, M


def default_emission_init(n_states: int, diagonal: float = 0.9) -> np.ndarray:
    """Initial observation model when labels are the states themselves (M = S).

    φ_j(j) = ``diagonal``, φ_j(k ≠ j) = (1 − diagonal)/(S − 1) (a design choice): an observed label is the
    true state with probability 0.9. It breaks the symmetry of the uniform transition start
    without any random draw.

    Returns
    -------
    ndarray, shape (S, S)
    """
    if n_states == 1:
        return np.ones((1, 1))
    if not 0.0 < diagonal < 1.0:
        raise ValueError(f"diagonal must be in (0, 1), got {diagonal}")
    B = np.full((n_states, n_states), (1.0 - diagonal) / (n_states - 1))
    np.fill_diagonal(B, diagonal)
    return B


def prune_transitions(transmat, threshold: float) -> sp.csr_array:
    """Remove transitions with π_ij < threshold and renormalise the rows (thesis §4.4).

    Parameters
    ----------
    transmat : array_like or sparse, shape (S, S)
        Row-stochastic, π_ij = p(next = j | now = i).
    threshold : float
        Entries strictly below it are removed (1e-6 in the thesis).

    Returns
    -------
    scipy.sparse.csr_array, shape (S, S)
        Rows sum to 1; exactly the entries ≥ threshold are stored.

    Raises
    ------
    ValueError
        If a row would lose every transition (threshold > max of the row).
    """
    P = transmat.toarray() if sp.issparse(transmat) else np.array(transmat, dtype=float)
    keep = P >= threshold
    if not np.all(keep.any(axis=1)):
        bad = np.flatnonzero(~keep.any(axis=1))
        raise ValueError(f"pruning at {threshold} removes every transition of states {bad.tolist()}")
    P = np.where(keep, P, 0.0)
    P /= P.sum(axis=1, keepdims=True)
    out = sp.csr_array(P)
    out.eliminate_zeros()
    return out


def _normalise_rows(counts, previous):
    """Row-normalise expected counts; a row with no expected visits keeps its previous values.

    That repair (documented) keeps every row stochastic for a state the data never visits.
    """
    tot = counts.sum(axis=1, keepdims=True)
    empty = tot[:, 0] <= 0
    out = np.divide(counts, tot, out=np.zeros_like(counts), where=~empty[:, None])
    out[empty] = previous[empty]
    return out


def partition_bounds(n_sequences: int, partition_size: int | None) -> list[tuple[int, int]]:
    """Contiguous ``[start, stop)`` ranges of ``partition_size`` sequences (the last may be shorter).

    ``None``, or a size ≥ ``n_sequences``: one partition. Depends on nothing but its arguments.
    """
    n = int(n_sequences)
    if partition_size is None or int(partition_size) >= n:
        return [(0, n)]
    size = int(partition_size)
    if size < 1:
        raise ValueError(f"partition_size must be ≥ 1, got {partition_size}")
    return [(a, min(a + size, n)) for a in range(0, n, size)]


class EStepPartition:
    """The label sequences of one E-step partition, kept where they were built.

    Parameters
    ----------
    offset : int
        Index of the partition's first sequence among all sequences (for error messages).
    sequences : PaddedSequences

    Notes
    -----
    The time-major layout and its work arrays (:class:`~hier_intent.inference.hmm.TimeMajorBatch`)
    are built on first use and reused by later E-steps in the same process; they are dropped when
    the partition is pickled (sent to another process), so only the labels travel.
    """

    def __init__(self, offset: int, sequences: PaddedSequences):
        self.offset = int(offset)
        self.sequences = sequences
        self._batch: TimeMajorBatch | None = None

    def batch(self) -> TimeMajorBatch:
        """The time-major batch (built once per process)."""
        if self._batch is None:
            self._batch = TimeMajorBatch(self.sequences)
        return self._batch

    def __getstate__(self):
        return {"offset": self.offset, "sequences": self.sequences}

    def __setstate__(self, state):
        self.offset = state["offset"]
        self.sequences = state["sequences"]
        self._batch = None


@dataclass
class EStepStatistics:
    """Sufficient statistics of an E-step over some sequences (thesis eqs. 4.9, 4.10).

    Attributes
    ----------
    loglik : float
        Σ_l log p(Y^l | λ) over the possible sequences.
    start : ndarray, shape (S,)
        Σ_l γ^l_1(i).
    trans : ndarray, shape (S, S)
        Σ_l Σ_t ξ^l_t(i, j).
    emit : ndarray, shape (S, M)
        Σ_l Σ_t γ^l_t(j) [y^l_t = k].
    impossible : ndarray of int
        Indices (among all sequences) of the sequences with zero likelihood.
    """

    loglik: float
    start: np.ndarray
    trans: np.ndarray
    emit: np.ndarray
    impossible: np.ndarray


def _build_partition(task) -> EStepPartition:
    """``(offset, sequences, M)`` → :class:`EStepPartition` (a task: runs where the partition will live)."""
    offset, seqs, n_symbols = task
    return EStepPartition(offset, pad_sequences(seqs, n_symbols))


def estep_partition(task) -> EStepStatistics:
    """The E-step of one partition: ``(partition, π0, Π, Φ)`` → :class:`EStepStatistics`.

    BLAS threads are left as the process has them (one in this package's workers: local workers
    fork from inside :meth:`BaumWelchHMM.fit`'s one-thread limit, Dask's nanny starts its
    workers with ``OMP_NUM_THREADS=1``); a limit per call would cost more than a small partition's E-step.
    """
    part, pi0, P, B = task
    loglik, start, trans, emit = expected_counts(pi0, P, B, part.batch())
    ok = np.isfinite(loglik)
    return EStepStatistics(float(loglik[ok].sum()), start, trans, emit,
                           np.flatnonzero(~ok) + part.offset)


def sum_statistics(stats: list[EStepStatistics]) -> EStepStatistics:
    """Σ of partition statistics, added in list (partition) order: the same sums whatever computed them."""
    first = stats[0]
    out = EStepStatistics(first.loglik, first.start.copy(), first.trans.copy(), first.emit.copy(),
                          first.impossible)
    for s in stats[1:]:
        out.loglik += s.loglik
        out.start += s.start
        out.trans += s.trans
        out.emit += s.emit
    out.impossible = np.concatenate([s.impossible for s in stats])
    return out


class BaumWelchHMM(BaseEstimator):
    """Discrete HMM learned by Baum–Welch, fully connected then pruned (thesis §4.4).

    Parameters
    ----------
    n_states : int
        S, the number of hidden (navigation) states.
    n_symbols : int, optional
        M, the label alphabet size. Default: S when ``init_emissionprob`` is None, else its
        number of columns (and at least 1 + the largest label).
    tol : float or None
        Convergence threshold on the per-observation log-likelihood gain, nats (see module
        docstring). ``None``: always run ``max_iter`` iterations.
    max_iter : int
        Maximum EM iterations per phase.
    prune_threshold : float or None
        Prune π_ij below it after the fully connected phase and re-estimate (1e-6, thesis).
        ``None``: no pruning, a single phase.
    init_startprob : array_like, shape (S,), optional
        Default uniform.
    init_transmat : array_like, shape (S, S), optional
        Default fully connected uniform, π_ij = 1/S (thesis §4.4).
    init_emissionprob : array_like, shape (S, M), optional
        Default :func:`default_emission_init` (requires M = S).
    partition_size : int or None
        Sequences per E-step partition (module docstring; :data:`DEFAULT_PARTITION_SIZE`; None:
        one partition). Partitions run on the executor :meth:`fit` gets.

    Attributes
    ----------
    startprob_ : ndarray, shape (S,)
    transmat_ : scipy.sparse.csr_array, shape (S, S)
        π_ij = p(next = j | now = i), rows sum to 1 (pruned when ``prune_threshold`` is set).
    emissionprob_ : scipy.sparse.csr_array, shape (S, M)
        φ_j(k) = p(y = k | s = j).
    transmat_full_ : ndarray, shape (S, S)
        The converged fully connected estimate (before pruning).
    loglik_history_ : ndarray
        log p(Y | λ_k) for every parameter set visited: the fully connected phase (λ_0 = the
        start, …), then, when pruning, the pruned phase (starting at the pruned start).
        Within each phase it never decreases (EM).
    loglik_history_full_, loglik_history_pruned_ : ndarray
        The two phases (the second is empty without pruning).
    loglik_full_, loglik_ : float
        Final log-likelihood of the fully connected and of the returned model.
    n_iter_ : int
        Total EM iterations (M-steps) over both phases.
    n_iter_full_, n_iter_pruned_ : int
    converged_ : bool
        Whether the last phase met ``tol`` before ``max_iter``.
    n_pruned_ : int
        Number of transitions removed by pruning.
    branching_factor_ : float
        Mean number of successors per state, nnz(``transmat_``) / S.
    n_observations_, n_sequences_ : int
    n_partitions_ : int
        E-step partitions.
    """

    def __init__(self, n_states: int, n_symbols: int | None = None, tol: float | None = 1e-4,
                 max_iter: int = 100, prune_threshold: float | None = 1e-6,
                 init_startprob=None, init_transmat=None, init_emissionprob=None,
                 partition_size: int | None = DEFAULT_PARTITION_SIZE):
        self.n_states = n_states
        self.n_symbols = n_symbols
        self.tol = tol
        self.max_iter = max_iter
        self.prune_threshold = prune_threshold
        self.init_startprob = init_startprob
        self.init_transmat = init_transmat
        self.init_emissionprob = init_emissionprob
        self.partition_size = partition_size

    # -- set-up -----------------------------------------------------------------------------
    def _initial_parameters(self, n_symbols_data: int):
        pi0, P, B, M = initial_parameters(self.n_states, self.n_symbols, self.init_startprob, self.init_transmat,
                                          self.init_emissionprob, n_symbols_data)
        if self.max_iter < 0:
            raise ValueError(f"max_iter must be ≥ 0, got {self.max_iter}")
        return pi0, P, B, M

    # -- EM ---------------------------------------------------------------------------------
    def _em(self, pi0, P, B, estep, n_obs: int, n_seq: int):
        """Run EM from (π0, Π, Φ); ``estep(π0, Π, Φ)`` → :class:`EStepStatistics` of all sequences.

        Returns the parameters whose log-likelihood is history[-1].
        """
        history = []
        converged = False
        for k in range(int(self.max_iter) + 1):
            st = estep(pi0, P, B)
            if st.impossible.size:
                raise ValueError(f"sequences {st.impossible[:10].tolist()} have zero likelihood under the "
                                 "current model (an observation no state can emit)")
            ll = float(st.loglik)
            history.append(ll)
            if k > 0 and self.tol is not None and ll - history[-2] < self.tol * n_obs:
                converged = True
                break
            if k == self.max_iter:
                break
            # M-step (Rabiner, thesis eqs. 4.9, 4.10).
            pi0 = st.start / n_seq
            P = _normalise_rows(st.trans, P)
            B = _normalise_rows(st.emit, B)
        return pi0, P, B, np.array(history), converged

    def fit(self, sequences, executor: TaskExecutor | None = None):
        """Learn the HMM from label sequences.

        Parameters
        ----------
        sequences : list of 1-D int arrays, or hier_intent.inference.hmm.PaddedSequences
            L observation sequences (matched navigation-state labels), variable lengths ≥ 1.
        executor : TaskExecutor, optional
            Where the E-steps of several partitions run (default: the active
            :func:`hier_intent.parallel.scheduler`, else this process). The result does not depend on it.

        Returns
        -------
        self
        """
        seq = pad_sequences(sequences)
        pi0, P, B, M = self._initial_parameters(seq.n_symbols)
        seq = pad_sequences(seq, M)
        bounds = partition_bounds(seq.n_sequences, self.partition_size)
        # One BLAS thread: the products are (N × S) @ (S × S) with S ≈ 25, where threads only
        # add synchronisation cost (and contend with other processes on a shared machine).
        with threadpool_limits(limits=1, user_api="blas"):
            if len(bounds) == 1:
                part = EStepPartition(0, seq)
                self._fit_phases(pi0, P, B, lambda a, b, c: estep_partition((part, a, b, c)), seq)
            else:
                ex = executor if executor is not None else (active_executor() or LocalExecutor(1))
                rows = [seq.obs[i, :seq.lengths[i]] for i in range(seq.n_sequences)]
                parts = ex.persist(_build_partition, [(a, rows[a:b], M) for a, b in bounds])
                self._fit_phases(pi0, P, B, lambda a, b, c: sum_statistics(
                    ex.map(estep_partition, [(h, a, b, c) for h in parts])), seq)
        self.n_observations_ = seq.n_observations
        self.n_sequences_ = seq.n_sequences
        self.n_partitions_ = len(bounds)
        return self

    def _fit_phases(self, pi0, P, B, estep, seq: PaddedSequences):
        n_obs, n_seq = seq.n_observations, seq.n_sequences
        pi0, P, B, hist_full, conv = self._em(pi0, P, B, estep, n_obs, n_seq)
        self.transmat_full_ = P.copy()
        self.loglik_history_full_ = hist_full
        self.n_iter_full_ = len(hist_full) - 1
        self.loglik_full_ = float(hist_full[-1])
        if self.prune_threshold is not None:
            pruned = prune_transitions(P, float(self.prune_threshold))
            self.n_pruned_ = int(np.count_nonzero(P) - pruned.nnz)
            pi0, P, B, hist_pruned, conv = self._em(pi0, pruned.toarray(), B, estep, n_obs, n_seq)
        else:
            self.n_pruned_ = 0
            hist_pruned = np.zeros(0)
        self.loglik_history_pruned_ = hist_pruned
        self.n_iter_pruned_ = max(len(hist_pruned) - 1, 0)
        self.loglik_history_ = np.concatenate([hist_full, hist_pruned])
        self.n_iter_ = self.n_iter_full_ + self.n_iter_pruned_
        self.loglik_ = float(self.loglik_history_[-1])
        self.converged_ = bool(conv)
        self.startprob_ = pi0
        self.transmat_ = sp.csr_array(P)
        self.transmat_.eliminate_zeros()
        self.emissionprob_ = sp.csr_array(B)
        self.emissionprob_.eliminate_zeros()
        self.branching_factor_ = self.transmat_.nnz / self.transmat_.shape[0]

    # -- use ----------------------------------------------------------------------------------
    def _check_fitted(self):
        if not hasattr(self, "transmat_"):
            raise ValueError("BaumWelchHMM is not fitted; call fit(sequences) first")

    def score(self, sequences) -> float:
        """Total log-likelihood Σ_l log p(Y^l | λ) of sequences under the fitted model."""
        self._check_fitted()
        _, ll = forward(self.startprob_, self.transmat_, self.emissionprob_,
                        pad_sequences(sequences, self.emissionprob_.shape[1]))
        return float(ll.sum())

    def predict_proba(self, sequences) -> np.ndarray:
        """Posterior state probabilities γ_t(i), shape (N, T_max, S) (zero on padded steps)."""
        self._check_fitted()
        fb = forward_backward(self.startprob_, self.transmat_, self.emissionprob_,
                              pad_sequences(sequences, self.emissionprob_.shape[1]))
        return fb.gamma
