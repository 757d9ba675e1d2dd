"""Batched forward–backward (inference/hmm.py) against brute-force enumeration."""

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.inference.hmm import (TimeMajorBatch, expected_counts, forward, forward_backward, forward_filter,
                                       forward_filter_step, log_likelihood, pad_sequences, sample_sequences)

SEED = 20140604


def random_hmm(rng, S, M, sparse_zeros=False):
    pi0 = rng.dirichlet(np.ones(S))
    P = rng.dirichlet(np.ones(S), S)
    B = rng.dirichlet(np.ones(M), S)
    if sparse_zeros:  # structural zeros, as after pruning
        P[rng.random((S, S)) < 0.4] = 0.0
        P[np.arange(S), np.arange(S)] += 0.1
        P /= P.sum(axis=1, keepdims=True)
    return pi0, P, B


def brute_force(pi0, P, B, y):
    """log p(y), γ_t(i) and Σ_t ξ_t(i, j) by enumerating every hidden path."""
    S, T = P.shape[0], len(y)
    total, gamma, xi = 0.0, np.zeros((T, S)), np.zeros((S, S))
    for path in itertools.product(range(S), repeat=T):
        p = pi0[path[0]] * B[path[0], y[0]]
        for t in range(1, T):
            p *= P[path[t - 1], path[t]] * B[path[t], y[t]]
        total += p
        for t in range(T):
            gamma[t, path[t]] += p
        for t in range(T - 1):
            xi[path[t], path[t + 1]] += p
    return np.log(total), gamma / total, xi / total


@pytest.mark.parametrize("S,M,sparse_zeros", [(2, 3, False), (3, 4, False), (3, 3, True)])
def test_forward_backward_equals_enumeration(S, M, sparse_zeros):
    rng = np.random.default_rng(SEED + S + M)
    pi0, P, B = random_hmm(rng, S, M, sparse_zeros)
    seqs = [rng.integers(0, M, size=L) for L in (1, 5, 2, 4, 3, 5)]
    r = forward_backward(pi0, sp.csr_array(P) if sparse_zeros else P, B, seqs)
    xi_total = np.zeros((S, S))
    for n, y in enumerate(seqs):
        ll, g, xi = brute_force(pi0, P, B, y)
        assert r.log_likelihood[n] == pytest.approx(ll, rel=1e-12)
        np.testing.assert_allclose(r.gamma[n, :len(y)], g, atol=1e-12)
        assert np.all(r.gamma[n, len(y):] == 0.0)  # padded steps
        xi_total += xi
    np.testing.assert_allclose(r.xi_sum, xi_total, atol=1e-12)
    # Forward-only gives the same likelihood; α̂ at the last step is the last γ.
    alpha, ll = forward(pi0, P, B, seqs)
    np.testing.assert_allclose(ll, r.log_likelihood, rtol=1e-13)
    for n, y in enumerate(seqs):
        np.testing.assert_allclose(alpha[n, len(y) - 1], r.gamma[n, len(y) - 1], atol=1e-13)
    np.testing.assert_allclose(log_likelihood(pi0, P, B, seqs), ll, rtol=1e-13)


def test_filtered_posterior_equals_enumeration():
    rng = np.random.default_rng(SEED)
    pi0, P, B = random_hmm(rng, 3, 3)
    y = rng.integers(0, 3, size=4)
    alpha, _ = forward(pi0, P, B, [y])
    for t in range(len(y)):  # α̂_t = p(s_t | y_1..t) = last γ of the truncated sequence
        _, g, _ = brute_force(pi0, P, B, y[:t + 1])
        np.testing.assert_allclose(alpha[0, t], g[-1], atol=1e-13)


def test_long_sequences_do_not_underflow():
    rng = np.random.default_rng(SEED)
    pi0, P, B = random_hmm(rng, 4, 6)
    seqs, _ = sample_sequences(pi0, P, B, [5000, 3, 2000], rng)
    r = forward_backward(pi0, P, B, seqs)
    assert np.all(np.isfinite(r.log_likelihood))
    assert r.log_likelihood[0] < -5000  # p(Y) ~ e^-9000: far below float range, no underflow
    mask = pad_sequences(seqs).mask
    np.testing.assert_allclose(r.gamma.sum(axis=2)[mask], 1.0, atol=1e-12)


def test_batched_equals_one_at_a_time_and_order_is_kept():
    rng = np.random.default_rng(SEED + 1)
    pi0, P, B = random_hmm(rng, 5, 5)
    seqs, _ = sample_sequences(pi0, P, B, rng.integers(1, 12, size=40), rng)
    r = forward_backward(pi0, P, B, seqs)
    for n in (0, 7, 39):
        one = forward_backward(pi0, P, B, [seqs[n]])
        assert r.log_likelihood[n] == pytest.approx(one.log_likelihood[0], rel=1e-13)
        np.testing.assert_allclose(r.gamma[n, :len(seqs[n])], one.gamma[0], atol=1e-13)


def test_expected_counts_match_result_and_batch_is_reusable():
    rng = np.random.default_rng(SEED + 2)
    pi0, P, B = random_hmm(rng, 4, 5)
    seqs, _ = sample_sequences(pi0, P, B, rng.integers(1, 9, size=30), rng)
    r = forward_backward(pi0, P, B, seqs)
    batch = TimeMajorBatch(pad_sequences(seqs, 5))
    for _ in range(2):  # the work arrays are reused between calls
        ll, start, trans, emit = expected_counts(pi0, P, B, batch)
        np.testing.assert_allclose(ll, r.log_likelihood, rtol=1e-13)
        np.testing.assert_allclose(start, r.gamma[:, 0].sum(axis=0), atol=1e-12)
        np.testing.assert_allclose(trans, r.xi_sum, atol=1e-12)
        ref = np.zeros((4, 5))
        for n, y in enumerate(seqs):
            for t, k in enumerate(y):
                ref[:, k] += r.gamma[n, t]
        np.testing.assert_allclose(emit, ref, atol=1e-12)


def test_impossible_observation_gives_minus_inf_not_nan():
    pi0 = np.array([1.0, 0.0])
    P = np.array([[1.0, 0.0], [0.0, 1.0]])  # state 0 forever
    B = np.array([[1.0, 0.0], [0.0, 1.0]])  # state 0 only emits label 0
    r = forward_backward(pi0, P, B, [np.array([0, 0]), np.array([0, 1, 0]), np.array([1])])
    assert r.log_likelihood[0] == pytest.approx(0.0)
    assert r.log_likelihood[1] == -np.inf and r.log_likelihood[2] == -np.inf
    assert np.all(r.gamma[1] == 0.0) and np.all(np.isfinite(r.xi_sum))
    np.testing.assert_allclose(r.xi_sum, [[1.0, 0.0], [0.0, 0.0]])


def test_filter_step_eq_5_5_with_asymmetric_matrix():
    # P[i, j] = p(next = j | now = i): from state 0 the chain moves to 1; from 1 it stays.
    P = np.array([[0.1, 0.9], [0.0, 1.0]])
    prior = np.array([1.0, 0.0])  # p(s(-1) = 0) = 1
    lik = np.array([0.5, 0.5])
    post, log_norm = forward_filter_step(prior, P, lik)
    np.testing.assert_allclose(post, [0.1, 0.9])  # a row of P, not a column
    assert log_norm == pytest.approx(np.log(0.5))
    # Sparse transitions, batch of two aircraft, and an observation that does not fit.
    post2, ln2 = forward_filter_step(np.array([[1.0, 0.0], [0.0, 1.0]]), sp.csr_array(P),
                                     np.array([[0.5, 0.5], [1.0, 0.0]]))
    np.testing.assert_allclose(post2[0], [0.1, 0.9])
    assert np.all(post2[1] == 0.0) and ln2[1] == -np.inf  # state 1 cannot emit that label
    # Starting a chain: no transition, only φ ⊙ π0.
    p0, _ = forward_filter_step(np.array([0.5, 0.5]), None, np.array([0.2, 0.6]))
    np.testing.assert_allclose(p0, [0.25, 0.75])


def test_filter_steps_reproduce_batched_forward():
    rng = np.random.default_rng(SEED + 3)
    pi0, P, B = random_hmm(rng, 4, 4)
    y = rng.integers(0, 4, size=6)
    alpha, ll = forward(pi0, P, B, [y])
    b, total = forward_filter_step(pi0, None, B[:, y[0]])
    for t in range(1, len(y)):
        b, ln = forward_filter_step(b, P, B[:, y[t]])
        total += ln
        np.testing.assert_allclose(b, alpha[0, t], atol=1e-13)
    assert total == pytest.approx(ll[0], rel=1e-13)


def brute_force_filter(pi0, P, log_lik):
    """p(z_t | y_1..t) and log p(y_t | y_1..t−1) of one sequence (T, K) by enumerating every path."""
    T, K = log_lik.shape
    filt, log_ev, prev = np.zeros((T, K)), np.zeros(T), 0.0
    with np.errstate(divide="ignore"):
        lpi, lP = np.log(pi0), np.log(P)
    for t in range(T):
        acc = np.full(K, -np.inf)
        for path in itertools.product(range(K), repeat=t + 1):
            lp = lpi[path[0]] + log_lik[0, path[0]] + sum(lP[path[i - 1], path[i]] + log_lik[i, path[i]]
                                                         for i in range(1, t + 1))
            acc[path[-1]] = np.logaddexp(acc[path[-1]], lp)
        z = np.logaddexp.reduce(acc)
        filt[t], log_ev[t], prev = np.exp(acc - z), z - prev, z
    return filt, log_ev


@pytest.mark.parametrize("K,sparse_zeros", [(2, False), (3, True), (4, False)])
def test_forward_filter_kernel_on_ragged_lengths_equals_per_sequence_brute_force(K, sparse_zeros):
    rng = np.random.default_rng(SEED + 10 + K)
    pi0, P, _ = random_hmm(rng, K, 2, sparse_zeros)
    lengths = np.array([3, 0, 5, 1, 5, 2])  # ragged, one empty, ties, unsorted
    N, T = len(lengths), 6  # T beyond the longest sequence
    ll = rng.normal(-400.0, 60.0, (N, T, K))  # far below exp underflow: the kernel must shift
    ll[2, 1, 0] = -np.inf  # a structural zero
    ll[0, 4:] = np.nan  # padding is never read
    filt, log_ev = forward_filter(pi0, sp.csr_array(P) if sparse_zeros else P, ll, lengths)
    assert filt.shape == (N, T, K) and log_ev.shape == (N, T)
    for n, L in enumerate(lengths):
        assert np.all(filt[n, L:] == 0.0) and np.all(log_ev[n, L:] == 0.0)
        if L:
            f, e = brute_force_filter(pi0, P, ll[n, :L])
            np.testing.assert_allclose(filt[n, :L], f, rtol=0, atol=1e-12)
            np.testing.assert_allclose(log_ev[n, :L], e, rtol=1e-12, atol=1e-9)
    # the discrete-symbol forward pass is an adapter of the same kernel
    _, _, B = random_hmm(rng, K, 3)
    seqs = [rng.integers(0, 3, size=L) for L in (4, 1, 3)]
    alpha, tot = forward(pi0, P, B, seqs)
    lb = np.zeros((3, 4, K))
    for n, y in enumerate(seqs):
        lb[n, :len(y)] = np.log(B[:, y].T)
    f2, e2 = forward_filter(pi0, P, lb, [len(y) for y in seqs])
    np.testing.assert_allclose(f2, alpha, atol=1e-13)
    np.testing.assert_allclose(e2.sum(axis=1), tot, rtol=1e-12)


def test_forward_filter_kernel_reports_impossible_steps_and_bad_input():
    P = np.array([[1.0, 0.0], [0.0, 1.0]])
    ll = np.array([[[0.0, -np.inf], [-np.inf, 0.0], [0.0, 0.0]]])  # state 0 forever, then a state-1 event
    filt, log_ev = forward_filter(np.array([1.0, 0.0]), P, ll)
    assert log_ev[0, 0] == 0.0 and log_ev[0, 1] == -np.inf and log_ev[0, 2] == -np.inf
    assert np.all(filt[0, 1:] == 0.0) and not np.isnan(filt).any()
    with pytest.raises(ValueError, match="NaN"):
        forward_filter(np.full(2, 0.5), P, np.full((1, 2, 2), np.nan))
    with pytest.raises(ValueError, match="lengths"):
        forward_filter(np.full(2, 0.5), P, np.zeros((1, 2, 2)), [3])
    with pytest.raises(ValueError, match="match"):
        forward_filter(np.full(3, 1 / 3), P, np.zeros((1, 2, 2)))


def test_bad_input_raises():
    pi0, P, B = np.full(2, 0.5), np.full((2, 2), 0.5), np.full((2, 2), 0.5)
    with pytest.raises(ValueError, match="empty"):
        forward(pi0, P, B, [np.array([0]), np.array([], dtype=int)])
    with pytest.raises(ValueError, match="outside"):
        forward(pi0, P, B, pad_sequences([np.array([0, 3])], n_symbols=2))
    with pytest.raises(ValueError, match="symbols"):
        forward(pi0, P, B, [np.array([0, 3])])
    with pytest.raises(ValueError, match="non-integer"):
        forward(pi0, P, B, [np.array([0.5])])
    with pytest.raises(ValueError, match="no sequences"):
        forward(pi0, P, B, [])
    with pytest.raises(ValueError, match="shapes"):
        forward(pi0, np.eye(3), B, [np.array([0])])
    with pytest.raises(ValueError, match="non-negative"):
        forward(pi0, np.array([[1.5, -0.5], [0.5, 0.5]]), B, [np.array([0])])


def test_sampler_frequencies():
    rng = np.random.default_rng(SEED + 4)
    P = np.array([[0.8, 0.2], [0.3, 0.7]])
    B = np.array([[0.9, 0.1], [0.2, 0.8]])
    ys, ss = sample_sequences(np.array([1.0, 0.0]), P, B, np.full(2000, 20), rng)
    s = np.stack(ss)
    assert np.all(s[:, 0] == 0)
    frm, to = s[:, :-1].ravel(), s[:, 1:].ravel()
    est = np.array([[np.mean(to[frm == i] == j) for j in range(2)] for i in range(2)])
    np.testing.assert_allclose(est, P, atol=0.01)
