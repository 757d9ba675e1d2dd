"""Receiver formats (hier_intent.sources), OpenSky / pyopensky / traffic tables (hier_intent.io.read_opensky)
and the map-ready export (hier_intent.geo), on the fixtures of tests/data/live (make_fixtures.py there)."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hier_intent.airports import load_airport
from hier_intent.geo import add_geo_columns, geojson_collection, prediction_records, write_geojson, write_jsonl
from hier_intent.io import DataValidationError, read_opensky
from hier_intent.sources import (BEAST_HZ, ModeSDecoder, Observation, ReportAssembler, adsb_position, adsb_velocity,
                                 avr_messages, beast_frame, beast_frames, parse_sbs_line, read_aircraft_json, read_avr,
                                 read_beast, read_sbs, read_trace_json, sbs_line)
from hier_intent.units import FT, KT, m_to_ft, utc_iso, utc_seconds

LIVE = Path(__file__).parent / "data" / "live"
sys.path.insert(0, str(LIVE))
from make_fixtures import START, fixture_reports  # noqa: E402

AP = load_airport("KBTP")


@pytest.fixture(scope="module")
def truth():
    """The reports the fixtures were written from (velocity from centred differences)."""
    return fixture_reports()


def _match(df, truth):
    """Rows of ``df`` and ``truth`` paired on (icao24, t); both sorted so."""
    a = df.sort_values(["icao24", "t"]).reset_index(drop=True)
    b = truth.sort_values(["icao24", "t"]).reset_index(drop=True)
    assert len(a) == len(b) and (a["icao24"].to_numpy() == b["icao24"].to_numpy()).all()
    assert np.array_equal(a["t"].to_numpy(float), b["t"].to_numpy(float))
    return a, b


# ------------------------------------------------------------------------------- SBS-1


def test_sbs_fixture_reads_back_the_tracks_to_its_quantization(truth):
    df = read_sbs(LIVE / "kbtp.sbs", "KBTP", validate=False)
    a, b = _match(df, truth)
    assert np.abs(np.hypot(a["east_m"] - b["east_m"], a["north_m"] - b["north_m"])).max() < 0.15  # 6 decimals
    assert np.abs(a["alt_m"] - b["alt_m"]).max() <= 0.5 * FT + 1e-9  # whole feet
    assert np.abs(a["v_east_mps"] - b["v_east_mps"]).max() < 0.1 * KT * 2  # 0.1 kt and 0.1° steps
    assert np.abs(a["v_north_mps"] - b["v_north_mps"]).max() < 0.1 * KT * 2
    assert set(df.loc[df["icao24"] == "a08937", "callsign"]) == {"N421CS"}
    assert df.attrs["assembly"]["messages"] == 162  # 160 MSG,4 / MSG,3 + MSG,1 + MSG,8; STA skipped


def test_sbs_line_fields_and_bad_lines():
    o = parse_sbs_line("MSG,3,1,1,A1B2C3,1,2026/12/20,12:00:01.250,2026/12/20,12:00:01.250,,2250,,,40.777,-79.949,,,0,0,0,0")
    assert o.icao24 == "a1b2c3" and o.t == pytest.approx(START + 1.25) and o.alt_ft == 2250 and not o.on_ground
    assert np.isnan(o.gs_kt) and (o.lat, o.lon) == (40.777, -79.949)
    local = parse_sbs_line("MSG,3,1,1,A1B2C3,1,2026/12/20,07:00:01.250,,,,2250,,,40.777,-79.949,,,0,0,0,0",
                           utc_offset_s=-5 * 3600.0)  # a receiver on US Eastern time
    assert local.t == pytest.approx(o.t)
    assert parse_sbs_line("STA,,1,1,A1B2C3,1,2026/12/20,12:00:01.250") is None
    with pytest.raises(ValueError, match="unreadable SBS line"):
        parse_sbs_line("MSG,3,1,1,A1B2C3,1,2026/12/20,noon,,,,2250,,,40.777,-79.949,,,0,0,0,0")
    with pytest.raises(FileNotFoundError):
        read_sbs("no_such_file.sbs", "KBTP")
    back = parse_sbs_line(sbs_line(o, 3))
    assert (back.icao24, back.t, back.alt_ft, back.lat, back.lon) == (o.icao24, o.t, o.alt_ft, o.lat, o.lon)


def test_late_out_of_order_and_duplicate_messages(truth):
    lines = (LIVE / "kbtp.sbs").read_text().splitlines(keepends=True)[3:]
    clean = read_sbs(lines, "KBTP", validate=False)
    rng = np.random.default_rng(0)
    pairs = [lines[i:i + 2] for i in range(0, len(lines), 2)]  # (MSG,4, MSG,3) of one report
    key = np.arange(len(pairs)) + rng.uniform(0.0, 6.0, len(pairs))  # up to ~3 s late at 2 reports/s
    shuffled = [ln for k in np.argsort(key) for ln in pairs[k]]
    dup = rng.choice(len(shuffled), 30, replace=False)
    noisy = list(shuffled)
    for k in sorted(dup, reverse=True):
        noisy.insert(k + 1, shuffled[k])
    held = read_sbs(noisy, "KBTP", validate=False, reorder_s=5.0)
    cols = ["flight_id", "t", "east_m", "north_m", "alt_m"]
    pd.testing.assert_frame_equal(held[cols], clean[cols])
    assert held.attrs["assembly"]["duplicate"] > 0
    at_once = read_sbs(noisy, "KBTP", validate=False)  # no hold: late reports are dropped, counted
    c = at_once.attrs["assembly"]
    assert c["late"] > 0 and c["reports"] + c["late"] + c["duplicate"] == held.attrs["assembly"]["reports"] + \
        held.attrs["assembly"]["duplicate"]
    for _, g in at_once.groupby("flight_id"):
        assert np.all(np.diff(g["t"].to_numpy()) > 0)
    assert set(map(tuple, at_once[["flight_id", "t"]].to_numpy())) <= set(map(tuple, clean[["flight_id", "t"]].to_numpy()))


def test_silence_starts_a_new_track_and_ground_reports_are_dropped():
    asm = ReportAssembler("KBTP", new_track_after_s=60.0)
    for t in (0.0, 1.0, 100.0, 101.0):
        asm.add(Observation("abc123", START + t, 40.78, -79.95, 2000.0))
    asm.add(Observation("abc123", START + 102.0, 40.78, -79.95, on_ground=True))
    asm.add(Observation("def456", START + 102.0, 40.78, -79.95))  # no altitude yet
    out = asm.release(flush=True)
    assert [r[0] for r in out] == ["abc123", "abc123", "abc123#1", "abc123#1"]
    assert [r[9] for r in out] == [True, False, True, False]
    assert asm.counts["on_ground"] == 1 and asm.counts["no_altitude"] == 1


# ------------------------------------------------------------------------------- raw Mode S


def test_pymodes_decodes_public_test_messages():
    """Messages from the literature ("The 1090 MHz Riddle"), decoded by pyModeS with a reference."""
    dec = ModeSDecoder(None, reference=(52.258, 3.919))
    pos = dec.decode("8D40621D58C382D690C8AC2863A7", 1.0)
    assert pos.icao24 == "40621d" and pos.alt_ft == 38000
    assert pos.lat == pytest.approx(52.2572, abs=1e-4) and pos.lon == pytest.approx(3.9194, abs=1e-4)
    vel = dec.decode("8D485020994409940838175B284F", 2.0)
    assert (vel.gs_kt, vel.vr_fpm) == (159, -832) and vel.track_deg == pytest.approx(182.88, abs=0.01)
    ident = dec.decode("8D4840D6202CC371C32CE0576098", 3.0)
    assert ident.callsign == "KLM1023"
    assert dec.decode("8D40621D58C382D690C8AC2863A8", 4.0) is None and dec.counts["crc_fail"] == 1


def test_encoders_round_trip_through_pymodes():
    rng = np.random.default_rng(1)
    dec = ModeSDecoder(AP)
    e, n = rng.uniform(-60e3, 60e3, (2, 50))
    lat, lon, _ = AP.frame.to_geodetic(e, n)
    alt = rng.uniform(0.0, 17000.0, 50)
    for k in range(50):
        p = dec.decode(adsb_position("a1b2c3", lat[k], lon[k], alt[k], bool(k % 2)), 0.0)
        east, north, _ = AP.frame.to_enu(p.lat, p.lon)
        assert np.hypot(east - e[k], north - n[k]) < 6.0  # CPR: 2^-17 of a zone, ~5 m
        assert abs(p.alt_ft - alt[k]) <= 12.5
    gs, trk, vr = rng.uniform(40, 250, 50), rng.uniform(0, 360, 50), rng.uniform(-2000, 2000, 50)
    for k in range(50):
        v = dec.decode(adsb_velocity("a1b2c3", gs[k], trk[k], vr[k]), 0.0)
        ve, vn = gs[k] * np.sin(np.radians(trk[k])), gs[k] * np.cos(np.radians(trk[k]))
        ve2, vn2 = v.gs_kt * np.sin(np.radians(v.track_deg)), v.gs_kt * np.cos(np.radians(v.track_deg))
        # 1-kt components (≤ 0.71 kt) and pyModeS's ground speed cut to whole knots (< 1 kt)
        assert np.hypot(ve - ve2, vn - vn2) < 1.71 and abs(v.vr_fpm - vr[k]) <= 32.0


def test_beast_framing_escapes_and_streams_in_any_chunks():
    msgs = [adsb_position("1a1a1a", 40.78, -79.95, 2000.0, False), adsb_velocity("a1b2c3", 90.0, 10.0, 0.0),
            "5D1A2B3C1A1A1A"]  # a short (DF11) frame with escaped bytes
    stream = b"junk" + b"".join(beast_frame(m, 0x1A1A1A1A1A + k) for k, m in enumerate(msgs))
    whole, rest = beast_frames(stream)
    assert [(f[1], f[2].hex().upper()) for f in whole] == [(0x1A1A1A1A1A + k, m) for k, m in enumerate(msgs)]
    assert rest == b""
    for cut in range(1, len(stream)):
        a, r = beast_frames(stream[:cut])
        b, r2 = beast_frames(r + stream[cut:])
        assert a + b == whole and r2 == b""


def test_beast_and_avr_fixtures_decode_to_the_tracks(truth):
    beast = read_beast(LIVE / "kbtp.beast", "KBTP", epoch=START, validate=False)
    avr = read_avr(LIVE / "kbtp.avr", "KBTP", epoch=START, validate=False)
    cols = ["flight_id", "t", "east_m", "north_m", "alt_m", "v_east_mps", "v_north_mps"]
    pd.testing.assert_frame_equal(beast[cols], avr[cols])
    a, b = _match(beast, truth)
    assert np.hypot(a["east_m"] - b["east_m"], a["north_m"] - b["north_m"]).max() < 6.0
    assert np.abs(a["alt_m"] - b["alt_m"]).max() <= 12.5 * FT + 1e-9
    # the velocity's quantization, as in test_encoders_round_trip_through_pymodes
    assert np.hypot(a["v_east_mps"] - b["v_east_mps"], a["v_north_mps"] - b["v_north_mps"]).max() < 1.71 * KT
    assert beast.attrs["decoding"]["used"] == 160 and avr_messages("*8D4840D6202CC371C32CE0576098;")[1] is None
    assert BEAST_HZ == 12e6


# ------------------------------------------------------------------------------- readsb JSON


def test_aircraft_json_snapshots_and_trace_files(truth):
    snaps = read_aircraft_json(LIVE / "aircraft", "KBTP", validate=False)
    assert len(snaps) == 6 and set(snaps["icao24"]) == {"a08937", "a0b7f4"}  # TIS-B entry without position skipped
    tb = truth.set_index(["icao24", "t"])
    for _, r in snaps.iterrows():
        ref = tb.loc[(r["icao24"], r["t"])]
        assert np.hypot(r["east_m"] - ref["east_m"], r["north_m"] - ref["north_m"]) < 0.15
    assert set(snaps.loc[snaps["icao24"] == "a08937", "callsign"]) == {"N421CS"}
    tr = read_trace_json(LIVE / "trace_full_a08937.json", "KBTP", validate=False)
    one = truth[truth["icao24"] == "a08937"]
    assert len(tr) == len(one) - 1  # the stale point is skipped
    assert set(tr["t"]) == set(one["t"]) - {one["t"].iloc[5]}
    with pytest.raises(ValueError, match="'now' and 'aircraft'"):
        from hier_intent.sources import aircraft_json_observations
        aircraft_json_observations({"aircraft": []})


# ------------------------------------------------------------------------------- OpenSky, pyopensky, traffic


def _states():
    return pd.read_csv(LIVE / "opensky_states.csv")


def _traffic_convention(sv):
    """State vectors in the traffic library's names and units (ft, kt, ft/min), as traffic converts them."""
    return pd.DataFrame({"timestamp": pd.to_datetime(sv["time"], unit="s", utc=True), "icao24": sv["icao24"],
                         "latitude": sv["lat"], "longitude": sv["lon"], "altitude": m_to_ft(sv["baroaltitude"]),
                         "groundspeed": sv["velocity"] / KT, "track": sv["heading"],
                         "vertical_rate": sv["vertrate"] / (FT / 60.0), "callsign": sv["callsign"],
                         "onground": sv["onground"]})


def test_state_vectors_are_read_in_si(truth):
    df = read_opensky(_states(), "KBTP", validate=False)
    assert df.attrs["source"] == "opensky_state_vectors" and df.attrs["units"] == "si"
    t = truth.assign(t=np.floor(truth["t"]))
    a, b = _match(df.assign(icao24=df["flight_id"]), t)
    assert np.hypot(a["east_m"] - b["east_m"], a["north_m"] - b["north_m"]).max() < 1e-3
    assert np.abs(a["alt_m"] - b["alt_m"]).max() < 0.5 * FT + 1e-9
    assert np.abs(a["v_up_mps"] - b["v_up_mps"]).max() < 1e-6 + 0.5 * FT / 60
    with pytest.raises(DataValidationError, match="pass units='si'"):
        read_opensky(_states(), "KBTP", units="ft_kt")


def test_traffic_convention_units_check_names_the_argument():
    sv = _states()
    si = read_opensky(sv, "KBTP", validate=False)
    ft = read_opensky(_traffic_convention(sv), "KBTP", validate=False)
    assert np.allclose(ft["alt_m"], si["alt_m"]) and np.allclose(ft["v_east_mps"], si["v_east_mps"])
    wrong = _traffic_convention(sv).assign(altitude=sv["baroaltitude"], groundspeed=sv["velocity"])  # SI under ft/kt names
    with pytest.raises(DataValidationError, match="pass units='si'"):
        read_opensky(wrong, "KBTP")
    ok = read_opensky(wrong.assign(vertical_rate=sv["vertrate"]), "KBTP", units="si", validate=False)
    assert np.allclose(ok["alt_m"], si["alt_m"]) and np.allclose(ok["v_north_mps"], si["v_north_mps"])
    fast = _traffic_convention(sv).assign(altitude=m_to_ft(sv["baroaltitude"]) + 5000.0,
                                          groundspeed=sv["velocity"])  # m/s read as knots
    with pytest.raises(DataValidationError, match="ground speeds read as ft_kt are 0.5"):
        read_opensky(fast, "KBTP")


def test_pyopensky_frame_with_its_schema_columns():
    if importlib.util.find_spec("pyopensky") is None:
        pytest.skip("pyopensky not installed")
    from pyopensky.schema import StateVectorsData4

    sv = _states()
    names = [c.name for c in StateVectorsData4.__table__.columns]
    frame = sv[names].assign(time=pd.to_datetime(sv["time"], unit="s", utc=True))  # Trino.history gives datetimes
    df = read_opensky(frame, "KBTP", validate=False)
    pd.testing.assert_frame_equal(df[["t", "east_m", "alt_m"]], read_opensky(sv, "KBTP", validate=False)[["t", "east_m", "alt_m"]])


def _traffic_classes():
    """traffic's Traffic and Flight; with pandas ≥ 3, traffic 2.13 does not import (it needs
    pandas.core.internals.blocks.DatetimeTZBlock), so stand-ins of the same module and ``.data``."""
    try:
        from traffic.core import Flight, Traffic
        return Traffic, Flight, True
    except ImportError:
        mk = lambda name: type(name, (), {"__init__": lambda self, d: setattr(self, "data", d),  # noqa: E731
                                          "__module__": f"traffic.core.{name.lower()}"})
        return mk("Traffic"), mk("Flight"), False


def test_traffic_objects_are_read_through_their_data():
    Traffic, Flight, real = _traffic_classes()
    data = _traffic_convention(_states())
    a = read_opensky(Traffic(data), "KBTP", validate=False)
    b = read_opensky(data, "KBTP", validate=False)
    pd.testing.assert_frame_equal(a, b)
    one = data[data["icao24"] == "a08937"].reset_index(drop=True)
    f = read_opensky(Flight(one), "KBTP", validate=False)
    assert set(f["flight_id"]) == {"a08937"} and len(f) == 40
    with pytest.raises(DataValidationError, match="Traffic / Flight"):
        read_opensky(object(), "KBTP")


# ------------------------------------------------------------------------------- geo export


def test_geo_columns_and_records_round_trip(tmp_path):
    e, n = np.array([0.0, 1500.0, -800.0]), np.array([0.0, -400.0, 2500.0])
    alt = np.array([0.0, 300.0, np.nan])
    pred = pd.DataFrame({"flight_id": ["a1b2c3", "a1b2c3", "a1b2c3#1"], "t": START + np.array([0.0, 0.0, 5.0]),
                         "path": [0, 0, 0], "lookahead_s": [10.0, 20.0, 10.0], "east_m": e, "north_m": n,
                         "alt_m": alt, "path_probability": [0.7, 0.7, 1.0], "behavior": "complying",
                         "p_thresh": 0.1, "q1_best": 0.3, "path_states": ["a>threshold_26", "a>threshold_26", ""],
                         "path_continuation": "", "source": "intent"})
    g = add_geo_columns(pred, AP)
    east, north, _ = AP.frame.to_enu(g["lat"], g["lon"])
    assert np.allclose(east, e, atol=1e-6) and np.allclose(north, n, atol=1e-6)
    assert np.allclose(g["alt_ft"], (alt + AP.elevation_m) / FT, equal_nan=True)
    assert g["time_utc"].iloc[2] == "2026-12-20T12:00:05.000Z"
    recs = prediction_records(pred, AP, goal_names=["threshold_26"])
    assert [(r["icao24"], r["flight_id"], r["goal"]) for r in recs] == [("a1b2c3", "a1b2c3", "threshold_26"),
                                                                        ("a1b2c3", "a1b2c3#1", None)]
    assert [p["lookahead_s"] for p in recs[0]["paths"][0]["points"]] == [10.0, 20.0]
    assert recs[1]["alt_ft"] is None and recs[0]["p_complying"] == 1.0
    write_jsonl(recs, tmp_path / "p.jsonl")
    back = [json.loads(ln) for ln in (tmp_path / "p.jsonl").read_text().splitlines()]
    assert back == recs
    gj = geojson_collection(recs)
    kinds = [f["geometry"]["type"] for f in gj["features"]]
    assert kinds == ["Point", "LineString", "Point", "LineString"]
    assert gj["features"][0]["geometry"]["coordinates"][:2] == [recs[0]["lon"], recs[0]["lat"]]
    write_geojson(recs, tmp_path / "p.geojson")
    assert json.loads((tmp_path / "p.geojson").read_text())["type"] == "FeatureCollection"


def test_utc_iso_round_trip():
    t = START + np.array([0.0, 0.25, 86399.999])
    s = utc_iso(t)
    assert s[0] == "2026-12-20T12:00:00.000Z" and np.allclose(utc_seconds(s), t, atol=5e-4)
    assert utc_seconds(["2026-12-20T07:00:00-05:00"])[0] == START
