"""Oracle tests of the Kalman kernels (hier_intent.inference.kalman): correlated-noise, quantized, standard."""

import numpy as np
import pytest
from scipy import stats

from hier_intent.inference import kalman as kf
from hier_intent.inference.imm import C_POS, C_POS_VEL, horizontal_plane, vertical_plane

SEED = 20140601
A_GM = float(np.exp(-1.0 / 300.0))
M4 = np.full(4, A_GM)
N4 = np.array([1.01**2, 0.1**2, 1.01**2, 0.1**2])
R4 = np.array([0.0, 0.6**2, 0.0, 0.6**2])


def _random_gaussians(rng, B, n):
    x = rng.normal(size=(B, n)) * 10
    L = rng.normal(size=(B, n, n))
    P = L @ np.swapaxes(L, -1, -2) + 0.5 * np.eye(n)
    return x, P


@pytest.mark.parametrize("mode", [0, 1])
@pytest.mark.parametrize("form", ["standard", "joseph"])
def test_inverse_free_equals_petovello_where_A_is_invertible(mode, form):
    # CT is invertible; CV is given an invertible A (acceleration carried) for this check.
    rng = np.random.default_rng(SEED)
    A, Q = horizontal_plane(cv_kind="cv_hold").transition(1.0)
    x, P = _random_gaussians(rng, 7, 6)
    y, yp = rng.normal(size=(2, 7, 4)) * 5
    ours = kf.correlated_kf_step(x, P, y, yp, A[mode], Q[mode], C_POS_VEL, M4, N4, R4, form=form)
    xp, Pp = kf.kf_predict(x, P, A[mode], Q[mode])
    ref = kf.correlated_kf_update_petovello(xp, Pp, y, yp, A[mode], Q[mode], C_POS_VEL, M4, N4, R4)
    np.testing.assert_allclose(ours.x, ref.x, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(ours.P, ref.P, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours.S, ref.S, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.loglik, ref.loglik, rtol=1e-10, atol=1e-9)


def test_inverse_free_handles_singular_cv_and_matches_invertible_variant_on_pos_vel():
    # The thesis's CV resets the acceleration (singular A); on a state with zero acceleration and
    # no acceleration uncertainty the carried-acceleration variant predicts the same thing.
    rng = np.random.default_rng(SEED + 1)
    A_s, Q_s = horizontal_plane().transition(1.0)
    A_h, Q_h = horizontal_plane(cv_kind="cv_hold").transition(1.0)
    assert abs(np.linalg.det(A_s[0])) == 0.0
    x, P = _random_gaussians(rng, 5, 6)
    for i in (2, 5):
        x[:, i] = 0.0
        P[:, i, :] = 0.0
        P[:, :, i] = 0.0
    y, yp = rng.normal(size=(2, 5, 4))
    a = kf.correlated_kf_step(x, P, y, yp, A_s[0], Q_s[0], C_POS_VEL, M4, N4, R4)
    b = kf.correlated_kf_step(x, P, y, yp, A_h[0], Q_h[0], C_POS_VEL, M4, N4, R4)
    keep = [0, 1, 3, 4]
    np.testing.assert_allclose(a.x[:, keep], b.x[:, keep], atol=1e-10)
    np.testing.assert_allclose(a.P[:, keep][:, :, keep], b.P[:, keep][:, :, keep], atol=1e-10)
    assert np.all(np.isfinite(a.P))


@pytest.mark.parametrize("mode", [0, 1])
def test_correlated_filter_with_M_zero_is_the_standard_filter(mode):
    rng = np.random.default_rng(SEED + 2)
    A, Q = horizontal_plane().transition(1.0)  # singular CV included
    x, P = _random_gaussians(rng, 6, 6)
    y, yp = rng.normal(size=(2, 6, 4)) * 3
    ours = kf.correlated_kf_step(x, P, y, yp, A[mode], Q[mode], C_POS_VEL, np.zeros(4), N4, R4)
    xp, Pp = kf.kf_predict(x, P, A[mode], Q[mode])
    ref = kf.kf_update(xp, Pp, y, C_POS_VEL, N4 + R4)
    np.testing.assert_allclose(ours.x, ref.x, rtol=1e-11, atol=1e-10)
    np.testing.assert_allclose(ours.P, ref.P, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.loglik, ref.loglik, rtol=1e-11, atol=1e-10)
    # and the standard update agrees with a dense textbook Joseph-form computation
    C = C_POS_VEL
    S = C @ Pp @ C.T + np.diag(N4 + R4)
    K = Pp @ C.T @ np.linalg.inv(S)
    nu = y - xp @ C.T
    W = np.eye(6) - K @ C
    P_ref = W @ Pp @ np.swapaxes(W, -1, -2) + K @ np.diag(N4 + R4) @ np.swapaxes(K, -1, -2)
    np.testing.assert_allclose(ref.x, xp + (K @ nu[..., None])[..., 0], rtol=1e-11, atol=1e-10)
    np.testing.assert_allclose(ref.P, P_ref, rtol=1e-10, atol=1e-10)
    ll = stats.multivariate_normal(np.zeros(4), S[0]).logpdf(nu[0])
    assert ref.loglik[0] == pytest.approx(ll, rel=1e-11)


def test_quantized_filter_with_tiny_quantum_is_the_standard_filter():
    rng = np.random.default_rng(SEED + 3)
    A, Q = vertical_plane().transition(1.0)
    x, P = _random_gaussians(rng, 8, 2)
    xp, Pp = kf.kf_predict(x, P, A[1], Q[1])
    y = rng.normal(size=8) * 3 + xp[:, 0]
    c = np.array([1.0, 0.0])
    quantum = 1e-6
    q = kf.quantized_kf_update(xp, Pp, y, c, 2.0, quantum, 8)
    ref = kf.kf_update(xp, Pp, y[:, None], c[None], np.array([2.0]))
    np.testing.assert_allclose(q.x, ref.x, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(q.P, ref.P, rtol=1e-9, atol=1e-9)
    # log P(cell) → log density + log Δ
    np.testing.assert_allclose(q.loglik, ref.loglik + np.log(quantum), atol=1e-6)
    # and Δ = 0 is exactly the standard filter
    q0 = kf.quantized_kf_update(xp, Pp, y, c, 2.0, 0.0, 8)
    np.testing.assert_allclose(q0.x, ref.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q0.loglik, ref.loglik, rtol=1e-12)


def test_quantized_cell_moments_converge_to_truncated_normal():
    # With many cells, ŷ and cov(y) of eqs. 3.60–3.61 are the moments of N(ŷ⁻, S) truncated to
    # the reported cell, and log P(cell) the exact cell probability.
    xp = np.array([[100.0, 1.0]])
    Pp = np.array([[[3.0, 0.2], [0.2, 0.5]]])
    R, quantum, yq = 2.0, 7.62, 104.0
    S = Pp[0, 0, 0] + R
    q = kf.quantized_kf_update(xp, Pp, np.array([yq]), np.array([1.0, 0.0]), R, quantum, 4000)
    a, b = (yq - quantum / 2 - 100.0) / np.sqrt(S), (yq + quantum / 2 - 100.0) / np.sqrt(S)
    tn = stats.truncnorm(a, b, loc=100.0, scale=np.sqrt(S))
    K = Pp[0, :, 0] / S
    np.testing.assert_allclose(q.x[0], xp[0] + K * (tn.mean() - 100.0), rtol=1e-6)
    # (I − K cᵀ) P⁻ (I − K cᵀ)ᵀ + K R Kᵀ = P⁻ − K S Kᵀ for the optimal K; plus K cov(y) Kᵀ (eq. 3.53)
    P_exp = Pp[0] - np.outer(K, K) * S + np.outer(K, K) * tn.var()
    np.testing.assert_allclose(q.P[0], P_exp, rtol=1e-5)
    cell = stats.norm(100.0, np.sqrt(S))
    assert q.loglik[0] == pytest.approx(np.log(cell.cdf(yq + quantum / 2) - cell.cdf(yq - quantum / 2)), abs=1e-6)


def test_nan_components_are_masked_like_a_smaller_measurement():
    # pos+vel with NaN velocities == position-only filter with the position sub-model
    rng = np.random.default_rng(SEED + 4)
    A, Q = horizontal_plane().transition(1.0)
    x, P = _random_gaussians(rng, 4, 6)
    y, yp = rng.normal(size=(2, 4, 4)) * 4
    y[:, [1, 3]] = np.nan
    full = kf.correlated_kf_step(x, P, y, yp, A[1], Q[1], C_POS_VEL, M4, N4, R4)
    sub = kf.correlated_kf_step(x, P, y[:, [0, 2]], yp[:, [0, 2]], A[1], Q[1], C_POS, M4[[0, 2]], N4[[0, 2]],
                                R4[[0, 2]])
    np.testing.assert_allclose(full.x, sub.x, rtol=1e-11, atol=1e-10)
    np.testing.assert_allclose(full.P, sub.P, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(full.loglik, sub.loglik, rtol=1e-11)
    # all components missing → pure prediction, log-likelihood 0
    y[:] = np.nan
    pred = kf.correlated_kf_step(x, P, y, yp, A[1], Q[1], C_POS_VEL, M4, N4, R4)
    xp, Pp = kf.kf_predict(x, P, A[1], Q[1])
    np.testing.assert_allclose(pred.x, xp, atol=1e-10)
    np.testing.assert_allclose(pred.P, Pp, atol=1e-9)
    assert np.all(pred.loglik == 0.0)
    # NaN quantized report → prediction
    c = np.array([1.0, 0.0])
    xv, Pv = _random_gaussians(rng, 3, 2)
    qq = kf.quantized_kf_update(xv, Pv, np.array([np.nan, 1.0, np.nan]), c, 2.0, 7.62, 8)
    np.testing.assert_allclose(qq.x[[0, 2]], xv[[0, 2]])
    assert qq.loglik[0] == 0.0 and qq.loglik[1] != 0.0


@pytest.mark.parametrize("B", [3, 200])  # LAPACK path and unrolled path of spd_inverse_bl
def test_batched_equals_per_item(B):
    rng = np.random.default_rng(SEED + 5)
    A, Q = horizontal_plane().transition(1.0)
    x, P = _random_gaussians(rng, B, 6)
    y, yp = rng.normal(size=(2, B, 4))
    Mb = np.broadcast_to(M4, (B, 4)) * rng.uniform(0.9, 1.0, (B, 4))
    batch = kf.correlated_kf_step(x, P, y, yp, A[1], Q[1], C_POS_VEL, Mb, N4, R4)
    for i in range(0, B, max(1, B // 7)):
        one = kf.correlated_kf_step(x[i], P[i], y[i], yp[i], A[1], Q[1], C_POS_VEL, Mb[i], N4, R4)
        np.testing.assert_allclose(batch.x[i], one.x, rtol=1e-11, atol=1e-10)
        np.testing.assert_allclose(batch.P[i], one.P, rtol=1e-10, atol=1e-10)
        assert batch.loglik[i] == pytest.approx(float(one.loglik), rel=1e-11)
    xv, Pv = _random_gaussians(rng, B, 2)
    yq = rng.normal(size=B) * 3
    qb = kf.quantized_kf_update(xv, Pv, yq, np.array([1.0, 0.0]), 2.0, 7.62, 8)
    for i in range(0, B, max(1, B // 7)):
        q1 = kf.quantized_kf_update(xv[i], Pv[i], yq[i], np.array([1.0, 0.0]), 2.0, 7.62, 8)
        np.testing.assert_allclose(qb.x[i], q1.x, rtol=1e-12)
        np.testing.assert_allclose(qb.P[i], q1.P, rtol=1e-12)


@pytest.mark.parametrize("B", [2, 100])
def test_spd_inverse_matches_lapack(B):
    rng = np.random.default_rng(SEED + 6)
    L = rng.normal(size=(B, 4, 4))
    S = L @ np.swapaxes(L, -1, -2) + 0.1 * np.eye(4)
    Si, ld = kf.spd_inverse(S)
    np.testing.assert_allclose(Si, np.linalg.inv(S), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(ld, np.linalg.slogdet(S)[1], rtol=1e-11)
    S[0] = -np.eye(4)
    with pytest.raises(np.linalg.LinAlgError):
        kf.spd_inverse(S)


def test_selection_matrix_required():
    with pytest.raises(ValueError, match="select state components"):
        kf.kf_update(np.zeros(2), np.eye(2), np.zeros(1), np.array([[0.5, 0.5]]), np.ones(1))


@pytest.mark.parametrize("form", ["standard", "joseph"])
def test_correlated_filter_covariance_stays_symmetric_psd_for_10000_steps(form):
    # One CT filter on a simulated Gauss–Markov track: the covariance must stay symmetric PSD and
    # converge (no drift, no blow-up).
    rng = np.random.default_rng(SEED + 7)
    A, Q = horizontal_plane().transition(1.0)
    K = 10_000
    truth = np.cumsum(np.full((K, 2), 25.0), axis=0)
    sd = 12.26 * np.sqrt(1 - A_GM**2)
    err = np.zeros((K, 2))
    for k in range(1, K):
        err[k] = A_GM * err[k - 1] + rng.normal(0, sd, 2)
    y = np.column_stack([truth[:, 0] + err[:, 0], np.full(K, 25.0), truth[:, 1] + err[:, 1], np.full(K, 25.0)])
    x = np.array([y[0, 0], 25.0, 0.0, y[0, 2], 25.0, 0.0])
    P = np.diag([150.0, 1.5, 1.0, 150.0, 1.5, 1.0])
    Ps = []
    for k in range(1, K):
        r = kf.correlated_kf_step(x, P, y[k], y[k - 1], A[1], Q[1], C_POS_VEL, M4, N4, R4, form=form)
        x, P = r.x, r.P
        if k % 50 == 0:
            Ps.append(P)
    Ps = np.array(Ps)
    assert kf.is_symmetric_psd(Ps, rtol=1e-12)
    assert np.all(np.isfinite(Ps))
    assert np.allclose(Ps[-1], Ps[-20], rtol=1e-6)  # converged, not drifting
    assert np.sqrt(Ps[-1][0, 0]) == pytest.approx(12.26, rel=0.05)
