"""Pyro fitting of the navigation HMM (learning/pyro_hmm.py): exact model, MAP = EM, VI."""

import numpy as np
import pytest
import torch
import pyro
import pyro.distributions as dist
from pyro import poutine

from hier_intent.inference.hmm import log_likelihood, pad_sequences, sample_sequences
from hier_intent.learning.baum_welch import BaumWelchHMM, default_emission_init
from hier_intent.inference.hmm import TimeMajorBatch, expected_counts
from hier_intent.learning.pyro_hmm import (MaskedDirichlet, PyroMAPHMM, PyroVIHMM, _batch, forward_log_likelihood,
                               hmm_model)

SEED = 7
S = 3
P_TRUE = np.array([[0.7, 0.3, 0.0], [0.0, 0.6, 0.4], [0.5, 0.0, 0.5]])
B_TRUE = default_emission_init(S, 0.85)


# Structurally sparse model for the pruned phase: zeros in Π and a block-diagonal Φ (as the
# navigation learner's observation start), so that some start states cannot produce the rest of
# a sequence — the case where DiscreteHMM's gradients were NaN.
S4 = 4
P_SPARSE = np.array([[0.6, 0.4, 0.0, 0.0], [0.0, 0.5, 0.3, 0.2], [0.3, 0.0, 0.7, 0.0],
                     [0.0, 0.0, 0.45, 0.55]])
B_SPARSE = np.array([[0.9, 0.1, 0.0, 0.0], [0.2, 0.8, 0.0, 0.0], [0.0, 0.0, 0.85, 0.15],
                     [0.0, 0.0, 0.1, 0.9]])
PI_SPARSE = np.array([0.4, 0.3, 0.3, 0.0])
B_STRICT = np.vstack([[1.0, 0.0, 0.0, 0.0], B_SPARSE[1:]])  # label 1 only from state 1
IMPOSSIBLE = np.array([2, 1])  # needs 2→1 or 3→1 under B_STRICT: structural zeros
# Rel. log-likelihood tolerance of Pyro MAP vs converged EM on the same structure (both reach the
# same maximum; the residual is EM's and L-BFGS's stopping, measured 1.6e-10).
REL_TOL = 1e-6


def data(n, seed=SEED, lo=3, hi=10):
    rng = np.random.default_rng(seed)
    seqs, _ = sample_sequences(np.full(S, 1 / S), P_TRUE, B_TRUE, rng.integers(lo, hi, size=n), rng)
    return seqs


def sparse_data(n, seed=SEED, lo=3, hi=12):
    rng = np.random.default_rng(seed)
    seqs, _ = sample_sequences(PI_SPARSE, P_SPARSE, B_SPARSE, rng.integers(lo, hi, size=n), rng)
    return seqs


def sparse_start():
    """Uniform over the true structure (the pruned phase's structure), Φ start 0.8 on the blocks."""
    P0 = (P_SPARSE > 0) / (P_SPARSE > 0).sum(axis=1, keepdims=True)
    B0 = np.where(B_SPARSE > 0, 0.2, 0.0) + 0.6 * np.eye(S4)
    return PI_SPARSE > 0, P0, B0 / B0.sum(axis=1, keepdims=True)


@pytest.fixture(scope="module")
def sparse_em():
    seqs = sparse_data(400)
    m0, P0, B0 = sparse_start()
    bw = BaumWelchHMM(S4, tol=1e-10, max_iter=5000, prune_threshold=None, init_startprob=m0 / m0.sum(),
                      init_transmat=P0, init_emissionprob=B0).fit(seqs)
    return seqs, bw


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


def test_forward_log_likelihood_exact_with_structural_zeros():
    seqs = sparse_data(60) + [np.array([1])]
    seq = pad_sequences(seqs, S4)
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)
    got = forward_log_likelihood(t(PI_SPARSE), t(P_SPARSE), t(B_SPARSE), *_batch(seq)).numpy()
    np.testing.assert_allclose(got, log_likelihood(PI_SPARSE, P_SPARSE, B_SPARSE, seqs), rtol=1e-12)
    # a sequence the structure cannot produce
    bad = forward_log_likelihood(t(PI_SPARSE), t(P_SPARSE), t(B_STRICT),
                                 *_batch(pad_sequences([IMPOSSIBLE], S4))).numpy()
    assert bad[0] == -np.inf


def test_gradients_finite_and_exact_where_discrete_hmm_gave_nan():
    """∂ log p(Y)/∂π_ij = E[n_ij | Y] / π_ij on the allowed entries; the old DiscreteHMM gave NaN."""
    seqs = sparse_data(80)
    seq = pad_sequences(seqs, S4)
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)
    P = t(P_SPARSE).requires_grad_(True)
    B = t(B_SPARSE).requires_grad_(True)
    forward_log_likelihood(t(PI_SPARSE), P, B, *_batch(seq)).sum().backward()
    assert torch.isfinite(P.grad).all() and torch.isfinite(B.grad).all()
    _, _, n_trans, n_emit = expected_counts(PI_SPARSE, P_SPARSE, B_SPARSE, TimeMajorBatch(seq))
    allowed = P_SPARSE > 0
    np.testing.assert_allclose(P.grad.numpy()[allowed], (n_trans / np.where(allowed, P_SPARSE, 1))[allowed],
                               rtol=1e-9)
    ok = B_SPARSE > 0
    np.testing.assert_allclose(B.grad.numpy()[ok], (n_emit / np.where(ok, B_SPARSE, 1))[ok], rtol=1e-9)
    # the cause of the session-2 defect: DiscreteHMM with log 0 = −inf, NaN gradients
    P2 = t(P_SPARSE).requires_grad_(True)
    logB = torch.log(t(B_SPARSE))
    y = torch.as_tensor(seq.obs[seq.lengths == 5, :5])
    first = torch.log(t(PI_SPARSE)) + logB.T[y[:, 0]]
    lp = dist.DiscreteHMM(first, torch.log(P2), dist.Categorical(logits=logB)).log_prob(y[:, 1:])
    assert torch.isfinite(lp).all()
    lp.sum().backward()
    assert torch.isnan(P2.grad).any()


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


def test_pruned_structure_map_matches_em_and_keeps_zeros(sparse_em):
    seqs, bw = sparse_em
    m0, P0, B0 = sparse_start()
    m = PyroMAPHMM(S4, n_steps=150, init_startprob=m0 / m0.sum(), init_transmat=P0,
                   init_emissionprob=B0).fit(seqs)
    assert np.all(np.isfinite(m.loss_history_)) and m.loss_history_[-1] < m.loss_history_[0]
    rel = abs(m.loglik_ - bw.loglik_) / abs(bw.loglik_)
    assert rel < REL_TOL, rel
    P, B = m.transmat_.toarray(), m.emissionprob_.toarray()
    assert np.all(P[P_SPARSE == 0] == 0.0) and np.all(B[B_SPARSE == 0] == 0.0)  # exactly zero
    assert m.startprob_[3] == 0.0
    np.testing.assert_array_equal(m.transmat_.nnz, np.count_nonzero(P_SPARSE))
    np.testing.assert_allclose(P, bw.transmat_.toarray(), atol=1e-3)
    np.testing.assert_allclose(B, bw.emissionprob_.toarray(), atol=1e-3)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=1e-12)
    # Adam (the SVI path) on the same structure: finite, close
    a = PyroMAPHMM(S4, optimizer="adam", n_steps=300, lr=0.05, init_startprob=m0 / m0.sum(),
                   init_transmat=P0, init_emissionprob=B0).fit(seqs)
    assert np.all(np.isfinite(a.loss_history_)) and np.all(a.transmat_.toarray()[P_SPARSE == 0] == 0.0)
    assert abs(a.loglik_ - bw.loglik_) / abs(bw.loglik_) < 1e-4


def test_map_thesis_procedure_full_then_pruned_matches_em(sparse_em):
    """Full phase → prune → Pyro re-fit on the sparse structure, against EM's pruned phase."""
    seqs, _ = sparse_em
    _, _, B0 = sparse_start()
    kw = dict(init_emissionprob=B0, prune_threshold=1e-3)
    bw = BaumWelchHMM(S4, tol=1e-10, max_iter=5000, **kw).fit(seqs)
    m = PyroMAPHMM(S4, n_steps=200, **kw).fit(seqs)
    assert m.n_pruned_ > 0 and np.all(np.isfinite(m.loss_history_))
    np.testing.assert_array_equal(m.transmat_.toarray() > 0, bw.transmat_.toarray() > 0)  # same structure
    for ours, em in ((m.loglik_full_, bw.loglik_full_), (m.loglik_, bw.loglik_)):
        assert abs(ours - em) / abs(em) < 1e-6, (ours, em)  # measured ≈1e-8


def test_vi_on_the_pruned_structure(sparse_em):
    seqs, bw = sparse_em
    v = PyroVIHMM(S4, seed=3, n_steps=150, init_startprob=bw.startprob_, init_transmat=bw.transmat_,
                  init_emissionprob=bw.emissionprob_).fit(seqs)
    assert np.all(np.isfinite(v.elbo_history_))
    assert np.all(v.transmat_mean_[P_SPARSE == 0] == 0.0) and np.all(v.transmat_concentration_[P_SPARSE == 0] == 0)
    assert np.all(v.emissionprob_mean_[B_SPARSE == 0] == 0.0)
    np.testing.assert_allclose(v.transmat_mean_, bw.transmat_.toarray(), atol=0.02)
    np.testing.assert_allclose(v.emissionprob_mean_, bw.emissionprob_.toarray(), atol=0.02)
    assert abs(v.loglik_ - bw.loglik_) / abs(bw.loglik_) < 2e-3


def test_masked_dirichlet_is_the_dirichlet_of_the_allowed_entries():
    rng = np.random.default_rng(SEED)
    mask = torch.tensor([[True, False, True, True], [False, True, False, False]])
    a = torch.tensor([[1.5, 9.0, 0.7, 3.0], [2.0, 2.0, 5.0, 1.0]], dtype=torch.float64)
    d = MaskedDirichlet(a, mask)
    v = torch.as_tensor(np.stack([np.insert(rng.dirichlet([1, 1, 1]), 1, 0.0), [0, 1, 0, 0]]))
    lp = d.log_prob(v)
    ref = dist.Dirichlet(a[0, [0, 2, 3]]).log_prob(v[0, [0, 2, 3]])
    assert float(lp[0]) == pytest.approx(float(ref), rel=1e-12) and float(lp[1]) == 0.0
    torch.manual_seed(SEED)
    x = d.rsample((20000,))
    assert torch.all(x[..., ~mask] == 0.0) and torch.allclose(x.sum(-1), torch.ones(()).double())
    np.testing.assert_allclose(x.mean(0).numpy(), d.mean.numpy(), atol=0.01)


def test_impossible_sequence_is_an_error():
    seqs = [np.array([0, 1, 1]), IMPOSSIBLE]
    m0, P0, _ = sparse_start()
    kw = dict(init_startprob=m0 / m0.sum(), init_transmat=P0, init_emissionprob=B_STRICT)
    with pytest.raises(ValueError, match="impossible"):
        PyroMAPHMM(S4, n_steps=5, **kw).fit(seqs)
    with pytest.raises(ValueError, match="impossible"):
        PyroVIHMM(S4, seed=0, n_steps=5, **kw).fit(seqs)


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
    with pytest.raises(ValueError, match="rows must sum to 1"):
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
