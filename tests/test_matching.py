"""Navigation-state matching (alg. 2), previous-state filter (eq. 5.5), next-state likelihood (eqs. 5.6–5.18)."""

import numpy as np
import pytest
import scipy.sparse as sp

from hier_intent.model import HorizontalMode, NavigationState, TCPKind
from hier_intent.navigation import NavigationModel
from hier_intent.units import DEG
from hier_intent.inference.matching import (
    KIND_CODES,
    NO_KIND,
    Kinematics,
    MatchResult,
    ModelArrays,
    bearing_log_likelihood,
    flight_path_angle_sd,
    kinematics_from_estimates,
    match_navigation_states,
    next_state_distribution,
    next_state_likelihood,
    previous_state_step,
)

T, CS, CE, G = TCPKind.TURN_START, TCPKind.CLIMB_DESCENT_START, TCPKind.CLIMB_DESCENT_END, TCPKind.GOAL


def model(means, kinds, P=None, O=None, sd_h=100.0, sd_v=20.0):
    means = np.asarray(means, float)
    S = len(means)
    sd_h = np.broadcast_to(sd_h, S)
    sd_v = np.broadcast_to(sd_v, S)
    states = [NavigationState(i, kinds[i], means[i], float(sd_h[i]) ** 2, float(sd_v[i]) ** 2, f"s{i}")
              for i in range(S)]
    P = np.full((S, S), 1.0 / S) if P is None else np.asarray(P, float)
    O = np.eye(S) if O is None else np.asarray(O, float)
    return ModelArrays.from_model(NavigationModel(states, sp.csr_array(P), np.full(S, 1.0 / S), sp.csr_array(O),
                                                  "thesis"))


def kin(pos, vel, turn_rate=0.0, mode_h=0, mode_v=0):
    pos = np.atleast_2d(np.asarray(pos, float))
    vel = np.atleast_2d(np.asarray(vel, float))
    n = len(pos)
    V = np.hypot(vel[:, 0], vel[:, 1])
    return Kinematics(pos, vel, V, np.arctan2(vel[:, 0], vel[:, 1]) % (2 * np.pi), np.broadcast_to(turn_rate, n).astype(float),
                      np.arctan2(vel[:, 2], V), np.broadcast_to(mode_h, n).astype(np.int8),
                      np.broadcast_to(mode_v, n).astype(np.int8))


# ---------------------------------------------------------------- alg. 2
def test_matching_picks_the_most_likely_state_of_the_mcp_kind():
    ma = model([[0, 0, 300], [500, 0, 300], [100, 0, 300], [5000, 0, 300]], [T, T, CS, T],
               sd_h=[100.0, 400.0, 100.0, 100.0])
    # at x = 250: state 0 is 2.5 σ away, state 1 0.63 σ (wide) → state 1; state 2 is closer but a climb
    res = match_navigation_states(ma, [[250.0, 0.0, 300.0], [250.0, 0.0, 300.0], [0, 0, 0]],
                                  [KIND_CODES[T], KIND_CODES[CS], NO_KIND])
    assert res.state.tolist() == [1, 2, -1]
    # eqs. 5.2–5.3: Q0 = exp(−Δh²/2σ_h²) exp(−Δz²/2σ_v²)
    assert res.log_q0[0, 0] == pytest.approx(-250.0 ** 2 / (2 * 100.0 ** 2))
    assert res.log_q0[0, 1] == pytest.approx(-250.0 ** 2 / (2 * 400.0 ** 2))
    assert np.isneginf(res.log_q0[0, 2])  # another kind: never matched
    # vertical plane counts too
    r2 = match_navigation_states(ma, [[0.0, 0.0, 340.0]], [KIND_CODES[T]])
    assert r2.log_q0[0, 0] == pytest.approx(-40.0 ** 2 / (2 * 20.0 ** 2))


def test_matching_returns_none_without_a_state_of_the_kind_or_beyond_the_gate():
    ma = model([[0, 0, 300], [0, 0, 300]], [T, CS])
    res = match_navigation_states(ma, [[0, 0, 300]], [KIND_CODES[CE]])
    assert res.state.tolist() == [-1]
    far = match_navigation_states(ma, [[100 * 100.0, 0, 300]], [KIND_CODES[T]])  # 100 σ
    assert far.state.tolist() == [-1] and np.isfinite(far.log_q0[0, 0])  # no underflow, explicit gate
    near = match_navigation_states(ma, [[30 * 100.0, 0, 300]], [KIND_CODES[T]])
    assert near.state.tolist() == [0]


# ---------------------------------------------------------------- eq. 5.5
def test_previous_state_forward_step_and_fresh_history():
    P = np.array([[0.0, 0.7, 0.3], [0.0, 0.0, 1.0], [0.5, 0.5, 0.0]])
    O = np.array([[0.9, 0.1, 0.0], [0.2, 0.8, 0.0], [0.0, 0.0, 1.0]])
    ma = model([[0, 0, 300], [1000, 0, 300], [2000, 0, 300]], [T, T, T], P=P, O=O)
    prior = np.array([[0.6, 0.4, 0.0], [0.0, 0.0, 0.0]])
    match = MatchResult(np.array([1, 0]), np.log(np.array([[0.2, 1.0, 0.1], [1.0, 0.5, 0.25]])))
    upd = previous_state_step(ma, prior, np.array([True, False]), match)
    # aircraft 0: p(j) ∝ φ_j(1) Σ_i π_ij p_i
    ref = O[:, 1] * (prior[0] @ P)
    assert np.allclose(upd.belief[0], ref / ref.sum())
    assert upd.log_norm[0] == pytest.approx(np.log(ref.sum()))
    # aircraft 1 has no history: start from the matched label through O, p(j) ∝ φ_j(y) (§5.2.2)
    assert np.allclose(upd.belief[1], O[:, 0] / O[:, 0].sum())
    assert upd.fits.tolist() == [True, True]


def test_previous_state_misfit_when_the_observation_is_unreachable_or_unmatched():
    P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    ma = model([[0, 0, 300], [1000, 0, 300], [2000, 0, 300]], [T, T, T], P=P)
    prior = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    match = MatchResult(np.array([2, -1]), np.zeros((2, 3)))  # s0 → s2 impossible; second: no match
    upd = previous_state_step(ma, prior, np.array([True, True]), match)
    assert upd.fits.tolist() == [False, False]
    assert np.all(upd.belief == 0) and np.all(np.isneginf(upd.log_norm))


# ---------------------------------------------------------------- eqs. 5.9–5.14
def test_turn_direction_rule():
    dpsi = np.array([-170, -90, -10, 10, 90, 170]) * DEG
    sig = np.full(6, 5 * DEG)
    gauss = -dpsi ** 2 / (2 * sig ** 2)
    left = bearing_log_likelihood(dpsi, sig, HorizontalMode.CT, -3 * DEG)
    right = bearing_log_likelihood(dpsi, sig, HorizontalMode.CT, +3 * DEG)
    cv = bearing_log_likelihood(dpsi, sig, HorizontalMode.CV, -3 * DEG)
    assert np.allclose(left[:3], 0.0) and np.allclose(left[3:], gauss[3:])  # left turn: Δψ ∈ [−180, 0) → ℓ = 1
    assert np.allclose(right[3:], 0.0) and np.allclose(right[:3], gauss[:3])
    assert np.allclose(cv, gauss)  # CV: Gaussian either side


def test_flight_path_angle_sd_is_the_cosine_rule_angle():
    rng = np.random.default_rng(5)
    dh = rng.uniform(10, 5000, 50)
    dz = rng.uniform(-500, 500, 50)
    sv = rng.uniform(5, 100, 50)
    a = np.hypot(dh, dz)
    b = np.hypot(dh, dz + sv)
    ref = np.arccos((a ** 2 + b ** 2 - sv ** 2) / (2 * a * b))  # eq. 5.11
    assert np.allclose(flight_path_angle_sd(dh, dz, sv), ref, atol=1e-7)
    # far and level: σ_γ ≈ σ_v / d
    assert flight_path_angle_sd(1e5, 0.0, 10.0) == pytest.approx(1e-4, rel=1e-6)


def test_next_state_direction_terms_by_hand():
    ma = model([[0, 5000, 300], [5000, 0, 300], [0, -5000, 300], [0, 5000, 800]], [T, T, T, CS],
               sd_h=200.0, sd_v=30.0)
    k = kin([0.0, 0.0, 300.0], [0.0, 40.0, 0.0])  # north, level
    q = next_state_likelihood(ma, k)
    assert q.delta_psi[0, :3] == pytest.approx([0.0, np.pi / 2, -np.pi])
    sig_psi = np.arctan(200.0 / 5000.0)  # eq. 5.14
    assert q.log_l_dir_h[0, 1] == pytest.approx(-(np.pi / 2) ** 2 / (2 * sig_psi ** 2))
    assert q.log_l_dir_h[0, 0] == 0.0 and q.log_l_dir_v[0, 0] == 0.0  # dead ahead, level
    # the climb state 500 m above: Δγ = atan(500/5000), σ_γ by the cosine rule
    dg = np.arctan2(500.0, 5000.0)
    sg = flight_path_angle_sd(5000.0, 500.0, 30.0)
    assert q.log_l_dir_v[0, 3] == pytest.approx(-dg ** 2 / (2 * sg ** 2))
    assert q.log_q1[0, 0] == pytest.approx(max(q.log_q_dir[0, 0], q.log_q_dist[0, 0]))


def test_distance_term_takes_over_just_past_a_state():
    ma = model([[0, 0, 300], [0, 8000, 300]], [T, T], sd_h=30.0, sd_v=30.0)
    k = kin([0.0, 60.0, 300.0], [0.0, 40.0, 0.0])  # 60 m past state 0, flying away from it
    q = next_state_likelihood(ma, k)
    assert q.delta_psi[0, 0] == pytest.approx(-np.pi)  # bearing 180°: direction likelihood ≈ 0
    assert q.log_q_dir[0, 0] < -20  # σ_ψ = atan(30/60): Q_dir ≈ e^−23
    ref = -60.0 ** 2 / (2 * 30.0 ** 2)  # eq. 5.16 (level with it)
    assert q.log_q_dist[0, 0] == pytest.approx(ref)
    assert q.log_q1[0, 0] == pytest.approx(ref)  # eq. 5.6 picks the distance term
    p = next_state_distribution(q.log_q1)
    # state 1 is dead ahead (Q1 = 1): eq. 5.17 over the two
    assert q.log_q1[0, 1] == 0.0
    assert p[0, 0] == pytest.approx(np.exp(ref) / (np.exp(ref) + 1.0))


def test_turning_aircraft_likes_every_state_on_its_turn_side():
    ma = model([[-3000, -1000, 300], [3000, -1000, 300], [-3000, 3000, 300]], [T, T, T], sd_h=100.0)
    k = kin([[0.0, 0.0, 300.0]] * 2, [[0.0, 40.0, 0.0]] * 2, turn_rate=np.array([-3 * DEG, 3 * DEG]),
            mode_h=np.array([HorizontalMode.CT, HorizontalMode.CT]))
    q = next_state_likelihood(ma, k)
    # turning left: both left states (even behind) ℓ_h = 1, the right one ≈ 0
    assert q.log_l_dir_h[0, 0] == 0.0 and q.log_l_dir_h[0, 2] == 0.0 and q.log_l_dir_h[0, 1] < -100
    assert q.log_l_dir_h[1, 1] == 0.0 and q.log_l_dir_h[1, 0] < -100


def test_next_state_distribution_normalised_in_log_space_far_away():
    ma = model([[0, 0, 300], [1000, 0, 300], [0, 1000, 0]], [T, T, G], sd_h=30.0, sd_v=5.0)
    k = kin([[2e5, 2e5, 3000.0], [0.0, -2000.0, 300.0]], [[-40.0, -40.0, 0.0], [0.0, 40.0, 0.0]])
    q = next_state_likelihood(ma, k)
    assert np.all(q.log_q1[0] < -745)  # Q1 underflows in linear space...
    p = next_state_distribution(q.log_q1)
    assert np.allclose(p.sum(axis=1), 1.0) and np.all(np.isfinite(p))  # ...the distribution does not


def test_kinematics_turn_rate_sign_and_flight_path_angle():
    V, w = 40.0, 3 * DEG
    psi = np.array([0.0, np.pi / 2])
    ve, vn = V * np.sin(psi), V * np.cos(psi)
    # right turn: the acceleration points to the right of the velocity, a = V ψ̇
    ae, an = V * w * np.cos(psi), -V * w * np.sin(psi)
    x_h = np.column_stack([np.zeros(2), ve, ae, np.zeros(2), vn, an])
    x_v = np.array([[300.0, 2.0], [300.0, -2.0]])
    k = kinematics_from_estimates(x_h, x_v, [1, 1], [1, 1])
    assert np.allclose(k.turn_rate, w)
    assert np.allclose(k.speed, V) and np.allclose(k.heading, psi)
    assert np.allclose(k.gamma, np.arctan2([2.0, -2.0], V))
    k0 = kinematics_from_estimates(np.zeros((1, 6)), np.zeros((1, 2)), [0], [0])
    assert k0.turn_rate[0] == 0.0 and k0.heading[0] == 0.0


def test_matching_gate_from_the_model_record():
    """A model recording ``match_gate_sigma`` = 3 matches an MCP only within 3 σ (log Q0 ≥ −4.5);
    without the record the thesis's gate (Q0 > 0 in double precision) applies."""
    from hier_intent.inference.matching import LOG_Q0_MIN, match_gate_log_q0, with_inference_settings

    ma = model([[0.0, 0.0, 300.0]], [T], sd_h=100.0, sd_v=20.0)
    assert ma.log_q0_min == LOG_Q0_MIN and not ma.no_history_resets
    gated = ModelArrays.from_model(with_inference_settings(ma.model, 3.0, True))
    assert gated.log_q0_min == pytest.approx(-4.5) and gated.no_history_resets
    pos = np.array([[290.0, 0.0, 300.0], [310.0, 0.0, 300.0], [0.0, 0.0, 365.0]])  # 2.9 σ_h, 3.1 σ_h, 3.25 σ_v
    kinds = np.full(3, KIND_CODES[T])
    assert match_navigation_states(ma, pos, kinds).state.tolist() == [0, 0, 0]
    assert match_navigation_states(gated, pos, kinds).state.tolist() == [0, -1, -1]
    # an explicit threshold still overrides the model's
    assert match_navigation_states(gated, pos, kinds, log_q0_min=LOG_Q0_MIN).state.tolist() == [0, 0, 0]
    # unmatched → the maneuver does not fit: the history is rejected (alg. 4)
    upd = previous_state_step(gated, np.array([[1.0]] * 3), np.ones(3, bool), match_navigation_states(gated, pos, kinds))
    assert upd.fits.tolist() == [True, False, False]
    with pytest.raises(ValueError, match="gate"):
        match_gate_log_q0(0.0)
    assert match_gate_log_q0(None) == LOG_Q0_MIN
