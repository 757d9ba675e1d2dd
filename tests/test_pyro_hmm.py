"""Pyro fitting of the navigation HMM (learning/pyro_hmm.py): exact model, MAP = EM, VI."""

import numpy as np
import pytest
import torch
import pyro
import pyro.distributions as dist
from pyro import poutine

from inference.hmm import log_likelihood, pad_sequences, sample_sequences
from learning.baum_welch import BaumWelchHMM, default_emission_init
from learning.pyro_hmm import PyroMAPHMM, PyroVIHMM, _batch, hmm_model

SEED = 7
S = 3
P_TRUE = np.array([[0.7, 0.3, 0.0], [0.0, 0.6, 0.4], [0.5, 0.0, 0.5]])
B_TRUE = default_emission_init(S, 0.85)


def data(n, seed=SEED, lo=3, hi=10):
    rng = np.random.default_rng(seed)
    seqs, _ = sample_sequences(np.full(S, 1 / S), P_TRUE, B_TRUE, rng.integers(lo, hi, size=n), rng)
    return seqs


@pytest.fixture(scope="module")
def em_fit():
    seqs = data(200)
    return seqs, BaumWelchHMM(S, tol=1e-9, max_iter=5000, prune_threshold=None).fit(seqs)


def test_model_log_joint_is_exact_likelihood_plus_prior():
    rng = np.random.default_rng(SEED)
    seqs = data(40) + [np.array([2])]  # a length-1 sequence: only the y_1 factor
    pi0, P, B = rng.dirichlet(np.ones(S)), rng.dirichlet(np.ones(S), S), rng.dirichlet(np.ones(S), S)
    seq = pad_sequences(seqs, S)
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)
    conc = (t(np.full(S, 2.0)), t(np.full((S, S), 1.5)), t(np.full((S, S), 1.0)))
    masks = tuple(torch.ones(a.shape, dtype=torch.bool) for a in conc)
    cond = poutine.condition(hmm_model, data={"startprob": t(pi0), "transmat": t(P), "emissionprob": t(B)})
    tr = poutine.trace(cond).get_trace(_batch(seq), *conc, *masks)
    prior = (dist.Dirichlet(conc[0]).log_prob(t(pi0)) + dist.Dirichlet(conc[1]).log_prob(t(P)).sum()
             + dist.Dirichlet(conc[2]).log_prob(t(B)).sum())
    exact = log_likelihood(pi0, P, B, seqs).sum()
    assert float(tr.log_prob_sum()) == pytest.approx(exact + float(prior), rel=1e-12)


def test_map_reaches_the_em_log_likelihood(em_fit):
    seqs, bw = em_fit
    m = PyroMAPHMM(S, n_steps=150).fit(seqs)  # L-BFGS
    rel = abs(m.loglik_ - bw.loglik_) / abs(bw.loglik_)
    assert rel < 1e-3, rel  # issue 4 asks for 0.5%
    assert m.loglik_ <= bw.loglik_ + 1e-6 * abs(bw.loglik_)  # EM's fixed point is the maximum
    np.testing.assert_allclose(m.transmat_.toarray(), bw.transmat_.toarray(), atol=0.05)
    np.testing.assert_allclose(m.transmat_.toarray().sum(axis=1), 1.0)
    assert m.loss_history_[-1] < m.loss_history_[0]
    a = PyroMAPHMM(S, optimizer="adam", n_steps=300, lr=0.05).fit(seqs)  # the SVI path
    assert abs(a.loglik_ - bw.loglik_) / abs(bw.loglik_) < 5e-3


def test_map_keeps_structural_zeros_and_prunes():
    seqs = data(100)
    init_P = np.full((S, S), 1 / S)
    init_P[0] = [0.5, 0.5, 0.0]  # 0 → 2 forbidden from the start
    m = PyroMAPHMM(S, n_steps=60, init_transmat=init_P, prune_threshold=1e-3).fit(seqs)
    P = m.transmat_.toarray()
    assert P[0, 2] == 0.0
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    assert np.all((P == 0) >= (m.transmat_full_ < 1e-3))  # pruned entries are gone
    assert m.n_pruned_ == int(np.count_nonzero(m.transmat_full_) - m.transmat_.nnz)
    assert 2 <= len(m.loss_history_) <= 120  # L-BFGS may stop before 60 evaluations a phase


def test_map_is_deterministic_and_leaves_the_param_store_alone():
    seqs = data(30)
    pyro.clear_param_store()
    pyro.param("user_param", torch.tensor(3.0))
    a = PyroMAPHMM(S, n_steps=20).fit(seqs)
    b = PyroMAPHMM(S, n_steps=20).fit(seqs)
    np.testing.assert_array_equal(a.transmat_.toarray(), b.transmat_.toarray())
    assert list(pyro.get_param_store().keys()) == ["user_param"]
    pyro.clear_param_store()


def test_vi_posterior_mean_near_mle_and_sd_shrinks(em_fit):
    seqs, bw = em_fit
    big = data(2000, seed=SEED + 1)
    bw_big = BaumWelchHMM(S, tol=1e-8, max_iter=2000, prune_threshold=None).fit(big)
    kw = dict(n_steps=100, num_particles=1)
    small = PyroVIHMM(S, seed=1, init_startprob=bw.startprob_, init_transmat=bw.transmat_full_,
                      init_emissionprob=bw.emissionprob_, **kw).fit(seqs)
    large = PyroVIHMM(S, seed=1, init_startprob=bw_big.startprob_, init_transmat=bw_big.transmat_full_,
                      init_emissionprob=bw_big.emissionprob_, **kw).fit(big)
    # Plenty of data: the posterior mean is close to the maximum-likelihood (EM) estimate.
    np.testing.assert_allclose(large.transmat_mean_, bw_big.transmat_full_, atol=0.02)
    np.testing.assert_allclose(large.emissionprob_mean_, bw_big.emissionprob_.toarray(), atol=0.02)
    np.testing.assert_allclose(small.transmat_mean_, bw.transmat_full_, atol=0.08)
    # 10× the data: posterior s.d. shrinks by ~√10.
    ratio = small.transmat_sd_.mean() / large.transmat_sd_.mean()
    assert 2.0 < ratio < 5.0, ratio
    # 90% intervals bracket the mean and the maximum-likelihood estimate.
    lo, hi = large.transmat_interval_
    assert np.all(lo <= large.transmat_mean_) and np.all(large.transmat_mean_ <= hi)
    mle = bw_big.transmat_full_
    assert np.all((lo - 1e-3 <= mle) & (mle <= hi + 1e-3))
    assert np.all(hi - lo < 0.06)  # 2,000 sequences pin every transition down
    np.testing.assert_allclose(large.transmat_mean_.sum(axis=1), 1.0)
    assert np.isfinite(large.loglik_) and large.elbo_history_.shape == (100,)


def test_vi_seed_is_explicit_and_reproducible():
    seqs = data(30)
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = PyroVIHMM(S, seed=5, n_steps=10).fit(seqs)
    assert torch.equal(torch.get_rng_state(), before)  # caller's torch RNG untouched
    b = PyroVIHMM(S, seed=5, n_steps=10).fit(seqs)
    np.testing.assert_array_equal(a.transmat_concentration_, b.transmat_concentration_)
    c = PyroVIHMM(S, seed=np.random.default_rng(0), n_steps=10).fit(seqs)
    assert np.all(c.transmat_concentration_ > 0)
    with pytest.raises(ValueError, match="seed"):
        PyroVIHMM(S, seed=None, n_steps=10).fit(seqs)


def test_bad_input():
    seqs = data(10)
    with pytest.raises(ValueError, match="optimizer"):
        PyroMAPHMM(S, optimizer="sgd").fit(seqs)
    with pytest.raises(ValueError, match="dtype"):
        PyroMAPHMM(S, dtype="float16").fit(seqs)
    with pytest.raises(ValueError, match="outside"):
        PyroMAPHMM(2).fit(seqs)
    with pytest.raises(ValueError, match="rows summing to 1"):
        PyroMAPHMM(S, init_transmat=np.ones((S, S))).fit(seqs)
    with pytest.raises(ValueError, match="prior"):
        PyroVIHMM(S, seed=0, prior_transition=0.0).fit(seqs)


@pytest.mark.slow
def test_map_matches_em_on_a_25_state_model():
    rng = np.random.default_rng(SEED)
    n = 25
    P = np.zeros((n, n))
    for i in range(n):
        P[i, rng.choice(n, 5, replace=False)] = rng.dirichlet(np.ones(5))
    seqs, _ = sample_sequences(rng.dirichlet(np.ones(n)), P, default_emission_init(n, 0.9),
                               rng.integers(8, 16, size=1000), rng)
    bw = BaumWelchHMM(n, tol=1e-5, max_iter=300, prune_threshold=None).fit(seqs)
    m = PyroMAPHMM(n, n_steps=150).fit(seqs)
    assert abs(m.loglik_ - bw.loglik_) / abs(bw.loglik_) < 5e-3
