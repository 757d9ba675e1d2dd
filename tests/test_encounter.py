"""Tests of the encounter-model parser, the DBN sampler and the random maneuvering flights."""

import time
from importlib import resources

import numpy as np
import pytest
from scipy import stats

from hier_intent.airports import load_airport
from hier_intent.model import AircraftLimits, Behavior
from hier_intent.simulator.encounter import (
    AIRSPACE_CLASS_OTHER, ENCOUNTER_MODEL_NAMES, command_violations, initial_joint,
    load_encounter_model, low_altitude_eg_evidence, parse_encounter_model,
    rate_marginals_over_time, sample_dbn, sample_initial, sample_random_trajectories)
from hier_intent.simulator.trajectory import TRUTH_COLUMNS, truth_frame
from hier_intent.units import DEG, FPM, FT, KT

SEED = 20140601
V1, V12 = ENCOUNTER_MODEL_NAMES
RATES = (r"\dot v", r"\dot h", r"\dot \psi")


def _text(name):
    return resources.files("hier_intent").joinpath(f"data/encounter_model/{name}.txt").read_text()


def _section_numbers(text, section):
    lines = text.splitlines()
    k = lines.index(f"# {section}")
    return len(lines[k + 1].split())


def _chi2(counts, p, min_expected=5.0):
    """Pearson chi-square p-value of observed counts vs probabilities (small cells pooled)."""
    counts, p = np.asarray(counts, float), np.asarray(p, float)
    e = p * counts.sum()
    big = e >= min_expected
    obs = np.append(counts[big], counts[~big].sum())
    exp = np.append(e[big], e[~big].sum())
    keep = exp > 0
    return stats.chisquare(obs[keep], exp[keep]).pvalue


# --------------------------------------------------------------------------- parser


@pytest.mark.parametrize("name, n_initial, n_transition", [(V1, 36628, 22344), (V12, None, None)])
def test_parser_counts(name, n_initial, n_transition):
    m = load_encounter_model(name)
    text = _text(name)
    for net, section, expected in ((m.initial, "N_initial", n_initial), (m.transition, "N_transition", n_transition)):
        need = sum(int(net.r[i]) * int(np.prod(net.r[net.parents[i]])) for i in range(net.n)
                   if net.counts[i] is not None)
        held = sum(c.size for c in net.counts if c is not None)
        assert held == need == _section_numbers(text, section)
        if expected is not None:
            assert held == expected
    assert m.initial.labels[-4:] == ("v",) + RATES
    assert [m.transition.labels[j] for j in m.temporal_map[:, 1]] == [f"{r}(t+1)" for r in RATES]
    # Only the (t+1) rates have tables in the transition network.
    assert [i for i, c in enumerate(m.transition.counts) if c is not None] == sorted(m.temporal_map[:, 1])


@pytest.mark.parametrize("name", ENCOUNTER_MODEL_NAMES)
def test_column_major_parent_indexing_is_consistent_with_the_counts(name):
    # The initial network is a chain with every earlier variable a parent, so summing the counts
    # of variable i over its values must give the parent's counts for the same configuration.
    # Only first-parent-fastest (MATLAB column-major) indexing reproduces this; last-fastest does not.
    net = load_encounter_model(name).initial
    for i in range(1, net.n):
        assert list(net.parents[i]) == list(range(i))
        per_config = net.counts[i].sum(axis=0).reshape(tuple(net.r[:i]), order="F")
        parent = np.moveaxis(net.counts[i - 1].reshape((net.r[i - 1],) + tuple(net.r[:i - 1]), order="F"), 0, -1)
        np.testing.assert_array_equal(per_config, parent)
        if i >= 2:
            wrong = net.counts[i].sum(axis=0).reshape(tuple(net.r[:i]), order="C")
            assert not np.array_equal(wrong, parent)
    # The sampler's column index is that same first-parent-fastest order.
    x = np.random.default_rng(SEED).integers(0, net.r, size=(500, net.n))
    for i in range(1, net.n):
        np.testing.assert_array_equal(net.column(i, x), np.ravel_multi_index(x[:, :i].T, net.r[:i], order="F"))
    # Transition network: parents in increasing index order, first fastest.
    tr = load_encounter_model(name).transition
    x = np.random.default_rng(SEED).integers(0, tr.r, size=(500, tr.n))
    for i in tr.order:
        p = tr.parents[i]
        np.testing.assert_array_equal(tr.column(i, x), np.ravel_multi_index(x[:, p].T, tr.r[p], order="F"))


@pytest.mark.parametrize("name", ENCOUNTER_MODEL_NAMES)
def test_probabilities_sum_to_one_with_uniform_dirichlet_prior(name):
    m = load_encounter_model(name)
    for net in (m.initial, m.transition):
        for i in net.order:
            P = net.cpt(i)
            assert np.all(P > 0)  # α = 1 makes every probability positive
            np.testing.assert_allclose(P.sum(axis=0), 1.0, rtol=0, atol=1e-12)
            N = net.counts[i]
            np.testing.assert_allclose(P, (N + 1.0) / (N.sum(axis=0) + N.shape[0]), rtol=1e-12)
    # A parent configuration never observed gets the uniform distribution.
    iv = m.index(r"\dot v")
    empty = np.flatnonzero(m.initial.counts[iv].sum(axis=0) == 0)
    assert empty.size > 0
    np.testing.assert_allclose(m.initial.cpt(iv)[:, empty[0]], 1.0 / m.initial.r[iv])


def test_boundaries_zero_bins_and_rates_parsed():
    m = load_encounter_model(V1)
    np.testing.assert_array_equal(m.boundaries[m.index("v")], [0, 30, 60, 90, 120, 140, 165, 250, 300])
    assert m.boundaries[m.index("A")] is None and m.boundaries[m.index("L")] is None
    assert m.zero_bins[m.index(r"\dot v")] == 2 and m.zero_bins[m.index(r"\dot \psi")] == 3
    assert m.zero_bins[m.index("v")] is None
    np.testing.assert_allclose(m.resample_rates, [0, 0, 0, 0.019969, 0.0394758, 0.08752])
    m2 = load_encounter_model(V12)
    np.testing.assert_array_equal(m2.layer_edges_ft(), [50, 500, 1200, 3000, 5000])
    np.testing.assert_array_equal(m.layer_edges_ft(), [500, 1200, 3000, 5000, 18000])


def _replace_section(text, section, new_lines):
    lines = text.splitlines()
    k = lines.index(f"# {section}")
    j = k + 1
    while j < len(lines) and not lines[j].startswith("#"):
        j += 1
    return "\n".join(lines[:k + 1] + new_lines + lines[j:])


def test_malformed_or_truncated_files_raise_valueerror():
    text = _text(V1)
    lines = text.splitlines()
    k = lines.index("# N_initial")
    short = lines[k + 1].rsplit(" ", 2)[0]
    bad = {
        "truncated N_initial": _replace_section(text, "N_initial", [short]),
        "truncated file": text[: len(text) // 2],
        "missing section": _replace_section(text, "resample_rates", []).replace("# resample_rates", ""),
        "extra counts": _replace_section(text, "N_transition", [lines[lines.index("# N_transition") + 1] + " 7"]),
        "non-numeric": _replace_section(text, "r_initial", ["4 4 8 x 7 7"]),
        "negative count": _replace_section(text, "N_initial", [lines[k + 1].replace("842712", "-1", 1)]),
        "G not square": _replace_section(text, "G_initial", ["0 1 1 1 1 1"] * 5),
        "bad boundaries": _replace_section(text, "boundaries", ["*", "*", "0 30 60", "-2 -1 -0.25 0.25 1 2",
                                                                "-2000 -1250 -750 -250 250 750 1250 2000",
                                                                "-8 -6 -4.5 -1.5 1.5 4.5 6 8"]),
        "bad rates": _replace_section(text, "resample_rates", ["0 0 0 0.1 2.0 0.1"]),
        "empty": "",
    }
    for what, t in bad.items():
        with pytest.raises(ValueError):
            parse_encounter_model(t, name=what)
    with pytest.raises(ValueError, match="truncated"):
        parse_encounter_model(bad["truncated N_initial"])
    with pytest.raises(KeyError):
        load_encounter_model("uncor_no_such_model")
    parse_encounter_model(text)  # the untouched text still parses


# --------------------------------------------------------------------------- conditioning


def test_low_altitude_eg_evidence():
    assert low_altitude_eg_evidence(load_encounter_model(V1)) == {"A": (AIRSPACE_CLASS_OTHER,), "L": (0, 1)}
    assert low_altitude_eg_evidence(load_encounter_model(V12)) == {"G": (0,), "A": (3,), "L": (0, 1, 2)}
    m = load_encounter_model(V12)
    with pytest.raises(ValueError, match="parents"):
        sample_initial(m, 10, np.random.default_rng(SEED), {"L": (0,)})  # parents G, A not conditioned
    with pytest.raises(ValueError):
        sample_initial(m, 10, np.random.default_rng(SEED), {"G": (9,)})


# --------------------------------------------------------------------------- sampler


@pytest.mark.parametrize("name", ENCOUNTER_MODEL_NAMES)
def test_initial_marginals_match_model(name):
    m = load_encounter_model(name)
    ev = low_altitude_eg_evidence(m)
    n = 20000
    x = sample_initial(m, n, np.random.default_rng(SEED), ev)
    assert np.all(x[:, m.index("A")] == AIRSPACE_CLASS_OTHER)
    assert set(np.unique(x[:, m.index("L")])) <= set(ev["L"])
    J = initial_joint(m, ev)
    for lab in ("L", "v") + RATES:
        i = m.index(lab)
        p = J.sum(axis=tuple(k for k in range(J.ndim) if k != i))
        c = np.bincount(x[:, i], minlength=m.initial.r[i])
        tv = 0.5 * np.abs(c / n - p).sum()
        assert tv < 0.02, (lab, tv)
        assert _chi2(c, p) > 1e-3, lab
    # Joint of (v, ψ̇): dependence is reproduced too.
    iv, ip = m.index("v"), m.index(r"\dot \psi")
    pj = J.sum(axis=tuple(k for k in range(J.ndim) if k not in (iv, ip))).ravel()
    cj = np.bincount(x[:, iv] * m.initial.r[ip] + x[:, ip], minlength=pj.size)
    assert _chi2(cj, pj) > 1e-3


def test_initial_joint_without_evidence_matches_counts():
    m = load_encounter_model(V1)
    J = initial_joint(m)
    NA = m.initial.counts[m.index("A")][:, 0]
    np.testing.assert_allclose(J.sum(axis=(1, 2, 3, 4, 5)), (NA + 1) / (NA.sum() + 4), rtol=1e-10)


@pytest.mark.parametrize("name", ENCOUNTER_MODEL_NAMES)
def test_rate_marginals_over_time_match_model(name):
    m = load_encounter_model(name)
    ev = low_altitude_eg_evidence(m)
    n, T = 4000, 301
    S = sample_dbn(m, n, T, np.random.default_rng(SEED + 1), ev)
    P = rate_marginals_over_time(m, T, ev)
    np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-10)
    for t in (0, 1, 60, 300):
        for k in range(3):
            r = m.initial.r[m.rate_indices[k]]
            c = np.bincount(S.rate_bins[:, t, k], minlength=r)
            tv = 0.5 * np.abs(c / n - P[t, k, :r]).sum()
            assert tv < 0.03, (t, k, tv)
            assert _chi2(c, P[t, k, :r]) > 1e-3, (t, k)
    # The chain is not stationary from t = 0: the exact marginals drift (so the test can fail).
    assert 0.5 * np.abs(P[300, 0] - P[0, 0]).sum() > 0.03


def test_numbers_are_uniform_in_bins_zero_bin_is_zero():
    m = load_encounter_model(V12)
    ev = low_altitude_eg_evidence(m)
    S = sample_dbn(m, 20000, 2, np.random.default_rng(SEED + 2), ev)
    J = initial_joint(m, ev)
    iv = m.index("v")
    pv = J.sum(axis=tuple(k for k in range(J.ndim) if k != iv))
    edges = m.boundaries[iv]
    v = S.initial_values[:, iv]

    def cdf(x):  # piecewise-uniform mixture CDF of the model
        frac = np.clip((x[:, None] - edges[:-1]) / np.diff(edges), 0, 1)
        return frac @ pv

    assert stats.kstest(v, cdf).pvalue > 1e-3
    for k, i in enumerate(m.rate_indices):
        b, x = S.rate_bins[:, 0, k], S.rates[:, 0, k]
        e, z = m.boundaries[i], m.zero_bins[i]
        assert np.all(x[b == z] == 0.0)
        nz = b != z
        assert np.all((x[nz] >= e[b[nz]]) & (x[nz] <= e[b[nz] + 1]))
        assert np.all(x[nz] != 0.0)


def test_resample_rates_semantics():
    m = load_encounter_model(V12)
    n, T = 3000, 301
    S = sample_dbn(m, n, T, np.random.default_rng(SEED + 3), low_altitude_eg_evidence(m))
    for k, i in enumerate(m.rate_indices):
        b0, b1 = S.rate_bins[:, :-1, k], S.rate_bins[:, 1:, k]
        x0, x1 = S.rates[:, :-1, k], S.rates[:, 1:, k]
        changed_bin = b0 != b1
        assert np.all(x0[changed_bin & (b1 != m.zero_bins[i])] != x1[changed_bin & (b1 != m.zero_bins[i])])
        held = ~changed_bin & (b0 != m.zero_bins[i])
        frac = np.mean(x0[held] != x1[held])
        rate = m.resample_rates[i]
        sd = np.sqrt(rate * (1 - rate) / held.sum())
        assert abs(frac - rate) < 4 * sd + 1e-4, (k, frac, rate)


def test_sampler_is_deterministic_given_seed():
    m = load_encounter_model(V1)
    a = sample_dbn(m, 50, 30, np.random.default_rng(SEED), low_altitude_eg_evidence(m))
    b = sample_dbn(m, 50, 30, np.random.default_rng(SEED), low_altitude_eg_evidence(m))
    c = sample_dbn(m, 50, 30, np.random.default_rng(SEED + 1), low_altitude_eg_evidence(m))
    np.testing.assert_array_equal(a.rates, b.rates)
    np.testing.assert_array_equal(a.initial_bins, b.initial_bins)
    assert not np.array_equal(a.rates, c.rates)


# --------------------------------------------------------------------------- flights

LIM = AircraftLimits()


def test_command_violations_reject_each_limit():
    T = 20
    z = np.zeros((1, T))
    v0 = np.array([80 * KT])
    assert not command_violations(v0, z, z, z, LIM)[0]
    cases = []
    a = z.copy(); a[0, 3] = 1.5 * KT; cases.append((v0, a, z, z))             # |v̇| > 1 kt/s
    a = z.copy(); a[0, :] = 0.9 * KT; cases.append((np.array([120 * KT]), a, z, z))  # V climbs past 130 kt
    cases.append((np.array([45 * KT]), z, z, z))                               # V0 < 50 kt
    h = z.copy(); h[0, 5] = 750 * FPM; cases.append((v0, z, h, z))             # climb > 700 ft/min
    h = z.copy(); h[0, 5] = -1100 * FPM; cases.append((v0, z, h, z))           # descent > 1000 ft/min
    p = z.copy(); p[0, 9] = 11 * DEG; cases.append((v0, z, z, p))             # |ψ̇| > 10 °/s
    for c in cases:
        assert command_violations(*c, LIM)[0]
    # A violation after the flight's length does not count.
    h = z.copy(); h[0, 15] = 900 * FPM
    assert command_violations(v0, z, h, z, LIM)[0]
    assert not command_violations(v0, z, h, z, LIM, lengths=[15])[0]


def _check_flights(flights, airport, limits, floor_ft, min_duration):
    for f in flights:
        assert len(f) >= min_duration
        assert np.all(f.airspeed >= limits.v_min - 1e-6) and np.all(f.airspeed <= limits.v_max + 1e-6)
        assert np.all(f.v_up <= limits.climb_max + 1e-9) and np.all(f.v_up >= -limits.descent_max - 1e-9)
        assert np.all(np.abs(f.turn_rate) <= limits.turn_rate_max + 1e-9)
        assert np.all(np.abs(np.diff(f.airspeed)) <= limits.accel_air + 1e-9)
        assert np.all(np.abs(np.diff(f.turn_rate)) <= limits.turn_accel_max + 1e-9)
        assert np.all(np.abs(np.diff(f.v_up)) <= limits.vert_accel_max + 1e-9)
        assert np.all(airport.inside_airspace(f.east, f.north, f.alt))
        assert np.all(f.alt >= floor_ft * FT - 1e-6)
        assert not f.on_ground.any()


def test_random_trajectories_format_limits_and_speed():
    ap = load_airport("thesis")
    st = {}
    t0 = time.perf_counter()
    flights = sample_random_trajectories(ap, 50, np.random.default_rng(SEED), stats=st)
    elapsed = time.perf_counter() - t0
    print(f"\n50 random flights in {elapsed:.2f} s; {st}")
    assert len(flights) == 50 and elapsed < 30.0
    assert [f.flight_id for f in flights] == [f"rnd-{i:04d}" for i in range(50)]
    for f in flights:
        assert f.behavior is Behavior.NON_COMPLYING and f.goal is None and f.operation == "random"
        assert np.array_equal(f.t, np.arange(len(f), dtype=float))
        assert np.hypot(*f.wind) <= 15 * KT + 1e-9
        # Ground velocity = air velocity + wind.
        np.testing.assert_allclose(f.v_east, f.airspeed * np.sin(f.heading) + f.wind[0], atol=1e-9)
    _check_flights(flights, ap, LIM, 50.0, 180)
    lengths = np.array([len(f) for f in flights])
    assert lengths.max() <= 900 and np.median(lengths) > 200
    assert st["rejected_commands"] > 0 and st["accepted"] == 50
    df = truth_frame(flights)
    assert list(df.columns) == list(TRUTH_COLUMNS) and len(df) == lengths.sum()
    assert (df["mode_h"] == "CT").any() and (df["mode_v"] == "CD").any()  # they do maneuver


def test_rejection_really_rejects_under_tight_limits():
    ap = load_airport("KBTP")
    tight = AircraftLimits(v_max=100 * KT, climb_max=300 * FPM, descent_max=400 * FPM, turn_rate_max=5 * DEG)
    st = {}
    flights = sample_random_trajectories(ap, 8, np.random.default_rng(SEED), limits=tight,
                                         duration_s=(200, 400), model_name=V1, min_duration_s=120,
                                         stats=st)
    assert len(flights) == 8
    _check_flights(flights, ap, tight, 500.0, 120)
    # Turn rates of 5–8 °/s are common in the model: only flights without them survive.
    assert max(np.abs(f.turn_rate).max() for f in flights) <= 5 * DEG + 1e-9
    assert st["rejected_commands"] > 0.5 * st["candidates"]
    # The same candidates under the normal limits reject far fewer.
    st2 = {}
    sample_random_trajectories(ap, 8, np.random.default_rng(SEED), duration_s=(200, 400), model_name=V1,
                               min_duration_s=120, stats=st2)
    assert st2["rejected_commands"] / st2["candidates"] < st["rejected_commands"] / st["candidates"]


def test_random_trajectories_deterministic_and_validated():
    ap = load_airport("thesis")
    kw = dict(duration_s=(120, 200), min_duration_s=60)
    a = sample_random_trajectories(ap, 3, np.random.default_rng(SEED), **kw)
    b = sample_random_trajectories(ap, 3, np.random.default_rng(SEED), **kw)
    c = sample_random_trajectories(ap, 3, np.random.default_rng(SEED + 1), **kw)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.east, y.east)
        np.testing.assert_array_equal(x.alt, y.alt)
        assert x.wind == y.wind
    assert not np.array_equal(a[0].east[:10], c[0].east[:10])
    assert sample_random_trajectories(ap, 0, np.random.default_rng(SEED)) == []
    with pytest.raises(ValueError):
        sample_random_trajectories(ap, 2, np.random.default_rng(SEED), duration_s=(300, 100))
    with pytest.raises(ValueError):
        sample_random_trajectories(ap, 2, np.random.default_rng(SEED), duration_s=(100, 200), min_duration_s=300)
    with pytest.raises(KeyError):
        sample_random_trajectories(ap, 2, np.random.default_rng(SEED), model_name="nope")
    with pytest.raises(RuntimeError):
        sample_random_trajectories(ap, 2, np.random.default_rng(SEED), max_candidates=5)
