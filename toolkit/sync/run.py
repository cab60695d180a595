"""`sync_capture`: capture file in, point table + health JSON + timing series out (paper §4).

The one place where the sync stage meets files: readers from ``toolkit.io.capture``, the
streamed Parquet writer ``toolkit.io.tables.PointTableWriter`` (atomic, row groups), and the
JSON/series writers. ``POINTS.parquet`` gets ``POINTS.health.json`` and
``POINTS.timing.parquet`` (Fig. 7 series: one row per arrival, signals held between samples)
beside it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from toolkit.errors import InputError
from toolkit.io.atomic import atomic_paths, remove_stale_parts, write_json_atomic
from toolkit.io.capture import CaptureChunk, open_capture
from toolkit.io.tables import PointTableWriter, write_table
from toolkit.sync.pipeline import PointJob, SyncConfig, Synchronizer

log = logging.getLogger(__name__)

#: Columns of the synced point table (DESIGN.md §4). Non-nullable: a missing angle is NaN plus a
#: flag, never a null, and Parquet then needs no definition levels (a third of the plain write cost).
POINT_SCHEMA = pa.schema([pa.field(name, typ, nullable=False) for name, typ in (
    ("t", pa.float64()), ("x", pa.float64()), ("y", pa.float64()), ("z", pa.float64()),
    ("intensity", pa.float32()), ("angle", pa.float64()), ("flags", pa.uint16()))])


@dataclass
class SyncResult:
    """What a sync run wrote and its health summary."""

    points: Path
    health_path: Path
    timing_path: Path
    health: dict


class _Worker:
    """Apply `fn` to queued items in order, in one thread, behind a bounded queue (the heavy NumPy,
    compiled and Parquet work inside releases the GIL, so workers overlap). The first error stops
    the work and is re-raised in the producer at its next `put` or at exit. Leaving the `with`
    block on an exception (Ctrl-C included) drops the queued items and still waits for the one in
    hand, so nothing touches the output after the block."""

    def __init__(self, fn: Callable[[object], None], name: str, depth: int = 2) -> None:
        self.fn = fn
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self.error: BaseException | None = None
        self.cancelled = False
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        try:
            while True:
                item = self.q.get()
                if item is None:
                    return
                if self.error is None and not self.cancelled:
                    try:
                        self.fn(item)
                    except BaseException as exc:  # re-raised in the producer thread
                        self.error = exc
        finally:
            self.done.set()

    def put(self, item: object) -> None:
        if self.error is not None:
            raise self.error
        self.q.put(item)

    def __enter__(self) -> _Worker:
        self.thread.start()
        return self

    def _finish(self) -> None:
        """Send the end marker and wait for the thread (an Event, not `Thread.join`: in Python
        3.11 an interrupted join leaves `is_alive()` false while the thread still runs)."""
        sent = False
        while not self.done.is_set():
            if not sent:
                with contextlib.suppress(queue.Full):
                    self.q.put_nowait(None)
                    sent = True
            self.done.wait(0.05 if sent else 0.005)

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.cancelled = exc_type is not None
        try:
            self._finish()
        except BaseException:  # interrupted while waiting: drop the rest, wait for the item in hand
            self.cancelled = True
            self._finish()
            raise
        if self.error is not None and exc_type is None:
            raise self.error
        return False


class _Prefetch:
    """Iterate `items` in a background thread, at most `depth` ahead (reading and decoding the
    next chunk overlaps the synchronisation of this one: the heavy NumPy work releases the GIL)."""

    _END = object()

    def __init__(self, items: Iterable, depth: int = 2) -> None:
        self.items = items
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="sync-reader", daemon=True)

    def _run(self) -> None:
        try:
            for item in self.items:
                if self.stop.is_set():
                    return
                self.q.put((item, None))
            self.q.put((self._END, None))
        except BaseException as exc:  # re-raised in the consumer, with its own traceback
            self.q.put((self._END, exc))

    def __iter__(self) -> Iterator:
        self.thread.start()
        try:
            while True:
                item, exc = self.q.get()
                if exc is not None:
                    raise exc
                if item is self._END:
                    return
                yield item
        finally:
            self.stop.set()
            while self.thread.is_alive():  # unblock a producer waiting on a full queue
                try:
                    self.q.get(timeout=0.05)
                except queue.Empty:
                    pass


def _build_into(job: PointJob | dict, writer: _Worker) -> None:
    tab = job.build() if isinstance(job, PointJob) else job
    if tab is not None:
        writer.put(tab)


def sidecar_paths(out: str | os.PathLike) -> tuple[Path, Path]:
    """(health JSON, timing series) paths beside a point table."""
    out = Path(out)
    stem = out.name[: -len(out.suffix)] if out.suffix else out.name
    return out.with_name(stem + ".health.json"), out.with_name(stem + ".timing.parquet")


def timing_series(h: dict) -> dict[str, np.ndarray]:
    """Merge the Fig. 7 series of both streams in arrival order, holding each signal between samples."""
    lv, en = h["fig7"]["livox"], h["fig7"]["encoder"]
    lh, eh = np.asarray(lv["host"], float), np.asarray(en["host"], float)
    if lh.size == 0 and eh.size == 0:
        return {k: np.zeros(0) for k in ("t_host", "controller_time_s", "pps", "livox_fraction_s",
                                         "helper_register_s", "robust_second_s")}
    host = np.concatenate([lh, eh])
    order = np.argsort(host, kind="stable")
    host = host[order]
    is_l = order < lh.size

    def held(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        idx = np.maximum.accumulate(np.where(mask, np.arange(mask.size), -1))
        src = np.full(mask.size, np.nan)
        src[mask] = values
        return np.where(idx >= 0, src[np.maximum(idx, 0)], np.nan)

    def f(v):
        return np.array([np.nan if x is None else x for x in v], float)

    n_l = is_l.sum()
    return {"t_host": host - host[0],
            "controller_time_s": held(np.asarray(en["time"], float), ~is_l),
            "pps": held(np.asarray(en["pps"], float), ~is_l),
            "livox_fraction_s": held(np.asarray(lv["frac"], float)[:n_l], is_l),
            "helper_register_s": held(f(lv["helper"])[:n_l], is_l),
            "robust_second_s": held(f(lv["robust"])[:n_l], is_l)}


def sync_capture(capture: str | os.PathLike, out: str | os.PathLike, config: SyncConfig | None = None,
                 encoder_log: str | os.PathLike | None = None,
                 progress: Callable[[Iterable[CaptureChunk]], Iterator[CaptureChunk]] | None = None,
                 compression: str = "fast", **reader_options) -> SyncResult:
    """Run ingest + timestamp repair + angle association on a capture file (streamed, atomic).

    `compression` is the Parquet codec (`toolkit.io.tables.CODECS`): "fast" by default (plain
    coordinates, compressed time/intensity/flags), "lz4" ~30 % smaller and twice as slow to
    write, "zstd" smaller still.
    """
    opts = dict(reader_options)
    if encoder_log is not None:
        opts["encoder_log"] = encoder_log
    if config is not None and config.lidar and "lidar" not in opts:  # the device filter is the reader's
        opts["lidar"] = config.lidar
    reader = open_capture(capture, **opts)
    sync = Synchronizer(config, deferred=True)
    chunks = _Prefetch(reader.iter_chunks())
    if progress is not None:
        chunks = progress(chunks)
    health_path, timing_path = sidecar_paths(out)
    remove_stale_parts(out)  # a killed earlier run on this output left its temporary files
    inputs = {"capture": capture} if Path(capture).is_file() else {}
    if encoder_log is not None:
        inputs["encoder"] = encoder_log
    # the three files are written under temporary names and renamed together at the end
    with atomic_paths([out, health_path, timing_path]) as (tmp_out, tmp_health, tmp_timing):
        h = _run(sync, chunks, capture, tmp_out, compression, inputs, reader_options)
        h["reader"] = dict(getattr(reader, "stats", {}))
        h["warnings"] = h.get("warnings", []) + _reader_warnings(h["reader"])
        write_table(tmp_timing, timing_series(h))
        h = {"capture": str(capture), "points": str(out), "timing_series": timing_path.name, **h}
        h.pop("fig7")
        write_json_atomic(tmp_health, h)
    return SyncResult(Path(out), health_path, timing_path, h)


def _reader_warnings(stats: dict) -> list[str]:
    """What the capture reader left out, as health warnings (counts are in ``reader``)."""
    out = []
    if stats.get("livox_unsupported_timestamp_type"):
        out.append(f"{stats['livox_unsupported_timestamp_type']} Livox packets of an unsupported timestamp type "
                   f"dropped")
    if stats.get("livox_invalid_packets"):
        out.append(f"{stats['livox_invalid_packets']} malformed Livox packets (implausible stamps or points) rejected")
    if stats.get("livox_other_device_packets"):
        others = {k: v for k, v in stats.get("livox_devices", {}).items() if k != stats.get("livox_device")}
        out.append(f"{stats['livox_other_device_packets']} packets of other Livox devices left out "
                   f"({', '.join(f'{k}: {v}' for k, v in sorted(others.items()))}); this output is "
                   f"{stats.get('livox_device')} (choose with --lidar)")
    for w in out:
        log.warning("%s", w)
    return out


def _run(sync: Synchronizer, chunks, capture, out: Path, compression: str, inputs: dict, reader_options: dict
         ) -> dict:
    """The four-thread pass over the capture into the point table `out`; returns the health."""
    with PointTableWriter(out, schema=POINT_SCHEMA, metadata={"capture": str(capture), "stage": "sync"},
                          compression=compression, writer_options={"write_statistics": ["t"]},
                          inputs=inputs) as w, \
            _Worker(w.write, "sync-parquet-writer") as writer, \
            _Worker(lambda job: _build_into(job, writer), "sync-point-builder") as builder:
        # four stages on their own threads: read+decode (prefetch) → timestamps and batches (here)
        # → per-point coordinates, times, angles (builder) → Parquet encode (writer)
        for chunk in chunks:
            for job in sync.feed(chunk):
                builder.put(job)
        for job in sync.finish():
            builder.put(job)
        if sync.c["livox_packets"] and not sync.track.stats.received:
            raise InputError(f"{capture}: {sync.c['livox_packets']} Livox packets but no encoder packets "
                             f"(UDP port {reader_options.get('encoder_port', 10001)}): without the controller "
                             f"clock neither the whole seconds nor the mirror angle can be found")
    if not sync.c["points_written"] and not sync.cfg.allow_empty:  # (the workers are done here)
        c = sync.c
        raise InputError(f"{capture}: no points synchronised ({c['livox_packets']} Livox packets: "
                         f"{c['prelock_excluded']} before PPS lock, {c['unresolved_packets']} without a whole "
                         f"second, {c['points_empty']} empty returns); check the ports and options, or allow "
                         f"an empty result (allow_empty)")
    return sync.health()
