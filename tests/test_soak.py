"""Soak test of the streaming tracker under faults (issue #17 item 7).

A seeded fleet of synthetic aircraft (1-Hz reports, straight legs and standard-rate turns near the
thesis airport, each aircraft present for a few minutes) is fed second by second to an
:class:`~hier_intent.inference.tracker.IntentTracker`, once clean and once with faults injected
into a fifth of the aircraft: NaN values, duplicated reports, reordered reports, gaps, clock jumps
(t + 10⁶ s and t = 10¹²), 30-km outliers and an id shared by two aircraft. Checks: no exception;
every output of the untouched aircraft is bit-identical to the clean run (batching with faulty
aircraft changes nothing); the slots stay bounded while aircraft come and go
(:meth:`IntentTracker.evict_stale` every minute).

The default run is short (50 aircraft, 5 simulated minutes); ``-m slow`` runs 1,000 aircraft for
a simulated hour.
"""

import hashlib
import os

import numpy as np
import pytest

from hier_intent.faa_pattern import faa_pattern_model
from hier_intent.inference.tracker import IntentTracker

FAULTS = ("nan", "duplicate", "reorder", "gap", "clock_jump", "outlier", "collision")


def _fleet(n: int, duration_s: float, life_s: tuple, rng: np.random.Generator) -> list[dict]:
    """n aircraft: start time, 1-Hz reports (t, east, north, alt, v_east, v_north) of a straight leg,
    a 3 °/s turn and another leg, with 10-m / 0.5-m/s noise."""
    out = []
    for i in range(n):
        life = rng.uniform(*life_s)
        t0 = float(np.floor(rng.uniform(0.0, duration_s - life)))
        t = t0 + np.arange(int(life))
        k = t - t0
        r, az = rng.uniform(3000.0, 8000.0), rng.uniform(0, 2 * np.pi)
        psi0, v = rng.uniform(0, 2 * np.pi), rng.uniform(35.0, 60.0)
        k1, dur = rng.uniform(20, life / 2), rng.uniform(20, 40)
        rate = np.where((k > k1) & (k < k1 + dur), np.deg2rad(3.0) * rng.choice([-1, 1]), 0.0)
        psi = psi0 + np.cumsum(rate)
        ve, vn = v * np.sin(psi), v * np.cos(psi)
        e, nn = r * np.sin(az) + np.cumsum(ve), r * np.cos(az) + np.cumsum(vn)
        alt = rng.uniform(300.0, 600.0) + 0.0 * k
        noise = lambda s: rng.normal(0.0, s, len(t))  # noqa: E731
        out.append({"id": f"ac{i:04d}", "t": t, "e": e + noise(10.0), "n": nn + noise(10.0), "a": alt,
                    "ve": ve + noise(0.5), "vn": vn + noise(0.5)})
    return out


def _inject(ac: dict, fault: str, rng: np.random.Generator, partner: dict | None) -> list[tuple[int, int, dict]]:
    """Schedule of one aircraft's reports: (second, call, report) with the fault applied; call 1 is a
    second update in the same second (duplicates, the colliding aircraft)."""
    K = len(ac["t"])
    rows = [(int(ac["t"][k]), 0, {c: float(ac[c][k]) for c in ("t", "e", "n", "a", "ve", "vn")}) for k in range(K)]
    for r in rows:
        r[2]["id"] = ac["id"]
    pick = rng.choice(np.arange(5, K - 5), size=min(6, K - 10), replace=False)
    if fault == "nan":
        for k in pick:
            rows[k][2].update(e=np.nan, ve=np.nan) if k % 2 else rows[k][2].update(a=np.nan)
    elif fault == "duplicate":
        rows += [(rows[k][0], 1, dict(rows[k][2])) for k in pick]
    elif fault == "reorder":
        for k in pick:
            rows[k], rows[k + 1] = (rows[k][0], 0, rows[k + 1][2]), (rows[k + 1][0], 0, rows[k][2])
    elif fault == "gap":
        k = int(pick[0])
        del rows[k:k + 40]
    elif fault == "clock_jump":
        rows[int(pick[0])][2]["t"] += 1.0e6
        rows[int(pick[1])][2]["t"] = 1.0e12
    elif fault == "outlier":
        for k in pick[:3]:
            rows[k][2]["e"] += 30_000.0
    elif fault == "collision" and partner is not None:
        for s, _c, rep in _inject(partner, "none", rng, None):
            rep["id"] = ac["id"]
            rows.append((s, 1, rep))
    return rows


def _run(fleet: list[dict], faulty: dict, duration_s: int, evict_every_s: int = 60):
    """Feed the fleet second by second; returns (outputs of the untouched aircraft, tracker, peak slots)."""
    rng = np.random.default_rng(7)
    by_id = {a["id"]: a for a in fleet}
    sched: dict = {}
    for a in fleet:
        f = faulty.get(a["id"])
        partner = by_id.get(f[1]) if f and f[0] == "collision" else None
        for s, c, rep in _inject(a, f[0] if f else "none", rng, partner):
            sched.setdefault((s, c), []).append(rep)
    trk = IntentTracker(faa_pattern_model("thesis"), capacity=8)
    seen, peak, rss = {}, 0, []
    skip = set(faulty) | {v[1] for v in faulty.values()}
    for s in range(duration_s):
        for c in (0, 1):
            reps = sched.get((s, c), [])
            if not reps:
                continue
            uniq = {}
            for r in reps:  # one report per id and call (a duplicate id goes to the next call)
                uniq.setdefault(r["id"], r)
            batch = list(uniq.values())
            col = lambda k: np.array([r[k] for r in batch])  # noqa: E731
            out = trk.update([r["id"] for r in batch], col("t"), col("e"), col("n"), col("a"), col("ve"), col("vn"))
            for i, fid in enumerate(out.flight_ids):
                if fid not in skip:  # a digest of every output of the report (bit-exact comparison)
                    h = hashlib.blake2b(digest_size=16)
                    for v in (out.status[i], out.valid[i], out.kinematics.position[i], out.behavior.behavior[i],
                              out.prediction.mean[i], out.prediction.most_likely[i], out.paths.n_paths[i]):
                        h.update(np.ascontiguousarray(v).tobytes())
                    seen[(fid, float(out.t[i]))] = h.digest()
        if s % evict_every_s == evict_every_s - 1:
            trk.evict_stale(float(s), 60.0)
            rss.append(_rss_bytes())
        peak = max(peak, trk.capacity)
    return seen, trk, peak, rss


def _rss_bytes() -> int:
    """Resident memory of this process (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


def _soak(n: int, duration_s: int, life_s: tuple):
    rng = np.random.default_rng(2026)
    fleet = _fleet(n, duration_s, life_s, rng)
    ids = [a["id"] for a in fleet]
    bad = ids[: n // 5]
    faulty = {fid: (FAULTS[i % len(FAULTS)], ids[n // 5 + i] if FAULTS[i % len(FAULTS)] == "collision" else None)
              for i, fid in enumerate(bad)}
    partners = {v[1] for v in faulty.values() if v[1]}
    clean_fleet = [a for a in fleet if a["id"] not in faulty and a["id"] not in partners]
    hit, trk, peak, rss = _run(fleet, faulty, duration_s)
    clean, _, _, _ = _run(clean_fleet, {}, duration_s)
    return fleet, faulty, hit, clean, trk, peak, rss


def _check(fleet, faulty, hit, clean, trk, peak, max_alive):
    assert clean and set(hit) == set(clean)
    differ = [k for k, ref in clean.items() if hit[k] != ref]
    assert not differ, f"{len(differ)} outputs of untouched aircraft differ from the clean run, e.g. {differ[:3]}"
    assert trk.counts["clock_jump"] >= 2 * sum(f[0] == "clock_jump" for f in faulty.values())
    assert trk.counts["evicted"] > 0
    assert peak <= 2 * max_alive + 8  # slots are reused: bounded by the aircraft present, not the total


def _max_alive(fleet, duration_s):
    alive = np.zeros(duration_s + 1, int)
    for a in fleet:
        alive[int(a["t"][0]):int(a["t"][-1]) + 62] += 1  # present until evicted (≤ 60 s + a minute's step)
    return int(alive.max())


def test_soak_short():
    """50 aircraft for 5 simulated minutes (a few seconds)."""
    fleet, faulty, hit, clean, trk, peak, _rss = _soak(50, 300, (60.0, 200.0))
    _check(fleet, faulty, hit, clean, trk, peak, _max_alive(fleet, 300))


@pytest.mark.slow
def test_soak_hour_1000_aircraft():
    """1,000 aircraft for a simulated hour (minutes): the same checks, and memory flat."""
    fleet, faulty, hit, clean, trk, peak, rss = _soak(1000, 3600, (300.0, 900.0))
    _check(fleet, faulty, hit, clean, trk, peak, _max_alive(fleet, 3600))
    if rss[10]:  # resident memory from minute 10 to the end: flat (the digests kept grow by ~60 MB)
        assert rss[-1] - rss[10] < 150e6, (rss[10], rss[-1])
