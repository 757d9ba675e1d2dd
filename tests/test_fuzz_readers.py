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
import pytest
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


# ------------------------------------------------------------------ the receiver and OpenSky readers
sbs_text = st.lists(st.one_of(
    st.sampled_from(["MSG,3,1,1,A1B2C3,1,2026/12/20,14:00:00.000,2026/12/20,14:00:00.000,,1200,,,40.77,-79.95,,,0,0,0,0",
                     "MSG,4,1,1,A1B2C3,1,2026/12/20,14:00:01.000,2026/12/20,14:00:01.000,,,90,270,,,0,,,,,",
                     "MSG,1,,,,,,,,", "", "garbage", "MSG,3,1,1,ZZZZZZ,1,2026/13/40,25:61:00,,,,x,,,y,z"]),
    st.text(alphabet="MSG,0123456789./:-ABCDEF \t", max_size=80)), max_size=30).map("\n".join)
RECEIVER_READERS = {"sbs": ("feed.sbs", "read_sbs"), "aircraft_json": ("aircraft.json", "read_aircraft_json"),
                    "trace_json": ("trace.json", "read_trace_json"), "beast": ("feed.beast", "read_beast"),
                    "avr": ("feed.avr", "read_avr")}


@pytest.mark.parametrize("kind", sorted(RECEIVER_READERS))
@settings(SETTINGS, max_examples=max(10, SETTINGS.max_examples // 3))  # 5 readers: a third of the examples each
@given(data=st.one_of(st.binary(max_size=600), sbs_text.map(str.encode),
                      st.sampled_from([b"{}", b"[]", b'{"aircraft": [{"hex": "a1b2c3", "lat": 40.7}]}',
                                       b'{"icao": "a1b2c3", "timestamp": 1e9, "trace": [[0, 40.7, -79.9, 1200]]}',
                                       b"*8D4840D6202CC371C32CE0576098;\n", b"\x1a\x33" + bytes(14)])))
def test_random_bytes_to_the_receiver_readers(kind, data):
    """SBS-1, readsb JSON, Beast and AVR readers: a clean table or a clean error naming the file."""
    from hier_intent import sources

    name, fn = RECEIVER_READERS[kind]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_bytes(data)
        try:
            out = getattr(sources, fn)(p, "KBTP")
        except ValueError as exc:  # DataValidationError or a ValueError naming the file: one line on the CLI
            assert str(p) in str(exc), str(exc)
            return
        _check_clean(out, out.attrs["validation"])

