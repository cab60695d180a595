"""Mirror angle of every point from the encoder stream (paper §4, improved).

The paper attaches the encoder sample closest in time; at 200 RPM one 1 kHz sample period is
1.2°, so that alone costs up to 0.6°. Here each point gets the angle at its own time by linear
interpolation between the two bracketing samples of the count unwrapped across the zero pulse,
after an optional local quadratic fit over a few samples that removes most of the count
quantisation (one count is 0.0237°). The count is the floor of the continuous position, so
the unbiased angle of a count c is ``2π (c + count_offset) / N`` with ``count_offset = 0.5``.
Points without bracketing samples closer than ``max_gap_s`` (or across a homing jump) get NaN
and a flag; nothing is guessed.

``EncoderTrack`` holds a sliding window of samples (sorted, de-duplicated by ``time_us``),
so captures of any length stream in bounded memory.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from toolkit.constants import COUNTS_PER_REV
from toolkit.io.encoder import FLAG_HOMED, FLAG_PPS, EncoderSamples

log = logging.getLogger(__name__)


@dataclass
class EncoderStats:
    """Encoder stream health, over finalised samples."""

    received: int = 0
    malformed: int = 0
    out_of_range: int = 0  # count outside [0, counts_per_rev): rejected
    wild_time: int = 0  # controller time that does not follow from the sequence number: rejected
    duplicates: int = 0
    reorders: int = 0
    drops: int = 0
    seq_anomalies: int = 0
    gaps: int = 0  # intervals longer than max_gap
    longest_gap_s: float = 0.0
    unhomed: int = 0
    pps_edges: int = 0
    pps_gaps: int = 0  # whole seconds without a PPS rising edge (set by pps_summary)
    rpm: list = field(default_factory=list)  # (t, rpm) decimated series


@dataclass(frozen=True)
class AngleTable:
    """Encoder samples ready for interpolation: times (s), unbiased smoothed position in
    revolutions, intervals without an angle (too long or across a homing change), homed flags."""

    ts: np.ndarray
    rev: np.ndarray
    bad: np.ndarray
    all_homed: bool
    homed: np.ndarray

    def no_angle_mask(self) -> np.ndarray:
        """True at i when there is no angle between samples i and i + 1 (one entry per sample)."""
        mask = np.zeros(self.ts.size, bool)
        mask[self.bad] = True
        return mask

    def slopes(self) -> np.ndarray:
        """Revolutions per second of each interval, computed as `np.interp` does (same bits)."""
        if self.ts.size < 2:
            return np.zeros(0)
        return (self.rev[1:] - self.rev[:-1]) / (self.ts[1:] - self.ts[:-1])

    def angle_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(angle rad in [0, 2π) or NaN, ok mask, homed mask) at controller times `t_s`."""
        t_s = np.asarray(t_s, np.float64)
        ts = self.ts
        if ts.size < 2:
            return np.full(t_s.shape, np.nan), np.zeros(t_s.shape, bool), np.zeros(t_s.shape, bool)
        ang = np.interp(t_s, ts, self.rev)  # linear between the bracketing samples
        ang -= np.floor(ang)  # mod 1 via floor: several times faster than np.mod
        ang *= 2 * np.pi
        np.clip(ang, 0.0, np.nextafter(2 * np.pi, 0.0), out=ang)
        if t_s.size and t_s.min() >= ts[0] and t_s.max() <= ts[-1]:
            ok = np.ones(t_s.shape, bool)
        else:
            ok = (t_s >= ts[0]) & (t_s <= ts[-1])
        if self.bad.size:  # intervals too long or across a homing jump: no angle there
            i = np.searchsorted(ts, t_s, side="right") - 1
            ok &= ~np.isin(i, self.bad)
        if not ok.all():
            ang[~ok] = np.nan
        if self.all_homed:
            h = np.ones(t_s.shape, bool)
        else:
            i = np.clip(np.searchsorted(ts, t_s, side="right") - 1, 0, ts.size - 2)
            h = self.homed[i] & self.homed[i + 1]
        return ang, ok, h


def local_quadratic(t: np.ndarray, y: np.ndarray, window: int) -> np.ndarray:
    """Value at each t of a least-squares quadratic fitted over `window` neighbouring samples."""
    n = t.shape[0]
    if window < 3 or n < window:
        return y.copy()
    h = window // 2
    centre = np.clip(np.arange(n), h, n - 1 - h)  # windows stay inside the array at the ends
    idx = centre[:, None] + np.arange(-h, window - h)[None, :]
    tw = t[idx] - t[:, None]
    yw = y[idx] - y[:, None]
    t2 = tw * tw
    s0 = float(window)
    s1, s2, s3, s4 = tw.sum(1), t2.sum(1), (t2 * tw).sum(1), (t2 * t2).sum(1)
    b0, b1, b2 = yw.sum(1), (yw * tw).sum(1), (yw * t2).sum(1)
    # Cramer's rule for the constant term of [s0 s1 s2; s1 s2 s3; s2 s3 s4] c = [b0 b1 b2]
    det = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
    num = b0 * (s2 * s4 - s3 * s3) - s1 * (b1 * s4 - s3 * b2) + s2 * (b1 * s3 - s2 * b2)
    out = y.copy()
    ok = np.abs(det) > 1e-12 * np.maximum(s4, 1e-300) ** 1.5
    out[ok] = y[ok] + num[ok] / det[ok]
    return out


class EncoderTrack:
    """Sliding window of encoder samples with unwrapped, optionally smoothed counts."""

    def __init__(self, counts_per_rev: int = COUNTS_PER_REV, rate_hz: float = 1000.0, max_gap_s: float = 0.005,
                 smooth_window: int = 9, count_offset: float = 0.5, reorder_window_s: float = 0.2) -> None:
        self.n = int(counts_per_rev)
        self.period_us = 1e6 / rate_hz
        self.max_gap_us = max_gap_s * 1e6
        self.window = int(smooth_window)
        self.count_offset = float(count_offset)
        self.reorder_us = reorder_window_s * 1e6
        self.time_us = np.zeros(0, np.int64)
        self.count = np.zeros(0, np.int64)
        self.flags = np.zeros(0, np.uint8)
        self.seq = np.zeros(0, np.int64)
        self.host = np.zeros(0, np.float64)
        self.stats = EncoderStats()
        self._arrival_max = -1
        self._final_upto = -(1 << 62)  # samples up to this time have entered the statistics
        self._last_final: tuple[int, int] | None = None  # (time_us, seq) of the last finalised sample
        self._unwrap_base: tuple[int, int, float] | None = None  # (time_us, raw count, unwrapped) anchor
        self._y: np.ndarray | None = None
        self._ys: np.ndarray | None = None  # smoothed counts, cached like _y
        self._seg: np.ndarray | None = None
        self._tab: AngleTable | None = None
        self._rpm_next = -np.inf
        self._seq_ref: int | None = None  # time_us / period − seq (mod 2³²) of the stream, see plausible_times

    # ----------------------------------------------------------------------------- ingest
    def plausible_times(self, s: EncoderSamples) -> np.ndarray:
        """Mask of the samples whose controller time agrees with their sequence number.

        The controller sends one packet per period and counts them, so ``time_us / period − seq``
        (mod 2³²) is one constant for the stream (a new one after a controller restart). A packet
        whose time breaks it (a corrupted or garbage time_us) would put a wrong count at a wrong
        time and shift the host-clock map; it is rejected and counted (``wild_time``). Judged only
        when most samples of the batch agree on the constant (a wrong encoder rate in the config
        leaves every sample alone).
        """
        n = len(s)
        ok = np.ones(n, bool)
        if n == 0:
            return ok
        k = (np.rint(s.time_us.astype(np.float64) / self.period_us).astype(np.int64) - s.seq.astype(np.int64)) \
            % (1 << 32)
        vals, cnt = np.unique(k, return_counts=True)
        top, share = int(vals[np.argmax(cnt)]), cnt.max() / n
        if n >= 5:
            if share < 0.5:
                return ok  # no common constant in this batch: nothing to judge against
            self._seq_ref = top  # the first one, or a new one after a controller restart
        if self._seq_ref is None:
            return ok
        d = (k - self._seq_ref + (1 << 31)) % (1 << 32) - (1 << 31)
        ok = np.abs(d) <= 1
        self.stats.wild_time += int(n - ok.sum())
        self.stats.received += int(n - ok.sum())  # received, though not added
        return ok

    def add(self, s: EncoderSamples) -> None:
        """Add samples in arrival order (duplicates and reordering are handled here)."""
        self.stats.received += len(s)
        self.stats.malformed += s.n_malformed
        if len(s) == 0:
            return
        wild = s.count >= self.n  # no position of this encoder (e.g. 0xFFFFFFFF): never a sample
        if np.any(wild):
            self.stats.out_of_range += int(wild.sum())
            s = s.select(~wild)
            if len(s) == 0:
                return
        t = s.time_us.astype(np.int64)
        runmax = np.maximum.accumulate(np.r_[self._arrival_max, t])[:-1]
        self.stats.reorders += int(np.sum(t < runmax))
        self._arrival_max = int(max(self._arrival_max, t.max()))
        late = t <= self._final_upto
        if np.any(late):  # behind the finalised part: duplicate or too late to use
            self.stats.duplicates += int(np.isin(t[late], self.time_us).sum())
            keep = ~late
            s = s.select(keep)
            t = t[keep]
        allt = np.concatenate([self.time_us, t])
        order = np.argsort(allt, kind="stable")
        ut, first = np.unique(allt[order], return_index=True)
        self.stats.duplicates += int(allt.size - ut.size)
        sel = order[first]
        cat = lambda a, b: np.concatenate([a, b])[sel]  # noqa: E731
        self.count = cat(self.count, s.count.astype(np.int64))
        self.flags = cat(self.flags, s.flags.astype(np.uint8))
        self.seq = cat(self.seq, s.seq.astype(np.int64))
        host = s.host_time if s.host_time is not None else np.full(len(s), np.nan)
        self.host = cat(self.host, host)
        self.time_us = ut
        self._y = None
        self._ys = None
        self._tab = None

    @property
    def max_time_s(self) -> float:
        """Latest sample time (controller s), −inf when empty."""
        return float(self.time_us[-1]) * 1e-6 if self.time_us.size else -np.inf

    # ----------------------------------------------------------------------------- unwrap
    def _unwrapped(self) -> tuple[np.ndarray, np.ndarray]:
        """Unwrapped counts and segment ids (a new segment after a gap or a homing change)."""
        if self._y is not None:
            return self._y, self._seg
        t, c, n = self.time_us, self.count, self.n
        if t.size == 0:
            self._y, self._seg = np.zeros(0), np.zeros(0, np.int64)
            return self._y, self._seg
        d = np.diff(c)
        dt = np.diff(t).astype(np.float64)
        d = np.mod(d + n // 2, n) - n // 2
        rate = np.median(d[dt <= 1.5 * self.period_us] / dt[dt <= 1.5 * self.period_us]) if np.any(
            dt <= 1.5 * self.period_us) else 0.0
        d = d + n * np.rint((rate * dt - d) / n)  # whole revolutions lost in a long gap
        y = np.concatenate([[0.0], np.cumsum(d)]) + c[0]
        if self._unwrap_base is not None:  # keep the unwrapped count continuous across calls
            bt, bc, by = self._unwrap_base
            j = np.searchsorted(t, bt)
            if j < t.size and t[j] == bt:
                y += by - y[j]
        homed = (self.flags & FLAG_HOMED) != 0
        brk = (dt > self.max_gap_us) | (homed[1:] != homed[:-1])
        seg = np.concatenate([[0], np.cumsum(brk)])
        self._y, self._seg = y, seg
        return y, seg

    def _smoothed(self) -> np.ndarray:
        if self._ys is not None:
            return self._ys
        self._ys = self._smooth()
        return self._ys

    def _smooth(self) -> np.ndarray:
        y, seg = self._unwrapped()
        if self.window < 3 or y.size == 0:
            return y
        ts = self.time_us.astype(np.float64) * 1e-6
        out = y.copy()
        bounds = np.flatnonzero(np.diff(seg)) + 1
        for a, b in zip(np.r_[0, bounds], np.r_[bounds, y.size], strict=True):  # one fit per segment
            if b - a >= self.window:
                t0 = ts[a]
                out[a:b] = local_quadratic((ts[a:b] - t0) * 1e3, y[a:b], self.window)
        return out

    # ----------------------------------------------------------------------------- query
    def table(self) -> AngleTable:
        """The interpolation table of the samples held now (immutable: later samples do not
        change it, so angles can be computed from it in another thread)."""
        if self._tab is not None:
            return self._tab
        if self.time_us.size < 2:
            self._tab = AngleTable(np.zeros(0), np.zeros(0), np.zeros(0, np.int64), False, np.zeros(0, bool))
            return self._tab
        _, seg = self._unwrapped()
        ys = self._smoothed()
        ts = self.time_us.astype(np.float64) * 1e-6
        bad = np.flatnonzero((np.diff(self.time_us) > self.max_gap_us) | (seg[1:] != seg[:-1]))
        homed = (self.flags & FLAG_HOMED) != 0
        self._tab = AngleTable(ts, (ys + self.count_offset) * (1.0 / self.n), bad, bool(homed.all()), homed)
        return self._tab

    def angle_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(angle rad in [0, 2π) or NaN, ok mask, homed mask) at controller times `t_s`."""
        return self.table().angle_at(t_s)

    # ----------------------------------------------------------------------------- housekeeping
    def finalise(self, upto_s: float | None = None) -> None:
        """Enter samples older than `upto_s` (default: latest − reorder window) into the statistics."""
        if self.time_us.size == 0:
            return
        lim = (self.time_us[-1] - self.reorder_us) if upto_s is None else upto_s * 1e6
        j = int(np.searchsorted(self.time_us, lim, side="right"))
        a = int(np.searchsorted(self.time_us, self._final_upto, side="right"))
        if j <= a:
            return
        t = self.time_us[a:j]
        seq = self.seq[a:j]
        if self._last_final is not None:
            t = np.r_[self._last_final[0], t]
            seq = np.r_[self._last_final[1], seq]
        if t.size >= 2:
            dt = np.diff(t)
            exp = np.rint(dt / self.period_us).astype(np.int64)
            dseq = np.mod(np.diff(seq), 1 << 32)
            self.stats.drops += int(np.sum(np.maximum(exp - 1, 0)))
            self.stats.seq_anomalies += int(np.sum(dseq != exp))
            g = dt > self.max_gap_us
            self.stats.gaps += int(g.sum())
            if dt.size:
                self.stats.longest_gap_s = max(self.stats.longest_gap_s, float(dt.max()) * 1e-6)
        fl = self.flags[a:j]
        self.stats.unhomed += int(np.sum((fl & FLAG_HOMED) == 0))
        # PPS: rising edges of the PPS-high flag; a whole second without one is a PPS gap
        pps = (self.flags[max(a - 1, 0):j] & FLAG_PPS) != 0
        if a == 0:
            pps = np.r_[False, pps]
        edges = np.flatnonzero(pps[1:] & ~pps[:-1])
        self.stats.pps_edges += int(edges.size)
        tsec = self.time_us[a:j] // 1_000_000
        if tsec.size:
            first_sec = getattr(self, "_pps_first", None)
            if first_sec is None:
                self._pps_first = int(tsec[0]) + 1
            self._pps_last = int(tsec[-1])
        self._rpm_series(a, j)
        self._final_upto = int(self.time_us[j - 1])
        self._last_final = (int(self.time_us[j - 1]), int(self.seq[j - 1]))

    def _rpm_series(self, a: int, j: int) -> None:
        """Rotation speed over 10-sample baselines of the smoothed count (quantisation averaged out)."""
        k = 10
        lo = max(a - k, 0)
        if j - lo <= k:
            return
        ys = self._smoothed()[lo:j]
        t_us = self.time_us[lo:j]
        _, seg = self._unwrapped()
        seg = seg[lo:j]
        dt = (t_us[k:] - t_us[:-k]) * 1e-6
        rpm = (ys[k:] - ys[:-k]) / self.n / dt * 60.0
        mid = (t_us[k:] + t_us[:-k]) * 0.5e-6
        good = (seg[k:] == seg[:-k]) & (dt < (k + 2) * self.period_us * 1e-6) & (t_us[k:] > self._final_upto)
        rpm, mid = rpm[good], mid[good]
        step = max(1, int(0.1 / (self.period_us * 1e-6)))
        self.stats.rpm.extend(zip(mid[::step].tolist(), rpm[::step].tolist(), strict=True))
        if len(self.stats.rpm) > 20000:
            self.stats.rpm = self.stats.rpm[::2]
        if rpm.size:
            self._rpm_acc = getattr(self, "_rpm_acc", [])
            self._rpm_acc.append((float(np.sum(rpm)), float(np.sum(rpm**2)), int(rpm.size), float(rpm.min()),
                                  float(rpm.max())))

    def pps_summary(self) -> dict:
        """PPS rising edges seen in the encoder flags and whole seconds that lack one."""
        first, last = getattr(self, "_pps_first", None), getattr(self, "_pps_last", None)
        expected = 0 if first is None or last is None else max(0, last - first + 1)
        self.stats.pps_gaps = max(0, expected - self.stats.pps_edges)
        return {"edges": self.stats.pps_edges, "expected": expected, "gaps": self.stats.pps_gaps}

    def rpm_summary(self) -> dict:
        """Mean, std, min, max of the rotation speed (RPM) over finalised samples."""
        acc = getattr(self, "_rpm_acc", [])
        n = sum(a[2] for a in acc)
        if n == 0:
            return {"mean": None, "std": None, "min": None, "max": None}
        s1, s2 = sum(a[0] for a in acc), sum(a[1] for a in acc)
        mean = s1 / n
        return {"mean": mean, "std": float(np.sqrt(max(s2 / n - mean**2, 0.0))), "min": min(a[3] for a in acc),
                "max": max(a[4] for a in acc)}

    def trim(self, before_s: float) -> None:
        """Forget finalised samples older than `before_s` (keeps one anchor for unwrapping)."""
        lim = min(before_s * 1e6, self._final_upto)
        j = int(np.searchsorted(self.time_us, lim, side="left")) - max(self.window, 2)
        if j <= 0:
            return
        y, _ = self._unwrapped()
        self._unwrap_base = (int(self.time_us[j]), int(self.count[j]), float(y[j]))
        for name in ("time_us", "count", "flags", "seq", "host"):
            setattr(self, name, getattr(self, name)[j:])
        self._y = None
        self._ys = None
        self._tab = None
