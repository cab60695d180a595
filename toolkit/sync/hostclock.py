"""Steps of the host clock (leap seconds, NTP steps, a user setting the date) found and undone.

The host arrival times of a pcap only serve to find the whole second of each Livox packet
(``toolkit.sync.timestamps``): S = round(host + offset − fraction − lag), with ``offset`` the
controller-minus-host clock offset measured on the encoder packets. A step of the host clock
by Δ mid-capture moves every later arrival by Δ; without a correction every packet near the step
gets a whole second that is off by round(Δ) — a silent error of whole seconds and of the mirror angle.

The encoder packets carry the controller clock, which never steps, so the step shows in their
offset ``o = time_us/1e6 − host`` (in arrival order, which the capture file keeps even when its
timestamps go backwards). Network latency only ever lowers ``o`` (packets arrive late, never
early), so:

- a rise of ``o`` above the upper envelope of the preceding ``window`` samples by more than
  ``threshold_s`` is a step back of the host clock (no latency can cause it);
- a fall of the envelope of the *following* ``window`` samples below that of the preceding ones
  by more than ``threshold_s`` is a step forward (one late packet or a burst after a stall
  recovers within the window; a step does not).

A candidate is confirmed, and the step measured, by the upper quartiles of the offsets of the
`window` samples before and after it (exact to the jitter of the faster packets; a single packet
with a wild controller time is no step). Every later arrival of both streams is re-anchored by it (``host += correction``);
Livox packets that arrived between the last encoder packet before the step and the first after it
go to the side whose host time they are closer to. Chunks are held until the following
``window`` encoder samples have arrived, so a step near a chunk boundary is seen like any other.
Steps smaller than ``threshold_s`` need no correction: they look like a change of the transit
lag, which the robust estimator follows.

Captures without a common arrival order of both streams (LVX, bags: no file offsets) pass unchanged.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from toolkit.io.capture import CaptureChunk

log = logging.getLogger(__name__)


def _running_max_ahead(a: np.ndarray, w: int) -> np.ndarray:
    """max(a[i:i+w]) for every i (shorter windows at the end), in O(n): the van Herk / Gil-Werman
    block scheme — prefix maxima within blocks of w, suffix maxima within blocks, one of each
    covers any window. (Hand-written: scipy.ndimage's maximum_filter1d does the same, but importing
    scipy.ndimage costs ~0.4 s of start-up per run.)"""
    n = a.size
    m = -(-n // w) * w + w  # whole blocks, one spare so every window has its prefix block
    pad = np.full(m, -np.inf)
    pad[:n] = a
    blocks = pad.reshape(-1, w)
    prefix = np.maximum.accumulate(blocks, axis=1).reshape(-1)
    suffix = np.maximum.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].reshape(-1)
    i = np.arange(n)
    return np.maximum(suffix[i], prefix[i + w - 1])


def _window_max(a: np.ndarray, window: int, ahead: bool) -> np.ndarray:
    """max(a[i:i+window]) (ahead, shorter at the end) or max(a[i-window:i]) (behind, shorter at the
    start, −inf with nothing behind)."""
    n = a.size
    if n == 0:
        return a.copy()
    fwd = _running_max_ahead(np.asarray(a, np.float64), window)
    if ahead:
        return fwd
    out = np.empty(n)
    out[0] = -np.inf
    k = min(window, n)
    out[1:k] = np.maximum.accumulate(a[: k - 1])
    if n > window:
        out[window:] = fwd[: n - window]
    return out


class HostClockSteps:
    """Find and undo host-clock steps in a stream of capture chunks (see the module docstring)."""

    def __init__(self, threshold_s: float = 0.1, window: int = 50, min_behind: int = 10) -> None:
        self.threshold_s = float(threshold_s)
        self.window = int(window)
        self.min_behind = int(min_behind)
        self.max_held = 4  # chunks held at most for the look-ahead
        self.correction = 0.0  # added to the host times of arrivals after the latest step
        self._pending: list[CaptureChunk] = []
        self._enc_keys: list[np.ndarray] = []  # per pending chunk: encoder arrival keys
        self._tail = np.zeros(0)  # corrected offsets of the last judged encoder samples
        self.steps: list[dict] = []
        self.n_steps = 0
        self.reanchored = {"livox": 0, "encoder": 0}

    @staticmethod
    def _keys(chunk: CaptureChunk) -> tuple[np.ndarray | None, np.ndarray | None]:
        lk = None if chunk.lidar is None else chunk.lidar.file_offset
        enc = chunk.encoder
        ek = chunk.encoder_offset if enc is not None else np.zeros(0, np.int64)
        return lk, ek

    def _usable(self, chunk: CaptureChunk) -> bool:
        lk, ek = self._keys(chunk)
        enc = chunk.encoder
        return (ek is not None and (enc is None or enc.host_time is not None)
                and (chunk.lidar is None or len(chunk.lidar) == 0 or (lk is not None and lk[0] >= 0)))

    def feed(self, chunk: CaptureChunk) -> list[CaptureChunk]:
        """Chunks (corrected copies) that became final; the rest is held for the look-ahead."""
        if not self._usable(chunk):
            return [*self._release(final=True), chunk]
        self._pending.append(chunk)
        # bounded memory: a capture whose encoder stream stopped gets no more look-ahead; judge
        # what is held with what there is rather than hold the rest of the capture
        return self._release(final=len(self._pending) > self.max_held)

    def finish(self) -> list[CaptureChunk]:
        """Everything still held (end of the capture: the look-ahead is what there is)."""
        return self._release(final=True)

    # --------------------------------------------------------------------------------------
    def _release(self, final: bool) -> list[CaptureChunk]:
        if not self._pending:
            return []
        encs = [c.encoder for c in self._pending]
        counts = np.array([0 if e is None else len(e) for e in encs], np.int64)
        n = int(counts.sum())
        judged = n if final else n - self.window  # samples with their whole look-ahead
        ends = np.cumsum(counts)
        # a chunk is final when its samples and the first sample after it are judged
        k_rel = 0
        while k_rel < len(self._pending) and (final or ends[k_rel] + 1 <= judged):
            k_rel += 1
        if k_rel == 0:
            return []
        host = np.concatenate([e.host_time for e in encs if e is not None and len(e)] or [np.zeros(0)])
        ctrl = np.concatenate([e.time_us.astype(np.float64) * 1e-6 for e in encs if e is not None and len(e)]
                              or [np.zeros(0)])
        keys = np.concatenate([c.encoder_offset for c, e in zip(self._pending, encs, strict=True)
                               if e is not None and len(e)] or [np.zeros(0, np.int64)])
        cum = np.full(n, self.correction)
        m = int(ends[k_rel - 1])  # samples of the chunks released now
        if m:
            cum = self._detect(host, ctrl, keys, cum, m)
        out = []
        a = 0
        for c, cnt in zip(self._pending[:k_rel], counts[:k_rel], strict=True):
            out.append(self._apply(c, host, keys, cum, a, a + int(cnt)))
            a += int(cnt)
        if m:
            o = ctrl[:m] - (host[:m] + cum[:m])
            self._tail = np.r_[self._tail, o][-self.window:]
            self.correction = float(cum[m - 1])
        self._pending = self._pending[k_rel:]
        return out

    def _detect(self, host: np.ndarray, ctrl: np.ndarray, keys: np.ndarray, cum: np.ndarray, m: int) -> np.ndarray:
        """Cumulative correction per encoder sample; steps searched among the first `m` samples."""
        c = self._tail.size
        w, thr = self.window, self.threshold_s
        have = np.minimum(np.arange(c, c + cum.size), w) >= self.min_behind
        start = 0
        stale = True  # the offsets (and their candidates) change only when a step is applied
        while start < m:  # one pass per step found (steps are rare)
            if stale:
                o = np.r_[self._tail, ctrl - (host + cum)]
                behind = _window_max(o, w, ahead=False)[c:]
                ahead = _window_max(o, w, ahead=True)[c:]
                is_cand = have & ((o[c:] - behind > thr) | (ahead - behind < -thr))
                stale = False
            cand = np.flatnonzero(is_cand[start:m])
            if cand.size == 0:
                break
            s = start + int(cand[0])
            # the candidate is a step only if the level of the samples after it differs from the
            # level before it: upper quartiles, which neither a late packet nor a wild one moves
            # (a single packet with a garbage time would otherwise shift the rest of the capture)
            delta = float(np.percentile(o[c + s:c + s + w], 75) - np.percentile(o[max(0, c + s - w):c + s], 75))
            if abs(delta) <= thr:
                start = s + 1
                continue
            cum[s:] += delta
            stale = True
            self.n_steps += 1
            if len(self.steps) < 100:
                self.steps.append({"arrival_file_offset": int(keys[s]), "host_time_s": float(host[s]),
                                   "step_s": -delta})
            log.warning("host clock stepped by %+.3f s at host time %.3f (file offset %d): later arrivals "
                        "re-anchored on the controller clock", -delta, host[s], int(keys[s]))
            start = s + 1
        return cum

    def _apply(self, chunk: CaptureChunk, host: np.ndarray, keys: np.ndarray, cum: np.ndarray, a: int, b: int
               ) -> CaptureChunk:
        """The chunk with its host times re-anchored (a copy when anything changes)."""
        enc, lid = chunk.encoder, chunk.lidar
        changed = False
        if b > a and np.any(cum[a:b] != 0.0):
            enc = replace(enc, host_time=enc.host_time + cum[a:b])
            self.reanchored["encoder"] += int(np.count_nonzero(cum[a:b]))
            changed = True
        if lid is not None and len(lid) and cum.size == 0:  # no encoder sample held: the latest correction
            if self.correction != 0.0:
                lid = replace(lid, host_time=lid.host_time + self.correction)
                self.reanchored["livox"] += len(lid)
                changed = True
        elif lid is not None and len(lid):
            lk = lid.file_offset
            p = np.searchsorted(keys, lk)  # encoder samples that arrived before each packet
            n = cum.size
            before = np.where(p > 0, cum[np.maximum(p - 1, 0)], self.correction)
            after = np.where(p < n, cum[np.minimum(p, n - 1)], before)
            corr = before
            step = after != before  # a step between the encoder samples around this packet
            if np.any(step):
                hb = host[np.maximum(p - 1, 0)]
                ha = host[np.minimum(p, n - 1)]
                h = lid.host_time
                corr = np.where(step & (np.abs(h - ha) < np.abs(h - hb)), after, before)
            if np.any(corr != 0.0):
                lid = replace(lid, host_time=lid.host_time + corr)
                self.reanchored["livox"] += int(np.count_nonzero(corr))
                changed = True
        return replace(chunk, encoder=enc, lidar=lid) if changed else chunk

    def summary(self) -> dict:
        """Health section: the steps found and how many arrivals were re-anchored."""
        return {"steps": self.n_steps, "threshold_s": self.threshold_s, "step_list": self.steps,
                "reanchored_packets": dict(self.reanchored)}
