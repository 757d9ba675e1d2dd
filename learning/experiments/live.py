"""Live ADS-B: ``hier-intent replay`` (a recorded feed on 127.0.0.1) and ``hier-intent watch`` (tracking).

* :class:`FeedServer` serves reports as an SBS-1 (port-30003 text) or Beast (port-30005 binary)
  feed: each report at ``start + (t − t_first) / speed`` of wall time, to every connected client;
  what falls due while no client is connected (or the feed is paused) is lost, as from a real
  receiver. ``--loop`` repeats the data, shifted by its span, with new times.
* :class:`WatchService` reads a feed (``sbs://``, ``beast://``, ``avr://`` HOST:PORT, or
  ``file://PATH``), turns messages into reports (:class:`hier_intent.sources.ReportAssembler`:
  late, out-of-order and duplicate messages), runs the streaming tracker
  (:class:`hier_intent.inference.tracker.IntentTracker`) on them and writes one JSON line per
  aircraft update (:func:`hier_intent.geo.prediction_records`), flushed after every batch. The
  reports read within a short coalescing window (``batch_window_s``) go to the tracker together,
  one batched update per aircraft's report (:func:`update_batches`). It
  reconnects with exponential backoff when the feed drops, forgets aircraft silent for
  ``evict_s`` of feed time, and stops cleanly on SIGINT / SIGTERM or after ``max_seconds``.

docs/live.md describes both commands and what was measured.
"""

from __future__ import annotations

import gc
import hashlib
import logging
import math
import select
import signal
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd

from hier_intent.airports import Airport, load_airport
from hier_intent.cli import CLIError
from hier_intent.geo import prediction_records, record_line
from hier_intent.inference.tracker import prediction_rows
from hier_intent.io import trajair_day_index
from hier_intent.sources import (BEAST_HZ, ModeSDecoder, Observation, ReportAssembler, adsb_position, adsb_velocity,
                                 avr_messages, beast_frame, beast_frames, parse_sbs_line, report_columns, sbs_line)
from hier_intent.units import m_to_ft, mps_to_fpm, mps_to_kt, rad_to_deg, heading_from_velocity, time_seconds, \
    utc_seconds

__all__ = ["register", "feed_schedule", "FeedServer", "WatchService", "WatchStats", "parse_source",
           "icao_for", "replay_times", "update_batches", "LIVE_LOOKAHEAD", "BATCH_WINDOW_S"]

log = logging.getLogger(__name__)

FORMATS = ("sbs", "beast")
#: ``watch``'s look-ahead times (s): every 30 s to 300 s (the batch commands' default is every 10 s).
LIVE_LOOKAHEAD = "30:300:30"
#: ``watch``'s coalescing window (s of wall time): reports read within this time of the oldest
#: report waiting go to the tracker in one batched update (0: every socket read at once).
BATCH_WINDOW_S = 0.0


# ============================================================================ replay


def icao_for(flight_id: str) -> str:
    """A stable 24-bit address (6 hex digits) for a flight id without one (blake2b of the id)."""
    return hashlib.blake2b(str(flight_id).encode(), digest_size=3).hexdigest()


def replay_times(reports: pd.DataFrame) -> np.ndarray:
    """Report times on one clock (s): POSIX s for UTC timestamps; TrajAir frame numbers (which
    restart every recording day) plus 86,400 s per day of the scene (:func:`trajair_day_index`)."""
    t = time_seconds(reports["t"])
    if "scene" in reports.columns and not pd.api.types.is_datetime64_any_dtype(reports["t"]):
        day = trajair_day_index(reports["scene"].to_numpy(), t)
        t = t + 86400.0 * reports["scene"].map(day).to_numpy(float)
    return t


def _observations(reports: pd.DataFrame, airport: Airport, start: float) -> list[Observation]:
    """One observation per report (ft, kt, deg; times from ``start``), in time order."""
    t = replay_times(reports)
    t = start + (t - t.min())
    lat, lon, _ = airport.frame.to_geodetic(reports["east_m"].to_numpy(float), reports["north_m"].to_numpy(float))
    alt_ft = m_to_ft(reports["alt_m"].to_numpy(float) + airport.elevation_m)
    ve, vn = reports["v_east_mps"].to_numpy(float), reports["v_north_mps"].to_numpy(float)
    gs, trk = mps_to_kt(np.hypot(ve, vn)), rad_to_deg(heading_from_velocity(ve, vn))
    vr = mps_to_fpm(reports["v_up_mps"].to_numpy(float)) if "v_up_mps" in reports.columns else np.full(len(t), np.nan)
    icao = (reports["icao24"].astype(str) if "icao24" in reports.columns
            else reports["flight_id"].astype(str).map(icao_for)).str.lower().to_numpy()
    order = np.argsort(t, kind="stable")
    return [Observation(icao[i], float(t[i]), float(lat[i]), float(lon[i]), float(alt_ft[i]), float(gs[i]),
                        float(trk[i]), float(vr[i])) for i in order]


def feed_schedule(reports: pd.DataFrame, airport: Airport | str, fmt: str = "sbs",
                  start: float = 0.0) -> list[tuple[float, bytes]]:
    """The messages of a reports table as a feed: ``(time POSIX s, bytes)`` in time order.

    Per report: a velocity message where the report has a velocity, then the position
    (SBS ``MSG,4`` then ``MSG,3``; Beast DF17 type code 19 then 11, even and odd CPR alternating
    per aircraft, MLAT counter = (time − ``start``) · 12 MHz). Times are shifted so the first
    report is at ``start``.
    """
    ap = load_airport(airport) if isinstance(airport, str) else airport
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    out = []
    odd: dict[str, bool] = {}
    for o in _observations(reports, ap, start):
        has_v = o.gs_kt == o.gs_kt
        if fmt == "sbs":
            text = (sbs_line(o, 4) if has_v else "") + sbs_line(o, 3)
            out.append((o.t, text.encode()))
            continue
        ticks = int(round((o.t - start) * BEAST_HZ))
        k = odd[o.icao24] = not odd.get(o.icao24, True)
        msg = beast_frame(adsb_velocity(o.icao24, o.gs_kt, o.track_deg, o.vr_fpm), ticks) if has_v else b""
        out.append((o.t, msg + beast_frame(adsb_position(o.icao24, o.lat, o.lon, o.alt_ft, k), ticks)))
    return out


class FeedServer:
    """Serve a schedule (:func:`feed_schedule`) on ``host:port`` at ``speed`` × real time.

    Parameters
    ----------
    schedule : list of (time s, bytes)
    port : int (0: any free port, see :attr:`port`)
    speed : float
        Data seconds per wall second.
    loop : bool
        Repeat the schedule (times shifted by its span + 1 s each pass).
    wait_for_client : bool
        Start the clock when the first client connects.

    Attributes
    ----------
    sent : list of int
        Schedule indices delivered to at least one client (per pass, in order).
    lost : list of int
        Schedule indices that fell due while no client was connected or the feed was paused.
    """

    def __init__(self, schedule: Sequence[tuple[float, bytes]], port: int = 0, *, host: str = "127.0.0.1",
                 speed: float = 1.0, loop: bool = False, wait_for_client: bool = False):
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        if not schedule:
            raise ValueError("nothing to serve: the schedule is empty")
        self.schedule, self.host, self.speed, self.loop = list(schedule), host, float(speed), loop
        self.wait_for_client = wait_for_client
        self.sent: list[int] = []
        self.lost: list[int] = []
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._listener: socket.socket | None = None
        self.port = port
        self._listen()
        self.done = threading.Event()
        self._threads: list[threading.Thread] = []

    def _listen(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, self.port))
        s.listen(8)
        s.settimeout(0.1)
        self.port = s.getsockname()[1]
        self._listener = s

    def start(self) -> "FeedServer":
        """Start accepting and sending (background threads)."""
        for target in (self._accept_loop, self._send_loop):
            th = threading.Thread(target=target, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            lst = self._listener
            if lst is None:
                time.sleep(0.02)
                continue
            try:
                c, _ = lst.accept()
            except (socket.timeout, OSError):
                continue
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                if self._listener is not lst:  # paused while accepting: this connection is refused
                    c.close()
                    continue
                self._clients.append(c)
            self._connected.set()

    def _deliver(self, data: bytes) -> bool:
        with self._lock:
            alive = []
            for c in self._clients:
                try:
                    c.sendall(data)
                    alive.append(c)
                except OSError:
                    c.close()
            self._clients = alive
            return bool(alive)

    def _send_loop(self) -> None:
        if self.wait_for_client:
            while not self._connected.wait(0.05):
                if self._stop.is_set():
                    return
        t_first = self.schedule[0][0]
        span = self.schedule[-1][0] - t_first + 1.0
        wall0 = time.perf_counter()
        n, k = len(self.schedule), 0
        while not self._stop.is_set():
            i, p = k % n, k // n
            if p and not self.loop:
                break
            due = wall0 + (self.schedule[i][0] + p * span - t_first) / self.speed
            wait = due - time.perf_counter()
            if wait > 0:
                self._stop.wait(min(wait, 0.05))
                continue
            (self.sent if self._deliver(self._shifted(i, p * span)) else self.lost).append(i)
            k += 1
        self.done.set()

    def _shifted(self, i: int, shift: float) -> bytes:
        data = self.schedule[i][1]
        if shift == 0.0:
            return data
        if data[:3] == b"MSG":  # SBS: rewrite the times
            t = self.schedule[i][0] + shift
            lines = data.decode().splitlines(keepends=True)
            return b"".join(_sbs_at(ln, t).encode() for ln in lines)
        frames, _ = beast_frames(data)  # Beast: the MLAT counter counts on through the pass
        return b"".join(beast_frame(pl.hex(), ticks + int(round(shift * BEAST_HZ))) for _, ticks, pl in frames)

    def pause(self) -> None:
        """Drop the feed: close the listener and every connection (messages due meanwhile are lost)."""
        with self._lock:  # the listener first: a client reconnecting at once finds the port closed
            lst, self._listener = self._listener, None
            if lst is not None:
                lst.close()
            for c in self._clients:
                c.close()
            self._clients = []

    def resume(self) -> None:
        """Listen again on the same port."""
        self._listen()

    def stop(self) -> None:
        """Stop sending, close every socket, join the threads."""
        self._stop.set()
        self.pause()
        for th in self._threads:
            th.join(timeout=2.0)


def _sbs_at(line: str, t: float) -> str:
    """An SBS line with its generated and logged times set to ``t``."""
    o = parse_sbs_line(line)
    return line if o is None else sbs_line(Observation(o.icao24, t, o.lat, o.lon, o.alt_ft, o.gs_kt, o.track_deg,
                                                       o.vr_fpm, o.callsign, o.on_ground), int(line.split(",")[1]))


# ============================================================================ watch


def parse_source(text: str) -> tuple[str, str, int | Path]:
    """``sbs://HOST:PORT`` / ``beast://HOST:PORT`` / ``avr://HOST:PORT`` / ``file://PATH`` →
    (kind, host or "", port or path). Raises :class:`CLIError` for anything else."""
    kind, sep, rest = text.partition("://")
    if not sep or kind not in ("sbs", "beast", "avr", "file"):
        raise CLIError(f"--source must be sbs://HOST:PORT, beast://HOST:PORT, avr://HOST:PORT or file://PATH; "
                       f"got {text!r}")
    if kind == "file":
        p = Path(rest)
        if not p.is_file():
            raise CLIError(f"--source: no such file: {p}")
        return kind, "", p
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise CLIError(f"--source {text!r}: expected HOST:PORT with a port in 1–65535")
    return kind, host, int(port)


class _SbsParser:
    """Bytes of an SBS feed → observations (partial lines kept for the next chunk)."""

    def __init__(self, utc_offset_s: float = 0.0):
        self._rest = b""
        self.utc_offset_s = utc_offset_s
        self.bad = 0

    def reset(self) -> None:
        self._rest = b""

    def feed(self, data: bytes, received: float) -> list[Observation]:
        buf = self._rest + data
        cut = buf.rfind(b"\n") + 1
        self._rest = buf[cut:]
        out = []
        for ln in buf[:cut].decode("ascii", "replace").splitlines():
            try:
                o = parse_sbs_line(ln, self.utc_offset_s)
            except ValueError:
                self.bad += 1
                continue
            if o is not None:
                o.received = received
                out.append(o)
        return out


class _RawParser:
    """Bytes of a Beast or AVR feed → observations decoded by pyModeS.

    Time of a message: ``epoch`` + MLAT ticks / 12 MHz when ``epoch`` is given, else anchored
    to the wall clock at the first frame of each connection (then ticks count on from there);
    AVR lines without a counter get the time they were read.
    """

    def __init__(self, kind: str, airport: Airport, epoch: float | None = None):
        self.kind, self.epoch = kind, epoch
        self.decoder = ModeSDecoder(airport)
        self._rest = b""
        self._anchor: float | None = None
        self.bad = 0

    def reset(self) -> None:
        self._rest, self._anchor = b"", None

    def _time(self, ticks: int | None) -> float:
        if ticks is None:
            return time.time()
        if self.epoch is not None:
            return self.epoch + ticks / BEAST_HZ
        if self._anchor is None:
            self._anchor = time.time() - ticks / BEAST_HZ
        return self._anchor + ticks / BEAST_HZ

    def _messages(self, data: bytes) -> list[tuple[str, int | None]]:
        buf = self._rest + data
        if self.kind == "beast":
            frames, self._rest = beast_frames(buf)
            return [(pl.hex(), ticks) for _, ticks, pl in frames]
        cut = buf.rfind(b"\n") + 1
        self._rest = buf[cut:]
        msgs = [avr_messages(ln) for ln in buf[:cut].decode("ascii", "replace").splitlines()]
        return [m for m in msgs if m is not None]

    def feed(self, data: bytes, received: float) -> list[Observation]:
        out = []
        for msg, ticks in self._messages(data):
            o = self.decoder.decode(msg, self._time(ticks))
            if o is not None:
                o.received = received
                out.append(o)
        return out


@dataclass
class WatchStats:
    """Counts of one :meth:`WatchService.run` (``assembly``: :attr:`ReportAssembler.counts`).

    ``latency_s``: per written line, wall time from reading the bytes of its position message
    to the line written and flushed (s; recorded with ``record_latency``); ``latency_t`` the
    report time of each (POSIX s); ``update_sizes`` and ``update_s``: per tracker update, the
    reports in it and its wall time from the tracker call to the lines written (s; also with
    ``record_latency``)."""

    lines: int = 0
    updates: int = 0
    connects: int = 0
    disconnects: int = 0
    evicted: int = 0
    bytes: int = 0
    aircraft: set = field(default_factory=set)
    latency_s: list = field(default_factory=list)
    latency_t: list = field(default_factory=list)
    update_sizes: list = field(default_factory=list)
    update_s: list = field(default_factory=list)
    seconds: float = 0.0


def update_batches(released: Sequence[tuple], max_batch: int | None = None) -> list[list[tuple]]:
    """Released reports (:meth:`ReportAssembler.release`, in time order) → the tracker updates
    that process them: at most one report per aircraft (icao24) per update, each aircraft's
    reports in time order in successive updates, at most ``max_batch`` reports per update (None:
    no limit; 1: one report per update, in time order). Per aircraft the tracker then sees the
    same sequence of reports however the feed was read."""
    out: list[list[tuple]] = []
    rest = list(released)
    while rest:
        seen: set = set()
        now, later = [], []
        for r in rest:
            if r[1] in seen or (max_batch is not None and len(now) >= max_batch):
                later.append(r)
            else:
                now.append(r)
            seen.add(r[1])
        out.append(now)
        rest = later
    return out


class WatchService:
    """Live tracking of one feed (module docstring).

    Parameters
    ----------
    tracker : IntentTracker
    airport : Airport or str
    source : str
        ``sbs://HOST:PORT``, ``beast://HOST:PORT``, ``avr://HOST:PORT`` or ``file://PATH``.
    out : text stream
        Where the JSON lines go (flushed after every batch).
    reorder_s, velocity_max_age_s, new_track_after_s
        :class:`hier_intent.sources.ReportAssembler`.
    evict_s : float, s of feed time
        Forget an aircraft with no report for this long (:meth:`IntentTracker.remove`).
    backoff_s, backoff_max_s : float, s
        First wait before reconnecting, doubled after each failed attempt up to the maximum.
    beast_epoch : float, POSIX s, optional
        Time of MLAT counter 0 (``hier-intent replay --start``); default: anchored on arrival.
    utc_offset_s : float, s
        SBS receiver clock − UTC.
    record_latency : bool
        Keep :attr:`WatchStats.latency_s`.
    batch_window_s : float, s of wall time
        Coalescing window of a socket source: the reports that arrive within this time of the
        oldest one waiting are processed together, in one batched tracker update (0: every read
        at once); data already waiting when read (it came while a batch was processed) counts
        as waiting since the previous read, so the window bounds the wait a report adds. Default 0: the
        reports of one read; a window of a few ms saves CPU at the cost of latency
        (benchmarks/live_latency.py). The window closes early when every aircraft tracked has a message waiting (no
        other report could join the update) or a read comes back full (the service fell
        behind).
    max_batch : int, optional
        At most this many reports per tracker update (:func:`update_batches`; 1: the
        per-report loop). The lines do not depend on it, nor on ``batch_window_s``.
    """

    def __init__(self, tracker, airport: Airport | str, source: str, out: IO[str], *, reorder_s: float = 0.0,
                 velocity_max_age_s: float = 2.0, new_track_after_s: float = 60.0, evict_s: float = 60.0,
                 backoff_s: float = 0.1, backoff_max_s: float = 5.0, beast_epoch: float | None = None,
                 utc_offset_s: float = 0.0, record_latency: bool = False, batch_window_s: float = BATCH_WINDOW_S,
                 max_batch: int | None = None):
        if not batch_window_s >= 0:
            raise ValueError(f"batch_window_s must be ≥ 0, got {batch_window_s}")
        if max_batch is not None and int(max_batch) < 1:
            raise ValueError(f"max_batch must be ≥ 1 or None, got {max_batch}")
        self.tracker = tracker
        self.airport = load_airport(airport) if isinstance(airport, str) else airport
        self.kind, self.host, self.target = parse_source(source)
        self.source, self.out = source, out
        self.assembler = ReportAssembler(self.airport, reorder_s=reorder_s, velocity_max_age_s=velocity_max_age_s,
                                         new_track_after_s=new_track_after_s)
        kind = self._content_kind() if self.kind == "file" else self.kind
        self.parser: Any = _SbsParser(utc_offset_s) if kind == "sbs" else _RawParser(kind, self.airport, beast_epoch)
        self.evict_s, self.backoff_s, self.backoff_max_s = evict_s, backoff_s, backoff_max_s
        self.record_latency = record_latency
        self.batch_window_s, self.max_batch = float(batch_window_s), max_batch
        self.recv_bytes = 1 << 16  # bytes per read of a socket: ~650 SBS lines
        self.chunk_bytes = 1 << 16  # bytes per read of a file:// source
        self.stats = WatchStats()
        self._stop = threading.Event()
        self._names = np.array(tracker.ma.names + ("",), dtype=object)
        self._goals = [tracker.ma.names[g] for g in tracker.ma.goals]
        self._current: dict[str, str] = {}  # icao24 → flight id in the tracker

    def _content_kind(self) -> str:
        head = Path(self.target).read_bytes()[:64]
        return "beast" if head[:1] == b"\x1a" else "avr" if head[:1] in (b"*", b"@") else "sbs"

    def stop(self) -> None:
        """Ask :meth:`run` to finish (safe from a signal handler or another thread)."""
        self._stop.set()

    # ------------------------------------------------------------------ processing
    def _process(self, observations: list[Observation], flush: bool = False) -> None:
        for o in observations:
            self.assembler.add(o)
        for batch in update_batches(self.assembler.release(flush=flush), self.max_batch):
            self._update(batch)
        self.out.flush()

    def _update(self, released: list[tuple]) -> None:
        for r in released:
            fid, icao = r[0], r[1]
            old = self._current.get(icao)
            if old is not None and old != fid:  # a new track of the aircraft: forget the old one
                self._forget([old])
            self._current[icao] = fid
        t0 = time.perf_counter()
        rep = report_columns(released, self.airport)
        fids = rep["flight_id"].tolist()
        out = self.tracker.update(fids, rep["t"], rep["east_m"], rep["north_m"], rep["alt_m"], rep["v_east_mps"],
                                  rep["v_north_mps"])
        self.stats.updates += 1
        rows = prediction_rows(out, np.asarray(fids, dtype=object), 0, self._names, self.tracker.config.lookahead)
        here = {(f, t): (e, n, a) for f, t, e, n, a in zip(fids, rep["t"].tolist(), rep["east_m"].tolist(),
                                                            rep["north_m"].tolist(), rep["alt_m"].tolist())}
        recs = prediction_records(rows, self.airport, goal_names=self._goals, positions=here)
        self.out.write("".join(record_line(rec) + "\n" for rec in recs))
        self.stats.lines += len(recs)
        self.stats.aircraft.update(r[1] for r in released)
        if self.record_latency:
            self.note_latency(released, [rec["flight_id"] for rec in recs])
            self.stats.update_sizes.append(len(released))
            self.stats.update_s.append(time.perf_counter() - t0)

    def note_latency(self, released: list[tuple], written: list[str]) -> None:
        """Flush, then record the latency of the lines just written (flight ids ``written``)."""
        self.out.flush()
        done = time.perf_counter()
        rcv = {r[0]: (r[11], r[2]) for r in released}
        self.stats.latency_s.extend(done - rcv[f][0] for f in written)
        self.stats.latency_t.extend(rcv[f][1] for f in written)

    def _forget(self, fids: list[str]) -> None:
        """Remove the earlier track of an aircraft that started a new one."""
        known = set(self.tracker.flight_ids)
        gone = [f for f in fids if f in known]
        if gone:
            self.tracker.remove(gone)
        self.stats.evicted += len(gone)

    def evict(self) -> None:
        """Forget aircraft silent for more than ``evict_s`` of feed time
        (:meth:`IntentTracker.evict_stale` at the assembler's clock)."""
        if not math.isfinite(self.assembler.clock):
            return
        gone = self.tracker.evict_stale(self.assembler.clock, self.evict_s)
        for f in gone:
            icao = f.split("#", 1)[0]
            if self._current.get(icao) == f:
                del self._current[icao]
        self.stats.evicted += len(gone)

    # ------------------------------------------------------------------ loop
    def run(self, max_seconds: float | None = None) -> WatchStats:
        """Read until :meth:`stop`, the end of a ``file://`` source, or ``max_seconds``.

        The objects alive when it starts (the model, the imported modules) are kept out of the
        garbage collector's passes meanwhile (:func:`gc.freeze`): a full pass over them stalls
        the loop for tens of milliseconds."""
        t0 = time.perf_counter()
        deadline = math.inf if max_seconds is None else t0 + max_seconds
        gc.freeze()
        try:
            if self.kind == "file":
                self._run_file()
            else:
                self._run_socket(deadline)
            self._process([], flush=True)
        finally:
            self.out.flush()
            self.stats.seconds = time.perf_counter() - t0
            gc.unfreeze()
        return self.stats

    def _run_file(self) -> None:
        with open(self.target, "rb") as f:
            while not self._stop.is_set():
                data = f.read(self.chunk_bytes)
                if not data:
                    break
                self.stats.bytes += len(data)
                self._process(self.parser.feed(data, time.perf_counter()))
                self.evict()

    def _connect(self) -> socket.socket | None:
        try:
            s = socket.create_connection((self.host, int(self.target)), timeout=1.0)
        except OSError:
            return None
        s.setblocking(False)
        self.stats.connects += 1
        self.parser.reset()
        log.info("connected to %s", self.source)
        return s

    def _run_socket(self, deadline: float) -> None:
        sock, wait, next_try, last_evict = None, self.backoff_s, 0.0, 0.0
        pending: list[Observation] = []  # read, not yet processed (the coalescing window)
        since = math.inf  # wall time of the oldest read in ``pending``
        heard: set = set()  # the aircraft (icao24) with a message in ``pending``
        last_read = time.perf_counter()  # end of the previous read: later data arrived after it
        while not self._stop.is_set() and time.perf_counter() < deadline:
            now = time.perf_counter()
            if pending and (sock is None or now - since >= self.batch_window_s or len(heard) >= len(self._current)):
                self._process(pending)
                pending, since, heard = [], math.inf, set()
                continue
            if not pending and now - last_evict > 1.0:  # between batches: no waiting report's aircraft is evicted
                self.evict()
                last_evict = now
            if sock is None:
                if now < next_try:
                    self._stop.wait(min(next_try - now, 0.05))
                    continue
                sock = self._connect()
                if sock is None:
                    next_try, wait = now + wait, min(2.0 * wait, self.backoff_max_s)
                    continue
                wait = self.backoff_s
            data = self._read(sock, 0.05 if not pending else max(0.0, since + self.batch_window_s - now))
            if data is None:
                continue
            if not data:  # the feed dropped: back off, then reconnect
                sock.close()
                sock, next_try = None, time.perf_counter() + wait
                self.stats.disconnects += 1
                log.warning("feed %s dropped; reconnecting", self.source)
                continue
            self.stats.bytes += len(data)
            read_at = time.perf_counter()
            obs = self.parser.feed(data, read_at)
            if obs:  # waiting since it came, or (there when asked for) since the previous read at the latest
                pending += obs
                since = min(since, read_at if read_at - now > 5e-4 else last_read)
                heard.update(o.icao24 for o in obs)
            last_read = read_at
            if len(data) == self.recv_bytes:  # more is waiting: the loop fell behind, do not wait
                since = -math.inf
        if pending:
            self._process(pending)
        if sock is not None:
            sock.close()

    def _read(self, sock: socket.socket, timeout: float) -> bytes | None:
        """Bytes of one read (b"": the feed dropped), or None when nothing came within ``timeout`` s."""
        ready, _, _ = select.select([sock], [], [], timeout)
        if not ready:
            return None
        try:
            return sock.recv(self.recv_bytes)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            return b""


# ============================================================================ commands


def _cmd_replay(args) -> str:
    from hier_intent.io import read_any

    if not args.speed > 0:
        raise CLIError(f"--speed must be > 0, got {args.speed}")
    if not 0 <= args.port < 65536:
        raise CLIError(f"--port must lie in 0–65535, got {args.port}")
    reports, _truth, airport = read_any(Path(args.data), args.airport)
    if airport is None:
        raise CLIError("the data do not name their airport: pass --airport")
    if len(reports) == 0:
        raise CLIError(f"{args.data}: no reports to serve")
    start = time.time() if args.start is None else float(utc_seconds(args.start)[0])
    schedule = feed_schedule(reports, airport, args.format, start)
    try:
        server = FeedServer(schedule, args.port, speed=args.speed, loop=args.loop, wait_for_client=args.wait)
    except OSError as exc:
        raise CLIError(f"--port {args.port}: cannot listen on 127.0.0.1 ({exc.strerror})") from None
    log.info("serving %d reports as %s on 127.0.0.1:%d at %g× real time", len(schedule), args.format,
             server.port, args.speed)
    with _signals_stop(server.done.set):
        server.start()
        server.done.wait(args.max_seconds)
    server.stop()
    return (f"served {len(server.sent):,} of {len(schedule):,} reports ({reports['flight_id'].nunique()} flights) as "
            f"{args.format} on 127.0.0.1:{server.port} at {args.speed:g}× ({len(server.lost):,} due with no client)")


class _signals_stop:
    """Within the block, SIGINT and SIGTERM call ``stop`` (main thread only); restored after."""

    def __init__(self, stop: Callable[[], None]):
        self.stop, self.old = stop, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.old[sig] = signal.signal(sig, lambda *_: self.stop())
        return self

    def __exit__(self, *exc):
        for sig, h in self.old.items():
            signal.signal(sig, h)
        return False


def _cmd_watch(args) -> str:
    from hier_intent.navigation import NavigationModel
    from hier_intent.outputs import check_output

    from hier_intent.inference.config import recorded_estimator
    from hier_intent.inference.tracker import IntentTracker

    kind, _, target = parse_source(args.source)
    model_path = Path(args.model)
    if not model_path.is_file():
        raise CLIError(f"no such model file: {model_path}")
    out_path = check_output(args.out, inputs=[model_path, target if kind == "file" else None],
                            overwrite=args.overwrite)
    model = NavigationModel.load(model_path)
    airport = args.airport or model.airport
    if airport != model.airport:
        raise CLIError(f"the model {model_path.name} is for airport {model.airport!r}, not {airport!r}")
    for flag in ("evict_s", "max_seconds"):
        v = getattr(args, flag)
        if v is not None and not v > 0:
            raise CLIError(f"--{flag.replace('_', '-')} must be > 0, got {v}")
    if not args.batch_window_s >= 0:
        raise CLIError(f"--batch-window-s must be ≥ 0, got {args.batch_window_s}")
    if recorded_estimator(model) is None:
        log.warning("the model records no estimator: watch uses the thesis's (learn the model with this version)")
    over = {k: v for k, v in (("lookahead_s", args.lookahead), ("p_min", args.p_min), ("horizon_s", args.horizon))
            if v is not None}  # --lookahead defaults to LIVE_LOOKAHEAD
    tracker = IntentTracker(model, **over)
    epoch = None if args.beast_epoch is None else float(utc_seconds(args.beast_epoch)[0])
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with open(out_path, "w", encoding="utf-8") as out:
        svc = WatchService(tracker, airport, args.source, out, reorder_s=args.reorder_s, evict_s=args.evict_s,
                           beast_epoch=epoch, utc_offset_s=args.utc_offset_s, batch_window_s=args.batch_window_s)
        with _signals_stop(svc.stop):
            st = svc.run(args.max_seconds)
    c = svc.assembler.counts
    return (f"watched {args.source} for {st.seconds:.1f} s: {c['messages']:,} messages, {c['reports']:,} reports of "
            f"{len(st.aircraft)} aircraft → {st.lines:,} lines ({st.connects} connects, {st.disconnects} drops, "
            f"{c['late']} late, {c['duplicate']} duplicate, {st.evicted} evicted) → {out_path}")


def register(subparsers) -> None:
    """Add ``replay`` and ``watch`` to the ``hier-intent`` argument parser."""
    r = subparsers.add_parser("replay", help="serve recorded tracks as a live SBS-1 or Beast feed on 127.0.0.1")
    r.add_argument("--data", required=True, help="TrajAir directory, simulated directory or reports parquet")
    r.add_argument("--airport", default=None, help="airport name (default: from the data; TrajAir: KBTP)")
    r.add_argument("--port", type=int, required=True, help="TCP port on 127.0.0.1 (0: any free port)")
    r.add_argument("--format", choices=FORMATS, default="sbs", help="sbs (port-30003 text, default) or beast")
    r.add_argument("--speed", type=float, default=1.0, help="data seconds per wall second (default 1)")
    r.add_argument("--loop", action="store_true", help="repeat the data with new times")
    r.add_argument("--start", default=None, help="UTC ISO time of the first report (default: now)")
    r.add_argument("--wait", action="store_true", help="start the clock when the first client connects")
    r.add_argument("--max-seconds", type=float, default=None, help="stop after this many wall seconds")
    r.set_defaults(func=_cmd_replay)

    w = subparsers.add_parser("watch", help="live intent tracking of an ADS-B feed, one JSON line per aircraft update")
    w.add_argument("--source", required=True, help="sbs://HOST:PORT, beast://HOST:PORT, avr://HOST:PORT or file://PATH")
    w.add_argument("--airport", default=None, help="airport name (default: the model's)")
    w.add_argument("--model", required=True, help="navigation model file (.json)")
    w.add_argument("--out", required=True, help="output JSON lines file")
    w.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    w.add_argument("--max-seconds", type=float, default=None, help="stop after this many wall seconds")
    w.add_argument("--p-min", type=float, default=None, help="path probability threshold (default: the model's settings)")
    w.add_argument("--horizon", type=float, default=None, help="path search horizon, s (default: the model's settings)")
    w.add_argument("--lookahead", default=LIVE_LOOKAHEAD,
                   help=f"look-ahead times, s ('start:stop:step' or 'a,b,c'; default {LIVE_LOOKAHEAD})")
    w.add_argument("--reorder-s", type=float, default=0.0,
                   help="hold reports this long (feed time) to restore their order (default 0)")
    w.add_argument("--evict-s", type=float, default=60.0, help="forget aircraft silent this long (default 60 s)")
    w.add_argument("--beast-epoch", default=None, help="UTC ISO time of Beast MLAT counter 0 (default: arrival)")
    w.add_argument("--utc-offset-s", type=float, default=0.0, help="SBS receiver clock minus UTC, s (default 0)")
    w.add_argument("--batch-window-s", type=float, default=BATCH_WINDOW_S,
                   help=f"coalescing window: reports read within it share one tracker update (default "
                        f"{BATCH_WINDOW_S:g} s; 0: every read at once)")
    w.set_defaults(func=_cmd_watch)
