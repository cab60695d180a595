"""PPS timestamp repair (paper §4, Fig. 7): the whole second of every Livox packet.

The Livox zeroes its timer at every PPS rising edge, i.e. at every whole second of the mirror
controller's clock, so a packet carries only the fraction f (Livox-clock ns since the edge).
Its controller time is ``t = S + f / (rate·1e9)`` with S the whole second and ``rate`` the
Livox ticks per controller second (its oscillator drifts, ~tens of ppm).

Two ways to find S:

- ``HelperRegister`` — the paper's method. In arrival order, a helper register is loaded with
  the controller's whole second (from the latest encoder packet) when the fraction crosses
  0.5 s, incremented at every falling edge of the fraction (a drop of more than half a second;
  smaller decreases are reordering), and supervised against the
  controller at each 0.5 s crossing. Fragile: an overtaken packet from before a wrap makes a
  spurious falling edge, a lost PPS makes a missing one.
- ``HostClockMap`` + ``robust_whole_seconds`` — uses the host arrival times of both streams:
  the host→controller offset is the upper envelope of ``time_us/1e6 − host_time`` over encoder
  packets (minimum latency), so ``x = host + offset − f`` is ``S`` plus the packet's transit
  lag; the lag is estimated as a circular mean and S = round(x − lag). Correct whatever the
  arrival order, with drops, duplicates and fractions beyond 1 s (missed PPS).

``LidarRate`` measures ``rate`` at each wrap: the Livox keeps firing on its own clock through
the PPS reset, so the last packet before and the first after an edge are a whole number k of
packet intervals Δ apart: ``rate = (f_last + kΔ − f_first) / ((S' − S)·1e9)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

NS = 1_000_000_000
UNKNOWN = np.iinfo(np.int64).min


class HelperRegister:
    """The paper's helper-register reconstruction (§4, Fig. 7), run chunk by chunk in arrival order."""

    def __init__(self) -> None:
        self.prev_frac: int | None = None
        self.falls = 0  # falling edges seen so far
        self.load_value: int | None = None  # controller second loaded at the last 0.5 s crossing
        self.load_falls = 0
        self.corrections = 0  # supervision found the register off and reloaded it
        self.loads = 0
        self.first_load: tuple[int, int] | None = None
        self.series: list[tuple[int, int]] = []  # (falls, register) at each load, for Fig. 7

    def update(self, frac_ns: np.ndarray, controller_second: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Whole seconds for packets in arrival order (UNKNOWN before the first load).

        Returns (seconds, fall_count) where fall_count is the running number of falling edges
        (kept so packets before the first load can be filled in by ``backfill``).
        """
        f = np.asarray(frac_ns, np.int64)
        n = f.shape[0]
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        prev = np.concatenate([[f[0] if self.prev_frac is None else self.prev_frac], f[:-1]])
        fall = prev - f > NS // 2  # the sawtooth's falling edge (a small decrease is only reordering)
        c = self.falls + np.cumsum(fall)
        half = NS // 2
        load = (prev < half) & (f >= half) & (f - prev < half)  # the fraction moving forward through 0.5 s
        if self.prev_frac is None and f[0] >= half:
            load[0] = False
        idx = np.flatnonzero(load)
        seconds = np.full(n, UNKNOWN, np.int64)
        # value of the register at each load (the controller's whole second), falls at that load
        vals = np.asarray(controller_second, np.int64)[idx]
        lf = c[idx]
        if idx.size:
            first_ever = self.load_value is None
            if first_ever:
                self.first_load = (int(vals[0]), int(lf[0]))
                pv, pf = vals[0], lf[0]
            else:
                pv, pf = self.load_value, self.load_falls
            # supervision: what the register holds by counting edges since the previous load
            counted = np.r_[pv, vals[:-1]] + (lf - np.r_[pf, lf[:-1]])
            mism = counted != vals
            self.corrections += int(mism.sum())
            self.loads += int(idx.size)
            self.series.extend(zip(lf.tolist(), vals.tolist(), strict=True))
            del self.series[:-2000]
        # register at packet i: last load at or before i (or the carried one)
        last = np.maximum.accumulate(np.where(load, np.arange(n), -1))
        have = last >= 0
        seconds[have] = vals[np.searchsorted(idx, last[have])] + (c[have] - c[last[have]])
        if self.load_value is not None:
            seconds[~have] = self.load_value + (c[~have] - self.load_falls)
        if idx.size:
            self.load_value, self.load_falls = int(vals[-1]), int(lf[-1])
        self.prev_frac = int(f[-1])
        self.falls = int(c[-1])
        return seconds, c

    def backfill(self, fall_count: np.ndarray) -> np.ndarray:
        """Seconds for packets that arrived before the first load (counting edges backwards)."""
        if self.first_load is None:
            return np.full(fall_count.shape, UNKNOWN, np.int64)
        first_v, first_f = self.first_load
        return first_v - (first_f - fall_count)


class HostClockMap:
    """Host → controller clock offset from encoder packets (upper envelope per time bin)."""

    def __init__(self, bin_s: float = 0.5, keep_bins: int = 240) -> None:
        self.bin_s = bin_s
        self.keep_bins = keep_bins
        self.bins: dict[int, float] = {}

    def add(self, host_time: np.ndarray, controller_time: np.ndarray) -> None:
        """Add encoder packets (host arrival s, controller s)."""
        if host_time.size == 0:
            return
        off = controller_time - host_time
        b = np.floor(host_time / self.bin_s).astype(np.int64)
        order = np.argsort(b, kind="stable")
        ub, start = np.unique(b[order], return_index=True)
        mx = np.maximum.reduceat(off[order], start)
        for k, v in zip(ub.tolist(), mx.tolist(), strict=True):
            self.bins[k] = max(v, self.bins.get(k, -np.inf))
        if len(self.bins) > self.keep_bins:
            for k in sorted(self.bins)[: len(self.bins) - self.keep_bins]:
                del self.bins[k]

    @property
    def ready(self) -> bool:
        """True once any encoder packet has been seen."""
        return bool(self.bins)

    def offset(self, host_time: np.ndarray) -> np.ndarray:
        """Controller-minus-host offset at `host_time` (interpolated between bin centres)."""
        keys = np.array(sorted(self.bins), np.int64)
        vals = np.array([self.bins[k] for k in keys.tolist()])
        if keys.size >= 3:  # a bin with few packets can miss the envelope: use the max of neighbours
            vals = np.maximum(vals, np.minimum(np.r_[vals[1:], -np.inf], np.r_[-np.inf, vals[:-1]]))
        centres = (keys + 0.5) * self.bin_s
        return np.interp(host_time, centres, vals)


def circular_lag(x: np.ndarray) -> float:
    """Circular mean of x modulo 1 s, in (−0.5, 0.5]."""
    if x.size == 0:
        return 0.0
    ang = 2 * np.pi * np.mod(x, 1.0)
    return float(np.angle(np.mean(np.exp(1j * ang))) / (2 * np.pi))


def robust_whole_seconds(host_time: np.ndarray, frac_s: np.ndarray, clock: HostClockMap,
                         lag: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Whole seconds from host arrival times: (S, residual s, lag used)."""
    x = host_time + clock.offset(host_time) - frac_s
    if lag is None:
        lag = circular_lag(x)
    s = np.rint(x - lag).astype(np.int64)
    return s, x - lag - s, lag


@dataclass
class LidarRate:
    """Livox clock rate (ticks per controller second) measured at each PPS wrap."""

    packet_interval_ns: float | None
    max_ppm: float = 1000.0
    prior_ppm: float = 0.0  # assumed drift until a wrap has been measured
    rates: dict[int, float] = field(default_factory=dict)  # second S -> rate valid for [S, S')
    span: dict[int, int] = field(default_factory=dict)  # second S -> S' (next second with packets)
    rejected: int = 0
    history: list = field(default_factory=list)  # every measured rate (one float per second)
    first_last: dict[int, tuple[int, int]] = field(default_factory=dict)  # S -> (min frac, max frac)

    def observe(self, seconds: np.ndarray, frac_ns: np.ndarray) -> None:
        """Record the fraction range of each second (any arrival order)."""
        if seconds.size == 0:
            return
        order = np.argsort(seconds, kind="stable")
        us, start = np.unique(seconds[order], return_index=True)
        mn = np.minimum.reduceat(frac_ns[order], start)
        mx = np.maximum.reduceat(frac_ns[order], start)
        for s, a, b in zip(us.tolist(), mn.tolist(), mx.tolist(), strict=True):
            old = self.first_last.get(s)
            self.first_last[s] = (a, b) if old is None else (min(a, old[0]), max(b, old[1]))

    def prior(self) -> float:
        """Median of the recent measured rates (1 + prior_ppm before any)."""
        if not self.rates:
            return 1.0 + self.prior_ppm * 1e-6
        keys = sorted(self.rates)[-20:]
        return float(np.median([self.rates[k] for k in keys]))

    def finalize(self, upto_second: int) -> None:
        """Measure the rate of every observed second S < upto_second whose successor is known."""
        secs = sorted(self.first_last)
        for s, s2 in zip(secs[:-1], secs[1:], strict=True):
            if s in self.rates or s2 > upto_second or s >= upto_second:
                continue
            if self.packet_interval_ns is None:
                continue
            f_last = self.first_last[s][1]
            f_first = self.first_last[s2][0]
            d = self.packet_interval_ns
            span = (s2 - s) * NS
            rho = self.prior()
            k = np.rint((rho * span + f_first - f_last) / d)
            rate = (f_last + k * d - f_first) / span
            ok = abs(rate - 1.0) < self.max_ppm * 1e-6 and (len(self.rates) < 3 or abs(rate - rho) < 50e-6)
            if ok:
                self.rates[s] = float(rate)
                self.span[s] = s2
                self.history.append(float(rate))
            else:
                self.rejected += 1
                log.debug("Livox rate at second %d rejected: %.1f ppm", s, (rate - 1) * 1e6)
        for s in secs:
            if s < upto_second - 30:
                self.first_last.pop(s, None)
        if len(self.rates) > 60:  # keep the recent ones (written packets are never older)
            for s in sorted(self.rates)[:-60]:
                self.rates.pop(s)
                self.span.pop(s, None)

    def rate_for(self, seconds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rate per packet, measured?) — seconds without their own rate get the median of the
        measured ones; "measured" is False only while no rate has been measured at all."""
        rho = self.prior()
        out = np.full(seconds.shape, rho)
        measured = np.zeros(seconds.shape, bool)
        if self.rates and seconds.size:
            keys = np.array(sorted(self.rates), np.int64)
            vals = np.array([self.rates[k] for k in keys.tolist()])
            ends = np.array([self.span[k] for k in keys.tolist()], np.int64)
            i = np.searchsorted(keys, seconds, side="right") - 1
            ok = i >= 0
            ok[ok] &= seconds[ok] < ends[i[ok]]
            out[ok] = vals[i[ok]]
            measured = np.ones(seconds.shape, bool)  # own rate, or the median of measured ones
        return out, measured

    def known(self, second: int) -> bool:
        """True once the rate of `second` is measured or can no longer be (rejected/no grid)."""
        return second in self.rates
