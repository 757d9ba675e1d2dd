"""Property tests of validation and the readers (issue #17 item 7): random tables and random
bytes give a valid table or a clean :class:`~hier_intent.io.DataValidationError`, never anything else.

Example counts are small (the default run stays fast); ``fuzz/fuzz_readers.py`` is the atheris
harness for long runs (docs/safety.md).
"""

import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hier_intent.io import (
    DataValidationError,
    read_reports,
    read_trajair,
    validate_reports,
    write_reports,
)

#: Examples per property: 40 by default, drawn from a fixed seed (``derandomize``) so that the
#: default run is the same every time; ``HIER_INTENT_FUZZ_EXAMPLES=2000`` explores new random ones.
_EXPLORE = "HIER_INTENT_FUZZ_EXAMPLES" in os.environ
SETTINGS = settings(max_examples=int(os.environ.get("HIER_INTENT_FUZZ_EXAMPLES", "40")), deadline=None,
                    derandomize=not _EXPLORE, suppress_health_check=[HealthCheck.too_slow])

#: Found by exploration: every time infinite (``inf − inf`` in the diagnosis of an empty result).
ALL_INF_TIMES = pd.DataFrame({"flight_id": ["a", "a"], "t": [np.inf, np.inf], "east_m": [0.0, 0.0],
                              "north_m": [0.0, 0.0], "alt_m": [0.0, 0.0], "v_east_mps": [0.0, 0.0],
                              "v_north_mps": [0.0, 0.0]})

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.floats(-5e4, 5e4), st.sampled_from([0.0, 1.0, -1.0, 1e12]))
ids = st.sampled_from(["a", "b", "c#1", "", None, 7, 2.5])


@st.composite
def report_tables(draw):
    n = draw(st.integers(0, 25))
    col = lambda s: draw(st.lists(s, min_size=n, max_size=n))  # noqa: E731
    t = col(st.one_of(st.floats(0, 60), floats))
    return pd.DataFrame({"flight_id": pd.Series(col(ids), dtype=object), "t": np.asarray(t, float),
                         "east_m": np.asarray(col(floats), float), "north_m": np.asarray(col(floats), float),
                         "alt_m": np.asarray(col(floats), float), "v_east_mps": np.asarray(col(floats), float),
                         "v_north_mps": np.asarray(col(floats), float)})


def _check_clean(out: pd.DataFrame, rep) -> None:
    """The invariants of a validated table."""
    assert rep.n_rows_out == len(out) and rep.n_rows_out <= rep.n_rows_in
    assert all(isinstance(f, str) for f in out["flight_id"])
    for c in ("east_m", "north_m", "alt_m"):
        assert np.isfinite(out[c].to_numpy(float)).all()
    t = out["t"].to_numpy(float)
    assert np.isfinite(t).all()
    ve, vn = out["v_east_mps"].to_numpy(float), out["v_north_mps"].to_numpy(float)
    assert (np.isfinite(ve) == np.isfinite(vn)).all()  # both or neither
    for _, g in out.groupby("flight_id", sort=False):
        assert len(g) >= 2 and (np.diff(g["t"].to_numpy(float)) > 0).all()
        assert (np.diff(g["t"].to_numpy(float)) <= 30.0).all()
    assert rep.n_rows_out > 0 or rep.n_rows_in == 0 or rep.diagnosis


@SETTINGS
@given(report_tables())
@example(ALL_INF_TIMES)
def test_validate_reports_gives_a_clean_table_or_a_clean_error(df):
    try:
        out, rep = validate_reports(df, airport="thesis")
    except DataValidationError:
        return
    _check_clean(out, rep)


@SETTINGS
@given(report_tables())
def test_reports_file_round_trip(df):
    """Any table the writer accepts reads back as a clean table or a clean error."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "r.parquet"
        try:
            write_reports(df, p, airport="thesis")
            out = read_reports(p)
        except DataValidationError:
            return
        _check_clean(out, out.attrs["validation"])


@SETTINGS
@given(st.binary(max_size=3000))
def test_random_bytes_as_a_reports_file(data):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "r.parquet"
        p.write_bytes(data)
        try:
            out = read_reports(p)
        except DataValidationError as exc:
            assert str(p) in str(exc)
            return
        _check_clean(out, out.attrs["validation"])


trajair_text = st.lists(st.sampled_from(list("0123456789 .-e\n") + ["nan", "inf", "\t", "x"]), max_size=200).map("".join)
trajair_row = st.tuples(st.integers(0, 400), st.integers(0, 3), *[st.floats(-3, 3, allow_nan=False)] * 3,
                        st.floats(-10, 10), st.floats(-10, 10))


@SETTINGS
@given(st.one_of(st.binary(max_size=400), trajair_text,
                 st.lists(trajair_row, max_size=40).map(
                     lambda rows: "\n".join(" ".join(f"{v:.6g}" for v in r) for r in rows))))
def test_random_trajair_files(content):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "train" / "3_1_fled.txt"
        f.parent.mkdir()
        f.write_bytes(content if isinstance(content, bytes) else content.encode())
        try:
            out = read_trajair(d)
        except DataValidationError as exc:
            assert str(d) in str(exc)  # the error names the file or directory
            return
        _check_clean(out, out.attrs["validation"])
