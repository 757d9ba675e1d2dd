import json

import numpy as np
import pytest

from hier_intent import airports as ap
from hier_intent.units import DEG, FT, NM


def test_thesis_airport_geometry():
    a = ap.load_airport("thesis")
    ends = {e.name: e for e in a.runway_ends}
    assert set(ends) == {"09", "27"}
    assert np.allclose(ends["09"].threshold, [-3000 * FT, 0.0])
    assert ends["09"].heading == pytest.approx(90 * DEG)
    assert ends["27"].heading == pytest.approx(270 * DEG)
    assert ends["09"].length == pytest.approx(6000 * FT)
    assert a.pattern_altitude_m == pytest.approx(1000 * FT)
    assert a.airspace_radius_m == pytest.approx(10 * NM) and a.airspace_ceiling_m == pytest.approx(6000 * FT)
    # Left traffic landing east (09): downwind is north of the runway; landing west (27): south.
    assert ends["09"].pattern_normal == pytest.approx([0.0, 1.0], abs=1e-12)
    assert ends["27"].pattern_normal == pytest.approx([0.0, -1.0], abs=1e-12)
    pts = ends["09"].pattern_points(a.pattern_offset_m, a.pattern_altitude_m)
    assert pts["downwind_mid"][1] > 0 and pts["downwind_mid"][2] == pytest.approx(a.pattern_altitude_m)
    assert pts["final_turn"][0] < ends["09"].threshold[0]


def test_kbtp_thresholds_match_trajair_readme():
    a = ap.load_airport("KBTP")
    e08, e26 = a.runway_end("08"), a.runway_end("26")
    # TrajAir README: the runway 26 threshold is 1.458 km from the 08 threshold.
    assert np.linalg.norm(e26.threshold - e08.threshold) == pytest.approx(1458.0, abs=5.0)
    assert e08.heading / DEG == pytest.approx(71.9, abs=0.5)
    assert a.elevation_m == pytest.approx(1248 * FT)
    lat, lon, _ = a.frame.to_geodetic(*e08.threshold)
    assert (float(lat), float(lon)) == (pytest.approx(40.774548, abs=1e-7), pytest.approx(-79.959237, abs=1e-7))


def test_every_airport_loads_with_goals():
    for name in ap.airport_names():
        a = ap.load_airport(name)
        goals = a.goal_states()
        assert len(goals) == 2 * len(a.runway_ends)
        assert {g.kind for g in goals} == {"threshold", "pattern_entry"}
        for e in a.runway_ends:
            assert a.inside_airspace(*e.threshold, 0.0)


def test_runway_from_wind_lands_into_the_wind():
    a = ap.load_airport("thesis")
    assert a.runway_for_wind(-5.0, 0.0).name == "09"  # air moving west: wind from the east, land east
    assert a.runway_for_wind(5.0, 1.0).name == "27"
    k = ap.load_airport("KBTP")
    assert k.runway_for_wind(-4.0, -1.0).name == "08"
    assert k.runway_for_wind(4.0, 1.0).name == "26"


def test_unknown_airport_is_a_clear_error():
    with pytest.raises(KeyError, match="known airports"):
        ap.load_airport("KXYZ")


def test_wrong_file_version_is_rejected():
    raw = json.loads((ap.resources.files("hier_intent") / "data/airports.json").read_text())
    assert ap.check_airports_file(raw) is raw
    with pytest.raises(ValueError, match="version 99"):
        ap.check_airports_file({**raw, "version": 99})
    with pytest.raises(ValueError, match="format"):
        ap.check_airports_file({**raw, "format": "something-else"})
