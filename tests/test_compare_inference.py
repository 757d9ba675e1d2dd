"""``hier-intent compare-inference`` end to end on a tiny simulated set, and its bad-input errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hier_intent.cli import main

SEED = 4242


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from hier_intent.airports import load_airport
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.io import write_dataset
    from hier_intent.simulator.core import simulate_dataset

    d = tmp_path_factory.mktemp("ci")
    ds = simulate_dataset(load_airport("thesis"), 2, 2, np.random.default_rng(SEED))
    write_dataset(d / "data", ds.reports, ds.truth, {**ds.meta, "airport": "thesis"})
    model = d / "model.json"
    faa_pattern_model("thesis").save(model)
    return d, model


def test_cli_end_to_end(tiny, capsys):
    d, model = tiny
    out = d / "out"
    rc = main(["compare-inference", "--model", str(model), "--data", str(d / "data"), "--out", str(out),
               "--particles", "20,200", "--svi-steps", "3", "--no-classifier", "--seed", "3", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "compared inference on" in cap.out
    assert "1/5" not in cap.err  # stage messages are logged at INFO: --quiet shows warnings only
    m = json.loads((out / "metrics.json").read_text())
    tv = m["tv_to_exact"]
    for k in ("smc_20", "smc_200", "smc_100", "smc_1000", "svi", "deterministic", "smc_rb_200", "smc_pyro_200"):
        assert 0.0 <= tv[k] <= 1.0  # smc_100 and smc_1000 (the contract's keys) whatever --particles says
    assert tv["smc_200"] < 0.1
    # every engine's marginals are present and finite, and "mean" is the mean of the four (event-weighted
    # means of a linear quantity)
    for k, v in m["tv_to_exact_by_marginal"].items():
        parts = [v[p] for p in ("behavior", "previous", "next", "goal")]
        assert all(np.isfinite(parts)) and all(0.0 <= p <= 1.0 for p in parts), k
        assert v["mean"] == pytest.approx(np.mean(parts), abs=1e-12) and v["mean"] == tv[k]
    # SMC is consistent: its Monte Carlo error falls with the particle count. The Rao–Blackwellised
    # estimate is the floor both share (measured here: 0.0037 at every N, the histogram 0.0094 at 10 and
    # 0.0039 at 1,000 particles); the histogram's excess over it must shrink at least twofold from 10 to
    # 1,000 particles (N^-1/2 predicts tenfold), and Rao–Blackwellising never does worse (+1e-3 MC slack)
    c = m["tv_vs_particles"]
    assert c["particles"][0] == 10 and c["particles"][-1] == 1000
    floor = min(c["rao-blackwell"])
    assert c["histogram"][-1] - floor <= 0.5 * (c["histogram"][0] - floor)
    assert all(rb <= h + 1e-3 for rb, h in zip(c["rao-blackwell"], c["histogram"]))
    # two implementations of one filter (numpy vectorised vs pyro.infer.SMCFilter) agree at N = 200
    assert abs(tv["smc_pyro_200"] - tv["smc_200"]) <= 0.01
    us = m["us_per_update"]
    for k in ("exact", "exact_single", "smc_vectorised_200", "smc_rb_200", "smc_pyro_200", "svi", "deterministic",
              "deterministic_per_event", "estimator_per_report"):
        assert np.isfinite(us[k]) and us[k] > 0, k
    assert "classifier_tpr_at_fpr_0.05" not in m and "--no-classifier" in m["classifier_note"]
    ga = m["goal_accuracy"]
    assert set(ga) >= {"exact", "smc_20", "smc_200", "svi", "deterministic"}
    assert all(0.0 <= v["accuracy"] <= 1.0 for v in ga.values())
    for k, v in ga.items():  # all events = full-stop events ∪ the others: a convex combination of the two
        lo, hi = sorted(x for x in (v["accuracy_full_stop"], v["accuracy_none"]) if x is not None)
        assert lo - 1e-12 <= v["accuracy"] <= hi + 1e-12, k
    # an engine within 0.01 TV of exact has (nearly) exact's argmax goal: accuracy within 0.1
    for k in ("smc_20", "smc_200"):
        assert tv[k] < 0.01 and abs(ga[k]["accuracy"] - ga["exact"]["accuracy"]) <= 0.1, k
    cnt = m["counts"]
    assert cnt["flights"] == 4 and 1 <= cnt["flights_with_events"] <= cnt["flights"] <= cnt["events"]
    assert cnt["reports"] > cnt["events"]
    for f in ("tv_vs_particles.png", "goal_accuracy.png", "cost_per_update.png"):
        assert (out / "figures" / f).stat().st_size > 1000
    rep = (out / "report.md").read_text()
    assert "| smc_200 |" in rep and "Goal accuracy" in rep
    # with a context prior (issue #16): every engine against exact inference with context
    tc = m["tv_to_exact_context"]
    assert set(tc) == {"smc_20", "smc_rb_20", "smc_200", "smc_rb_200", "svi", "deterministic"}
    assert all(0.0 <= v <= 1.0 for v in tc.values())
    assert tc["smc_rb_200"] < 0.02 and tc["smc_200"] < 0.05  # measured 0.0067 and 0.0074
    assert m["context"]["tv_exact_context_vs_none"]["mean"] > 0.005  # the prior moves exact (measured 0.012)
    assert "With a context prior" in rep


def test_cli_bad_input(tiny, capsys, tmp_path):
    d, model = tiny
    base = ["compare-inference", "--out", str(tmp_path / "o"), "--quiet", "--no-classifier"]
    cases = [
        (["--model", str(tmp_path / "missing.json"), "--data", str(d / "data")], "no such model file"),
        (["--model", str(model), "--data", str(tmp_path / "nowhere")], "no such file or directory"),
        (["--model", str(model), "--data", str(d / "data"), "--particles", "10,x"], "--particles"),
        (["--model", str(model), "--data", str(d / "data"), "--guide", "amortised"], "--guide"),
        (["--model", str(model), "--data", str(d / "data"), "--max-flights", "0"], "--max-flights"),
    ]
    wrong = tmp_path / "v2.json"
    payload = json.loads(model.read_text())
    payload["version"] = 2
    wrong.write_text(json.dumps(payload))
    cases.append((["--model", str(wrong), "--data", str(d / "data")], "version 2 is not supported"))
    for args, msg in cases:
        rc = main(base + args)
        err = capsys.readouterr().err.strip()
        assert rc == 2, args
        assert msg in err and len(err.splitlines()) == 1, err


def test_goal_classes_mapping():
    from hier_intent.dbn import DBNParameters
    from hier_intent.faa_pattern import faa_pattern_model
    from hier_intent.learning.experiments.compare_inference import goal_classes, parse_particles

    params = DBNParameters.from_navigation_model(faa_pattern_model("thesis"))
    classes, M = goal_classes(params, ["27", None])
    assert classes == ["09", "27", "none"]
    np.testing.assert_array_equal(M.sum(axis=1), 1.0)
    names = params.goal_names
    assert M[names.index("threshold_27"), 1] == 1.0
    assert M[names.index("none"), 2] == 1.0
    assert all(M[i, 2] == 1.0 for i, n in enumerate(names) if not n.startswith("threshold_"))
    assert parse_particles("1000,100,100") == (100, 1000)


@pytest.mark.slow
def test_cli_classifier_keys(tiny, capsys):
    """The classifier comparison (hier_intent.learning.pyro_behavior) fills the contract's keys (~20 s idle: slow)."""
    d, model = tiny
    out = d / "out_cls"
    rc = main(["compare-inference", "--model", str(model), "--data", str(d / "data"), "--out", str(out),
               "--particles", "20", "--svi-steps", "2", "--no-pyro-smc", "--seed", "5", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    m = json.loads((out / "metrics.json").read_text())
    c = m["classifier_tpr_at_fpr_0.05"]
    assert set(c) == {"pyro", "threshold"}
    assert all(0.0 <= v <= 1.0 for v in c.values())
    assert "halves of --data" in m["classifier_split"]


def test_stage_messages_are_logged(tiny, capsys, tmp_path):
    """Without --quiet the stages go to stderr through the dispatcher's logging (logger hier_intent.*)."""
    d, model = tiny
    rc = main(["compare-inference", "--model", str(model), "--data", str(d / "data"), "--out", str(tmp_path / "o"),
               "--max-flights", "1", "--particles", "5", "--svi-steps", "1", "--no-classifier", "--no-pyro-smc"])
    err = capsys.readouterr().err
    assert rc == 0, err
    for stage in ("1/5 estimator", "2/5 exact engine", "3/5 SMC", "4/5 SVI", "5/5 deterministic engine"):
        assert f"[hier-intent] {stage}" in err, stage
