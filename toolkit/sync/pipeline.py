"""Streaming synchronisation: capture chunks in, point tables (t x y z intensity angle flags) out.

``Synchronizer(config).feed(chunk)`` takes ``toolkit.io.capture.CaptureChunk`` objects in
arrival order and returns the point tables that became final; ``finish()`` flushes the rest;
``health()`` returns the capture-health summary (``toolkit.sync.health``). Output rows are in
time order (a packet that arrives after its time was already written is still written, flagged
``FLAG_LATE``); duplicate packets are written once; packets of a free-running Livox clock
(timestamp type 0 before PPS lock, or 1/3) are excluded or mapped by a fit (``prelock``).

Point time (DESIGN.md §4): controller seconds, ``t = S + (f + k·δ) / (rate·1e9)`` for point k of
a packet with whole second S (``toolkit.sync.timestamps``), fraction f and point spacing δ.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import replace
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field

from toolkit.constants import COUNTS_PER_REV
from toolkit.io.capture import CaptureChunk, LidarPackets, PacketSelection, _raw_rows
from toolkit.io.encoder import EncoderSamples
from toolkit.sync._kernels import cartesian_points
from toolkit.sync.angles import AngleTable, EncoderTrack
from toolkit.sync.flags import (
    FLAG_DISAGREE,
    FLAG_EMPTY,
    FLAG_LATE,
    FLAG_NO_ANGLE,
    FLAG_NOMINAL_RATE,
    FLAG_PRELOCK,
    FLAG_REPEATED_STAMP,
    FLAG_UNHOMED,
)
from toolkit.sync.hostclock import HostClockSteps
from toolkit.sync.timestamps import (
    NS,
    UNKNOWN,
    HelperRegister,
    HostClockMap,
    LidarRate,
    circular_lag,
    robust_whole_seconds,
)

log = logging.getLogger(__name__)

_DUPLICATE_WINDOW_S = 4  # whole seconds back in which a re-sent packet is recognised as a duplicate
_DUPLICATE_MEMORY = 2_000_000  # at most this many packets remembered for it (16 MB per array)


class SyncConfig(BaseModel):
    """Options of the sync stage."""

    method: Literal["robust", "helper"] = "robust"
    counts_per_rev: int = Field(COUNTS_PER_REV, gt=0)
    encoder_rate_hz: float = Field(1000.0, gt=0)
    max_gap_s: float = Field(0.005, gt=0)
    smooth_window: int = Field(9, ge=0)
    count_offset: float = 0.5
    prelock: Literal["exclude", "fit"] = "exclude"
    keep_empty: bool = False
    reorder_window_s: float = Field(0.2, gt=0)
    max_livox_drift_ppm: float = Field(1000.0, gt=0)
    livox_drift_ppm: float = 0.0  # assumed Livox clock drift until one is measured at a PPS wrap
    series_packets: int = Field(3000, ge=0)  # arrival-order samples kept for the Fig. 7 diagram
    allow_empty: bool = False  # a run that writes no point is an error unless this is set
    lidar: str = Field("", description="The Livox device to read when several send on the Livox port: its "
                       "source IP or IP:PORT (pcap), serial number (LVX); empty = the busiest (others are listed "
                       "in the health JSON).")
    max_rpm: float = Field(3000.0, gt=0, allow_inf_nan=False)  # faster is implausible (aliasing): warned
    host_step_threshold_s: float = Field(0.1, gt=0, allow_inf_nan=False)  # host-clock steps above it are undone


class _Stat:
    """Running RMS / max and a bounded sample for percentiles."""

    def __init__(self, keep: int = 200_000) -> None:
        self.n, self.s2, self.mx, self.keep = 0, 0.0, 0.0, keep
        self.sample: list[np.ndarray] = []
        self._kept = 0

    def add(self, v: np.ndarray) -> None:
        if v.size == 0:
            return
        self.n += v.size
        self.s2 += float(np.sum(v * v))
        self.mx = max(self.mx, float(np.max(np.abs(v))))
        if self._kept < self.keep:
            self.sample.append(v[: self.keep - self._kept].copy())
            self._kept += min(v.size, self.keep - self._kept)

    def summary(self, scale: float = 1.0) -> dict:
        if self.n == 0:
            return {"n": 0, "rms": None, "p99": None, "max": None}
        a = np.abs(np.concatenate(self.sample))
        return {"n": self.n, "rms": float(np.sqrt(self.s2 / self.n)) * scale,
                "p99": float(np.percentile(a, 99)) * scale, "max": self.mx * scale}


def _signature(pk: LidarPackets) -> np.ndarray:
    """A 64-bit digest of the first point records of each packet (up to 96 bytes): a network
    duplicate has the same digest, a different packet that repeats the stamp (almost surely) not."""
    if pk.points is not None:
        raw = _raw_rows(pk.points)
    else:
        raw = np.ascontiguousarray(pk.xyz, np.float64).reshape(len(pk), -1).view(np.uint8)
    k = min(96, raw.shape[1]) // 8 * 8
    words = np.ascontiguousarray(raw[:, :k]).view("<u8")
    mult = (np.arange(1, words.shape[1] + 1, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)) | np.uint64(1)
    with np.errstate(over="ignore"):
        return np.bitwise_xor.reduce(words * mult, axis=1) if words.shape[1] else np.zeros(len(pk), np.uint64)


def _nonempty_points(pk) -> int:
    """Points with a return in packets (or a PacketSelection) that are not written."""
    if len(pk) == 0:
        return 0
    return int(np.count_nonzero(~pk.flat_columns()[4]))


class PointJob:
    """The per-point work of written packets: decode coordinates, point times, mirror angles.

    Everything it needs is captured when the packets are final (the encoder table is an
    immutable snapshot), so `build()` may run later in another thread; it adds its point
    counts to the synchroniser's counters (keys no other step touches).
    """

    def __init__(self, pk: LidarPackets | PacketSelection, t0: np.ndarray, rate: np.ndarray, pflags: np.ndarray,
                 table: AngleTable, drop_empty: bool, counters: dict) -> None:
        self.pk, self.t0, self.rate, self.pflags = pk, t0, rate, pflags
        self.table, self.drop_empty, self.c = table, drop_empty, counters

    def build(self) -> dict | None:
        """The point table of these packets (None when all points were empty returns).

        Cartesian point records (Livox data types 0 and 2) go through one compiled pass
        (`toolkit.sync._kernels`); other layouts through the NumPy path, `build_numpy`, which
        computes the same table and is the reference the compiled pass is tested against.
        """
        records = self.pk.cartesian_records()
        return self.build_numpy() if records is None else self._build_compiled(*records)

    def _build_compiled(self, record_size: int, runs: list[tuple[np.ndarray, np.ndarray]]) -> dict | None:
        n = len(self.pk) * self.pk.points_per_packet
        tab = self.table
        cols = {"t": np.empty(n), "x": np.empty(n), "y": np.empty(n), "z": np.empty(n),
                "intensity": np.empty(n, np.float32), "angle": np.empty(n), "flags": np.empty(n, np.uint16)}
        offset_s, inv_rate, pflags = self.pk.point_offset_ns * 1e-9, 1.0 / self.rate, self.pflags.astype(np.uint16)
        no_angle, slopes = tab.no_angle_mask(), tab.slopes()
        m = p = 0
        counts = np.zeros(4, np.int64)  # empty, no angle, unhomed, nominal rate
        for rows, row_of in runs:  # consecutive stretches of packets, each written on from row m
            q = p + len(row_of)
            res = cartesian_points(rows, row_of, record_size, offset_s, self.t0[p:q], inv_rate[p:q], pflags[p:q],
                                   self.drop_empty, tab.ts, tab.rev, slopes, no_angle, tab.all_homed, tab.homed,
                                   *(c[m:] for c in cols.values()))
            m += res[0]
            counts += res[1:]
            p = q
        self._count(n, *(int(v) for v in counts), written=m)
        if m == 0:
            return None
        return {k: v[:m] for k, v in cols.items()} if m < n else cols

    def _count(self, points: int, empty: int, no_angle: int, unhomed: int, nominal: int, written: int) -> None:
        """Add a job's point counts to the synchroniser's counters."""
        self.c["points_delivered"] += points - empty
        self.c["points_empty"] += empty
        self.c["points_written"] += written
        self.c["points_no_angle"] += no_angle
        self.c["points_unhomed"] += unhomed
        self.c["points_nominal_rate"] += nominal

    def build_numpy(self) -> dict | None:
        """`build` with NumPy operations only (any point layout)."""
        pk, pflags, drop = self.pk, self.pflags, self.drop_empty
        n = pk.points_per_packet
        x, y, z, refl, empty = pk.flat_columns(drop_empty=drop)
        t = (self.t0[:, None] + (pk.point_offset_ns * 1e-9)[None, :] * (1.0 / self.rate)[:, None]).reshape(-1)
        flags = np.repeat(pflags, n)
        n_all, n_empty = t.size, int(np.count_nonzero(empty))
        if drop:
            if n_empty:
                keep = np.flatnonzero(~empty)
                t, flags = t[keep], flags[keep]
        else:
            flags |= np.where(empty, FLAG_EMPTY, 0).astype(np.uint16)
        if t.size == 0:
            self._count(n_all, n_empty, 0, 0, 0, written=0)
            return None
        ang, ok, homed = self.table.angle_at(t)
        bad = ~ok
        unhomed = ok & ~homed
        n_bad, n_unhomed = int(np.count_nonzero(bad)), int(np.count_nonzero(unhomed))
        if n_bad or n_unhomed:
            flags |= np.where(bad, FLAG_NO_ANGLE, 0).astype(np.uint16) | \
                np.where(unhomed, FLAG_UNHOMED, 0).astype(np.uint16)
        n_nominal = int(np.count_nonzero(flags & FLAG_NOMINAL_RATE)) if np.any(pflags & FLAG_NOMINAL_RATE) else 0
        self._count(n_all, n_empty, n_bad, n_unhomed, n_nominal, written=int(t.size))
        return {"t": t, "x": x, "y": y, "z": z, "intensity": refl.astype(np.float32), "angle": ang, "flags": flags}


class Synchronizer:
    """Timestamp repair + angle association over a stream of capture chunks.

    With ``deferred=True`` `feed`/`finish` return `PointJob` objects instead of point tables
    (call ``build()`` on each, in order), so the per-point work can overlap the next chunk.
    """

    def __init__(self, config: SyncConfig | None = None, deferred: bool = False) -> None:
        self.deferred = deferred
        self.cfg = cfg = config or SyncConfig()
        self.track = EncoderTrack(cfg.counts_per_rev, cfg.encoder_rate_hz, cfg.max_gap_s, cfg.smooth_window,
                                  cfg.count_offset, cfg.reorder_window_s)
        self.clock = HostClockMap()
        self.hostclock = HostClockSteps(cfg.host_step_threshold_s)
        self.helper = HelperRegister()
        self.rate: LidarRate | None = None
        self.lag: float | None = None
        self._last_enc_sec: int | None = None
        self._pend: dict | None = None  # per-packet state of the pending locked packets
        self._pend_pk: list[LidarPackets] = []  # their point records, in arrival-order parts
        self._pre: list[LidarPackets] = []  # free-running-clock packets
        self._recent_keys = np.zeros(0, np.int64)
        self._recent_ids = np.zeros(0, np.uint64)
        self._recent_s = np.zeros(0, np.int64)
        self._last_t0 = -np.inf
        self._last_emitted: tuple[float, float] | None = None  # (t0, rate) of the latest packet written
        self._first_locked_t0: float | None = None
        self._first_locked_stamp: int | None = None
        self.c = {k: 0 for k in ("livox_packets", "livox_foreign", "livox_duplicates", "livox_reorders", "livox_drops",
                                 "livox_late", "prelock_packets", "prelock_excluded", "prelock_fit", "points_delivered",
                                 "points_empty", "points_written", "points_no_angle", "points_unhomed",
                                 "points_nominal_rate", "disagree_packets", "unresolved_packets", "missed_pps",
                                 "wraps", "livox_repeated_stamps", "points_lost")}
        self._arrival_max_key = -(1 << 62)
        self.resid = _Stat()
        self.disagree_ranges: list[list[float]] = []
        self.series = {"livox": {"host": [], "frac": [], "helper": [], "robust": []},
                       "encoder": {"host": [], "time": [], "pps": []}}

    # ------------------------------------------------------------------------------------ input
    def feed(self, chunk: CaptureChunk) -> list:
        """Process one chunk; returns the point tables (or `PointJob`s, when deferred) that became final."""
        out: list = []
        enc = chunk.encoder
        if enc is not None and len(enc):  # wild controller times out before anything uses them
            ok = self.track.plausible_times(enc)
            if not ok.all():
                chunk = replace(chunk, encoder=enc.select(ok), encoder_offset=None if chunk.encoder_offset is None
                                else chunk.encoder_offset[ok])
        for part in self.hostclock.feed(chunk):  # host-clock steps undone first (held for a look-ahead)
            self._feed_chunk(part)
            out.extend(self._emit_ready(final=False))
        return out

    def _feed_chunk(self, chunk: CaptureChunk) -> None:
        self.c["livox_foreign"] += chunk.n_foreign
        enc = chunk.encoder
        if enc is not None and len(enc):
            self._feed_encoder(enc)
        if chunk.lidar is not None and len(chunk.lidar):
            self._feed_lidar(chunk.lidar, enc)

    def _feed_encoder(self, enc: EncoderSamples) -> None:
        self.track.add(enc)
        if enc.host_time is not None:
            good = np.isfinite(enc.host_time)
            self.clock.add(enc.host_time[good], enc.time_us[good].astype(np.float64) * 1e-6)
        s = self.series["encoder"]
        k = self.cfg.series_packets - len(s["host"])
        if k > 0 and enc.host_time is not None:
            s["host"].extend(enc.host_time[:k].tolist())
            s["time"].extend((enc.time_us[:k].astype(np.float64) * 1e-6).tolist())
            s["pps"].extend(((enc.flags[:k] & 4) != 0).astype(int).tolist())

    def _controller_second_at_arrival(self, host: np.ndarray, enc: EncoderSamples | None) -> np.ndarray:
        """Whole controller second of the latest encoder packet received before each lidar packet."""
        out = np.full(host.shape, -1 if self._last_enc_sec is None else self._last_enc_sec, np.int64)
        if enc is not None and len(enc) and enc.host_time is not None:
            i = np.searchsorted(enc.host_time, host, side="right") - 1
            sec = (enc.time_us // 1_000_000).astype(np.int64)
            out = np.where(i >= 0, sec[np.maximum(i, 0)], out)
            self._last_enc_sec = int(sec[-1])
        return out

    def _feed_lidar(self, lid: LidarPackets, enc: EncoderSamples | None) -> None:
        if self.rate is None:
            self.rate = LidarRate(lid.packet_interval_ns, self.cfg.max_livox_drift_ppm, self.cfg.livox_drift_ppm)
        self.c["livox_packets"] += len(lid)
        locked = lid.timestamp_type == 4
        if not np.all(locked):
            free = lid.select(~locked)
            self.c["prelock_packets"] += len(free)
            if self.cfg.prelock == "fit":
                self._pre.append(free)
            else:
                self.c["prelock_excluded"] += len(free)
                self.c["points_lost"] += _nonempty_points(free)
            lid = lid.select(locked)
        if len(lid) == 0:
            return
        frac = lid.stamp_ns.astype(np.int64)
        enc_sec = self._controller_second_at_arrival(lid.host_time, enc)
        s_help, falls = self.helper.update(frac, enc_sec)
        n = len(lid)
        s_rob = np.full(n, UNKNOWN, np.int64)
        resid = np.full(n, np.nan)
        if self.clock.ready:
            s_rob, resid = self._robust(lid.host_time, frac)
        new = {"frac": frac, "s_rob": s_rob, "s_help": s_help, "falls": falls, "resid": resid,
               "host": lid.host_time, "sig": _signature(lid)}
        self._series_lidar(lid.host_time, frac, s_help, s_rob)
        self._pend = new if self._pend is None else {k: np.concatenate([self._pend[k], v]) for k, v in new.items()}
        self._pend_pk.append(lid)  # the point records stay in their parts until written
        p = self._pend
        # late resolutions: robust seconds before the clock map was ready; helper before its first load
        miss = p["s_rob"] == UNKNOWN
        if np.any(miss) and self.clock.ready:
            p["s_rob"][miss], p["resid"][miss] = self._robust(p["host"][miss], p["frac"][miss])
        miss = p["s_help"] == UNKNOWN
        if np.any(miss):
            p["s_help"][miss] = self.helper.backfill(p["falls"][miss])
        sel = self._selected(p)
        newsel = sel[-n:]
        known = newsel != UNKNOWN
        self.rate.observe(newsel[known], frac[known])

    def _robust(self, host: np.ndarray, frac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        frac_s = frac * 1e-9
        if self.lag is None:
            x = host + self.clock.offset(host) - frac_s
            self.lag = circular_lag(x)
        s, resid, _ = robust_whole_seconds(host, frac_s, self.clock, self.lag)
        if resid.size >= 20:  # follow slow changes of the transit lag
            self.lag += 0.1 * float(np.median(resid))
        return s, resid

    def _selected(self, p: dict) -> np.ndarray:
        return p["s_rob"] if self.cfg.method == "robust" else p["s_help"]

    def _series_lidar(self, host, frac, s_help, s_rob) -> None:
        s = self.series["livox"]
        k = self.cfg.series_packets - len(s["host"])
        if k > 0:
            s["host"].extend(host[:k].tolist())
            s["frac"].extend((frac[:k] * 1e-9).tolist())
            s["helper"].extend([None if v == UNKNOWN else int(v) for v in s_help[:k].tolist()])
            s["robust"].extend([None if v == UNKNOWN else int(v) for v in s_rob[:k].tolist()])

    # ------------------------------------------------------------------------------------ output
    def _emit_ready(self, final: bool) -> list:
        out: list[dict] = []
        p = self._pend
        if p is not None and len(p["frac"]):
            sel = self._selected(p)
            known = sel != UNKNOWN
            t_est = np.where(known, sel + p["frac"] * 1e-9, -np.inf)
            t_now = float(t_est.max()) if np.any(known) else -np.inf
            upto = int(np.floor(t_now - self.cfg.reorder_window_s)) if np.isfinite(t_now) else None
            if upto is not None:
                self.rate.finalize(upto)
            if final:
                ready = np.ones(sel.shape, bool)
            else:
                guard = (self.cfg.smooth_window / 2 + 2) / self.cfg.encoder_rate_hz
                rate_done = np.array([self.rate.known(int(v)) for v in np.unique(sel[known])], bool)
                done_secs = np.unique(sel[known])[rate_done]
                give_up = upto is not None and self.rate.packet_interval_ns is None
                ready = known & (np.isin(sel, done_secs) | (upto is not None and (sel < upto - 2)) | give_up)
                ready &= (t_est + 0.0011 + guard) <= self.track.max_time_s
            if np.any(ready):
                if self._pre and self.cfg.prelock == "fit":
                    out.extend(self._emit_prelock(p, sel, ready))
                tab = self._emit(p, sel, ready)
                if tab is not None:
                    out.append(tab)
                keep = ~ready
                self._pend = {k: v[keep] for k, v in p.items()}
                rest = np.flatnonzero(keep)
                self._pend_pk = [LidarPackets.take(self._pend_pk, rest)] if rest.size else []
        if final:
            if self._pre and self.cfg.prelock == "fit":
                out.extend(self._emit_prelock(None, None, None))
        self.track.finalise(None if not final else np.inf)
        if self._last_emitted is not None:
            self.track.trim(self._last_emitted[0] - 1.0 - self.cfg.reorder_window_s)
        return out

    def _emit(self, p: dict, sel: np.ndarray, ready: np.ndarray) -> PointJob | dict | None:
        idx = np.flatnonzero(ready)
        s = sel[idx]
        unresolved = s == UNKNOWN
        if np.any(unresolved):
            self.c["unresolved_packets"] += int(unresolved.sum())
            self.c["points_lost"] += _nonempty_points(PacketSelection(self._pend_pk, idx[unresolved]))
            idx, s = idx[~unresolved], s[~unresolved]
        r = p["resid"][idx]
        self.resid.add(r[np.isfinite(r)])
        if idx.size == 0:
            return None
        frac = p["frac"][idx]
        # duplicates: same whole second, fraction and points as a packet already written or in this
        # batch (a packet that only repeats the stamp is kept, flagged: its points are real)
        key = s * (4 * NS) + frac
        with np.errstate(over="ignore"):
            ident = (key.astype(np.uint64) * np.uint64(0xD6E8FEB86659FD93)) ^ p["sig"][idx]
        uk, first = np.unique(ident, return_index=True)
        first = first[~np.isin(uk, self._recent_ids)]
        self.c["livox_duplicates"] += int(key.size - first.size)
        first.sort()
        idx, s, frac, key, ident = idx[first], s[first], frac[first], key[first], ident[first]
        if idx.size == 0:  # every packet a duplicate of one already written (a relayed topic, a repeated chunk)
            return None
        ks, kc = np.unique(key, return_counts=True)
        repeated = np.isin(key, ks[kc > 1]) | np.isin(key, self._recent_keys)
        self.c["livox_repeated_stamps"] += int(repeated.sum())
        # arrival-order inversions (reorders) among the packets written
        runmax = np.maximum.accumulate(np.r_[self._arrival_max_key, key])[:-1]
        self.c["livox_reorders"] += int(np.sum(key < runmax))
        self._arrival_max_key = int(max(self._arrival_max_key, key.max()))
        # remembered for the duplicate test: the packets of the last few whole seconds (a bag has a
        # pseudo-packet per point, so a count would cover a fraction of a second there)
        self._recent_ids = np.concatenate([self._recent_ids, ident])
        self._recent_keys = np.concatenate([self._recent_keys, key])
        self._recent_s = np.concatenate([self._recent_s, s])
        keep = self._recent_s >= int(self._recent_s.max()) - _DUPLICATE_WINDOW_S
        if not keep.all() or keep.size > _DUPLICATE_MEMORY:
            keep[: max(0, keep.size - _DUPLICATE_MEMORY)] = False
            self._recent_ids, self._recent_keys, self._recent_s = (a[keep] for a in (
                self._recent_ids, self._recent_keys, self._recent_s))
        rate, measured = self.rate.rate_for(s)
        t0 = s + frac / (rate * 1e9)
        order = np.argsort(t0, kind="stable")
        idx, s, frac, rate, measured, t0 = idx[order], s[order], frac[order], rate[order], measured[order], t0[order]
        repeated = repeated[order]
        s_help, s_rob = p["s_help"][idx], p["s_rob"][idx]
        pk = PacketSelection(self._pend_pk, idx)  # decoded from the parts when the points are built
        if self._first_locked_t0 is None:
            self._first_locked_t0, self._first_locked_stamp = float(t0[0]), int(frac[0])
        late = t0 < self._last_t0
        self.c["livox_late"] += int(late.sum())
        # drops: missing packet slots between consecutive written packets (Livox packet grid)
        if pk.packet_interval_ns is not None:
            tt = t0[~late]
            rr = rate[~late]
            if self._last_emitted is not None:
                tt, rr = np.r_[self._last_emitted[0], tt], np.r_[self._last_emitted[1], rr]
            if tt.size >= 2:
                gap = np.rint(np.diff(tt) * rr[1:] * 1e9 / pk.packet_interval_ns).astype(np.int64) - 1
                self.c["livox_drops"] += int(np.sum(np.maximum(gap, 0)))
        if np.any(~late):
            self._last_emitted = (float(t0[~late][-1]), float(rate[~late][-1]))
            self._last_t0 = max(self._last_t0, float(t0[~late][-1]))
        # PPS wraps and missed PPS among consecutive written seconds
        us = np.unique(s)
        prev = getattr(self, "_last_sec", None)
        allsec = us if prev is None else np.unique(np.r_[prev, us])
        if allsec.size >= 2:
            d = np.diff(allsec)
            d = d[allsec[1:] > (prev if prev is not None else -np.inf)]
            self.c["wraps"] += int(d.size)
            self.c["missed_pps"] += int(np.sum(d - 1))
        self._last_sec = int(max(allsec.max(), prev if prev is not None else allsec.max()))
        dis = (s_help != s_rob) & (s_help != UNKNOWN) & (s_rob != UNKNOWN)
        self.c["disagree_packets"] += int(dis.sum())
        if np.any(dis):
            self._record_ranges(t0[dis])
        pflags = np.where(measured, 0, FLAG_NOMINAL_RATE) | np.where(late, FLAG_LATE, 0) | \
            np.where(dis, FLAG_DISAGREE, 0) | np.where(repeated, FLAG_REPEATED_STAMP, 0)
        return self._points(pk, t0, rate, pflags.astype(np.uint16))

    def _record_ranges(self, t: np.ndarray) -> None:
        brk = np.flatnonzero(np.diff(t) > 0.01) + 1
        for a, b in zip(np.r_[0, brk], np.r_[brk, t.size], strict=True):
            if self.disagree_ranges and t[a] - self.disagree_ranges[-1][1] <= 0.01:
                self.disagree_ranges[-1][1] = float(t[b - 1])
            elif len(self.disagree_ranges) < 200:
                self.disagree_ranges.append([float(t[a]), float(t[b - 1])])

    def _points(self, pk: LidarPackets | PacketSelection, t0: np.ndarray, rate: np.ndarray, pflags: np.ndarray
                ) -> PointJob | dict | None:
        job = PointJob(pk, t0, rate, pflags, self.track.table(), not self.cfg.keep_empty, self.c)
        return job if self.deferred else job.build()

    def _emit_prelock(self, p, sel, ready) -> list:
        """Map free-running-clock packets onto controller time by a fit (flagged FLAG_PRELOCK)."""
        pre = LidarPackets.concatenate(self._pre)
        self._pre = []
        if not self.clock.ready:
            self.c["prelock_excluded"] += len(pre)
            return []
        rate = self.rate.prior()
        tau = pre.stamp_ns.astype(np.float64)
        lag = self.lag or 0.0
        a = np.median(pre.host_time + self.clock.offset(pre.host_time) - lag - tau / (rate * 1e9))
        t0 = a + tau / (rate * 1e9)
        d = pre.packet_interval_ns
        if d is not None and self._first_locked_t0 is not None or (d is not None and ready is not None):
            if self._first_locked_t0 is None:
                i = np.flatnonzero(ready)
                tl = sel[i] + p["frac"][i] / (rate * 1e9)
                ref = float(tl.min())
            else:
                ref = self._first_locked_t0
            j = int(np.argmax(tau))
            k = np.rint((ref - t0[j]) * rate * 1e9 / d)
            if k >= 1:  # snap onto the Livox packet grid that continues through the lock
                t0 = ref - (k * d + (tau[j] - tau)) / (rate * 1e9)
        uk, first = np.unique(pre.stamp_ns, return_index=True)
        self.c["livox_duplicates"] += int(len(pre) - first.size)
        first.sort()
        pre, t0 = pre.select(first), t0[first]
        order = np.argsort(t0, kind="stable")
        pre, t0 = pre.select(order), t0[order]
        self.c["prelock_fit"] += len(pre)
        tab = self._points(pre, t0, np.full(len(pre), rate), np.full(len(pre), FLAG_PRELOCK, np.uint16))
        return [] if tab is None else [tab]

    def finish(self) -> list:
        """Flush everything still pending (end of the capture)."""
        for part in self.hostclock.finish():
            self._feed_chunk(part)
        return self._emit_ready(final=True)

    # ------------------------------------------------------------------------------------ health
    def health(self) -> dict:
        """Capture-health summary (JSON-ready; see toolkit.sync.health)."""
        from toolkit.sync.health import build_health

        return build_health(self)


def sync_chunks(chunks: Iterable[CaptureChunk], config: SyncConfig | None = None,
                synchronizer: Synchronizer | None = None) -> Iterator[dict]:
    """Generator of point tables for a stream of capture chunks (see ``Synchronizer``)."""
    sync = synchronizer or Synchronizer(config)
    for chunk in chunks:
        yield from sync.feed(chunk)
    yield from sync.finish()
