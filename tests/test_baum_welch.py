"""Baum–Welch with pruning (learning/baum_welch.py): monotonicity, pruning, hmmlearn oracle."""

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.inference.hmm import sample_sequences
from hier_intent.learning.baum_welch import BaumWelchHMM, default_emission_init, prune_transitions

SEED = 4242


def sparse_model(rng, S, branching=3, diag=0.85):
    P = np.zeros((S, S))
    for i in range(S):
        nb = rng.choice(S, size=branching, replace=False)
        P[i, nb] = rng.dirichlet(np.full(branching, 2.0))
    B = default_emission_init(S, diag)
    return rng.dirichlet(np.ones(S)), P, B


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(SEED)
    pi0, P, B = sparse_model(rng, 6)
    seqs, _ = sample_sequences(pi0, P, B, rng.integers(4, 12, size=400), rng)
    return pi0, P, B, seqs


def test_loglik_never_decreases_within_each_phase(data):
    *_, seqs = data
    m = BaumWelchHMM(6, tol=1e-7, max_iter=300).fit(seqs)
    for h in (m.loglik_history_full_, m.loglik_history_pruned_):
        assert len(h) >= 2
        assert np.all(np.diff(h) >= -1e-9 * np.abs(h[:-1])), np.diff(h).min()
    assert m.loglik_history_full_[-1] > m.loglik_history_full_[0] + 100.0  # it learned something
    np.testing.assert_array_equal(m.loglik_history_,
                                  np.concatenate([m.loglik_history_full_, m.loglik_history_pruned_]))
    assert m.n_iter_ == m.n_iter_full_ + m.n_iter_pruned_
    assert m.loglik_ == pytest.approx(m.score(seqs), rel=1e-12)  # history[-1] is the returned model


def test_pruning_removes_exactly_the_small_transitions(data):
    *_, seqs = data
    m = BaumWelchHMM(6, tol=1e-7, max_iter=300, prune_threshold=1e-6).fit(seqs)
    full = m.transmat_full_
    small = full < 1e-6
    assert small.sum() > 0  # the true model is sparse: EM drives absent transitions to ~0
    assert isinstance(m.transmat_, sp.csr_array) and isinstance(m.emissionprob_, sp.csr_array)
    P = m.transmat_.toarray()
    np.testing.assert_array_equal(P == 0.0, small)  # structure: exactly the pruned entries
    assert m.n_pruned_ == int(small.sum())
    assert m.transmat_.nnz == int((~small).sum())
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(m.emissionprob_.toarray().sum(axis=1), 1.0, atol=1e-12)
    assert m.startprob_.sum() == pytest.approx(1.0)
    assert m.branching_factor_ == pytest.approx(m.transmat_.nnz / 6)
    # Pruning the converged model costs < 1e-3 nats; re-estimation then recovers it.
    assert m.loglik_history_pruned_[0] > m.loglik_full_ - 1e-3
    assert m.loglik_ >= m.loglik_history_pruned_[0]


def test_prune_transitions_function():
    P = np.array([[0.5, 0.5 - 2e-7, 2e-7], [1e-6, 0.999999, 0.0], [0.2, 0.3, 0.5]])
    Q = prune_transitions(P, 1e-6)
    d = Q.toarray()
    np.testing.assert_array_equal(d == 0, P < 1e-6)  # 1e-6 itself is kept (strictly below goes)
    np.testing.assert_allclose(d.sum(axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(d[0, :2], P[0, :2] / P[0, :2].sum())
    assert Q.nnz == 7
    with pytest.raises(ValueError, match="removes every transition"):
        prune_transitions(np.full((3, 3), 1 / 3), 0.5)


def test_recovers_the_generating_sparse_model():
    rng = np.random.default_rng(SEED + 1)
    S = 5
    P = np.zeros((S, S))  # every state is entered and left: successors i, i+1, i+3 (mod S)
    for i in range(S):
        P[i, [i, (i + 1) % S, (i + 3) % S]] = rng.dirichlet(np.full(3, 3.0))
    pi0, B = np.full(S, 1 / S), default_emission_init(S, 0.9)
    seqs, _ = sample_sequences(pi0, P, B, rng.integers(10, 30, size=1500), rng)
    m = BaumWelchHMM(5, tol=1e-8, max_iter=500, init_emissionprob=default_emission_init(5, 0.8)).fit(seqs)
    np.testing.assert_allclose(m.transmat_.toarray(), P, atol=0.04)
    np.testing.assert_allclose(m.emissionprob_.toarray(), B, atol=0.03)
    # With 10% label noise EM keeps absent transitions small but above 1e-6 (not pruned).
    assert np.all(m.transmat_.toarray()[P == 0] < 0.04)
    assert m.loglik_ >= m.score(seqs) - 1e-6 and m.converged_


def test_history_equals_hmmlearn_to_1e_9():
    hmm = pytest.importorskip("hmmlearn.hmm")
    rng = np.random.default_rng(SEED + 2)
    S = 8
    pi0, P, B = sparse_model(rng, S, branching=3, diag=0.8)
    lengths = rng.integers(8, 16, size=300)
    seqs, _ = sample_sequences(pi0, P, B, lengths, rng)
    ours = BaumWelchHMM(S, tol=None, max_iter=25, prune_threshold=None).fit(seqs)
    ref = hmm.CategoricalHMM(S, n_iter=25, tol=-np.inf, init_params="", params="ste",
                             implementation="scaling")
    ref.startprob_ = np.full(S, 1 / S)
    ref.transmat_ = np.full((S, S), 1 / S)
    ref.emissionprob_ = default_emission_init(S)
    ref.fit(np.concatenate(seqs)[:, None], lengths)
    hist = np.array(ref.monitor_.history)
    assert len(hist) == 25 and len(ours.loglik_history_) == 26
    np.testing.assert_allclose(ours.loglik_history_[:25], hist, rtol=1e-9, atol=0)
    # hmmlearn's final parameters are after 25 M-steps, as ours.
    np.testing.assert_allclose(ours.transmat_.toarray(), ref.transmat_, atol=1e-10)
    np.testing.assert_allclose(ours.emissionprob_.toarray(), ref.emissionprob_, atol=1e-10)
    np.testing.assert_allclose(ours.startprob_, ref.startprob_, atol=1e-10)


def test_em_fixed_point_agrees_with_hmmlearn():
    hmm = pytest.importorskip("hmmlearn.hmm")
    rng = np.random.default_rng(SEED + 3)
    S = 3
    pi0, P, B = sparse_model(rng, S, branching=2, diag=0.85)
    lengths = rng.integers(5, 15, size=200)
    seqs, _ = sample_sequences(pi0, P, B, lengths, rng)
    start = dict(init_startprob=rng.dirichlet(np.ones(S) * 5), init_transmat=rng.dirichlet(np.ones(S) * 5, S),
                 init_emissionprob=0.5 * default_emission_init(S, 0.7) + 0.5 * rng.dirichlet(np.ones(S) * 5, S))
    n_obs = int(lengths.sum())
    ours = BaumWelchHMM(S, tol=1e-10, max_iter=5000, prune_threshold=None, **start).fit(seqs)
    ref = hmm.CategoricalHMM(S, n_iter=5000, tol=1e-10 * n_obs, init_params="", params="ste",
                             implementation="scaling")
    ref.startprob_, ref.transmat_ = start["init_startprob"], start["init_transmat"]
    ref.emissionprob_ = start["init_emissionprob"]
    ref.fit(np.concatenate(seqs)[:, None], lengths)
    assert ours.converged_ and ref.monitor_.converged
    assert ours.loglik_ == pytest.approx(ref.score(np.concatenate(seqs)[:, None], lengths), rel=1e-7)
    np.testing.assert_allclose(ours.transmat_.toarray(), ref.transmat_, atol=2e-3)
    np.testing.assert_allclose(ours.emissionprob_.toarray(), ref.emissionprob_, atol=2e-3)


def test_tol_stops_early_and_estimator_api(data):
    *_, seqs = data
    m = BaumWelchHMM(6, tol=1e-3, max_iter=1000, prune_threshold=None)
    assert m.fit(seqs) is m
    assert m.converged_ and m.n_iter_ < 1000
    gain = np.diff(m.loglik_history_)
    assert gain[-1] < 1e-3 * m.n_observations_ <= gain[:-1].min()
    params = m.get_params()
    assert params["n_states"] == 6 and params["prune_threshold"] is None
    assert not hasattr(BaumWelchHMM(6), "transmat_")
    g = m.predict_proba(seqs[:3])
    np.testing.assert_allclose(g[0, :len(seqs[0])].sum(axis=1), 1.0)
    with pytest.raises(ValueError, match="not fitted"):
        BaumWelchHMM(6).score(seqs)


def test_zero_count_row_keeps_previous_row():
    # State 2 is never visited (start and transitions into it are 0): its row stays as given.
    init_P = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.2, 0.3, 0.5]])
    seqs = [np.array([0, 1, 0, 1]), np.array([1, 1, 0])]
    m = BaumWelchHMM(3, tol=None, max_iter=5, prune_threshold=None, init_transmat=init_P,
                     init_startprob=[0.5, 0.5, 0.0]).fit(seqs)
    np.testing.assert_allclose(m.transmat_.toarray()[2], init_P[2])
    np.testing.assert_allclose(m.transmat_.toarray().sum(axis=1), 1.0)


def test_bad_input_raises(data):
    *_, seqs = data
    with pytest.raises(ValueError, match="init_emissionprob is required"):
        BaumWelchHMM(3, n_symbols=4).fit(seqs)
    with pytest.raises(ValueError, match="outside"):
        BaumWelchHMM(3).fit(seqs)  # labels 0..5, 3 symbols
    with pytest.raises(ValueError, match="rows must sum to 1"):
        BaumWelchHMM(6, init_transmat=np.ones((6, 6))).fit(seqs)
    with pytest.raises(ValueError, match="shape"):
        BaumWelchHMM(6, n_symbols=7, init_emissionprob=np.full((6, 5), 0.2)).fit(seqs)
    with pytest.raises(ValueError, match="zero likelihood"):
        BaumWelchHMM(2, init_emissionprob=np.eye(2), init_transmat=np.eye(2),
                     init_startprob=[1.0, 0.0]).fit([np.array([0, 1])])
