"""Scans from a ROS1/ROS2 bag (issue 16): `sensor_msgs/PointCloud2` or Livox `CustomMsg` as the
same `(points, t, intensity)` sequence as a scan folder (`toolkit.io.scans.ScanFolder`).

- PointCloud2: one message is one scan, at its header stamp; when the fields carry a per-point
  time (``t``, ``time``, ``timestamp``, ``offset_time``), the scan also keeps it (`point_times`)
  and its time is the message's last point time (the pose KISS-ICP reports is the sweep's end).
- Livox CustomMsg (0.1 s of a Mid-40 each): consecutive messages are joined into scans of
  `scan_period_s`, timed at their last point (a Mid-40 needs ≥ 0.5 s to cover its field of view).

The bag decoding is `toolkit.io.rosbag`'s (rosbags' AnyReader); this module only cuts scans.
Messages are read once to index them and once per scan, so a long bag is never held whole.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from toolkit.errors import InputError


def _pc2_scans(path: Path, topic: str | None) -> Iterator[tuple[np.ndarray, float, np.ndarray, np.ndarray | None]]:
    from toolkit.io.rosbag import _TIME_NAMES, _cloud_array, _connections, _messages, _reader

    with _reader(path) as r:
        conns = _connections(r, path, ("/PointCloud2",), topic, "PointCloud2")
        for k, (conn, _, raw) in enumerate(_messages(r, conns, path)):
            msg = r.deserialize(raw, conn.msgtype)
            arr = _cloud_array(msg, f"{path}: message {k} on {conn.topic}")
            stamp = int(msg.header.stamp.sec) + int(msg.header.stamp.nanosec) * 1e-9
            xyz = np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float64)
            inten = arr["intensity"].astype(np.float64) if "intensity" in arr.dtype.names else None
            tname = next((n for n in _TIME_NAMES if n in arr.dtype.names), None)
            pt = None
            if tname is not None:
                tv = arr[tname]
                pt = tv.astype(np.float64) * (1e-9 if tv.dtype.kind in "iu" else 1.0)
                if pt.size and np.nanmax(np.abs(pt)) < 1e6:  # relative to the stamp
                    pt = pt + stamp
            ok = np.isfinite(xyz).all(axis=1)
            t = float(np.nanmax(pt[ok])) if pt is not None and ok.any() else stamp
            yield xyz[ok], t, None if inten is None else inten[ok], None if pt is None else pt[ok]


def _custom_scans(path: Path, topic: str | None, period: float
                  ) -> Iterator[tuple[np.ndarray, float, np.ndarray, np.ndarray]]:
    from toolkit.io.rosbag import iter_livox_custom

    parts: list = []
    t_start = None
    for ch in iter_livox_custom(path, topic):
        if len(ch.t_ns) == 0:
            continue
        t = ch.t_ns * 1e-9
        if t_start is None:
            t_start = float(t[0])
        parts.append((ch.xyz, ch.reflectivity.astype(np.float64), t))
        if float(t[-1]) - t_start >= period:
            xyz = np.concatenate([p[0] for p in parts])
            inten = np.concatenate([p[1] for p in parts])
            tt = np.concatenate([p[2] for p in parts])
            ok = np.isfinite(xyz).all(axis=1) & (np.linalg.norm(xyz, axis=1) > 0)  # (0,0,0): no return
            yield xyz[ok], float(tt[-1]), inten[ok], tt[ok]
            parts, t_start = [], None


class BagScans:
    """The scans of one bag topic (PointCloud2, or CustomMsg joined per `scan_period_s`)."""

    def __init__(self, path: str | os.PathLike, topic: str | None = None, scan_period_s: float = 0.5):
        from toolkit.io.rosbag import custom_topics, list_topics

        self.path = Path(path)
        if not (np.isfinite(scan_period_s) and scan_period_s > 0):
            raise InputError(f"--scan-period: must be a positive number of seconds, got {scan_period_s}")
        topics = list_topics(self.path)
        self.kind = "custom" if (custom_topics(self.path) and not any(v.endswith("/PointCloud2") for v in topics.values())) \
            else "pointcloud2"
        if topic is not None and topic in topics:
            self.kind = "custom" if topics[topic].endswith("/CustomMsg") else "pointcloud2"
        self.topic, self.scan_period_s = topic, scan_period_s
        self.times = np.array([t for _, t, _, _ in self._iter()], dtype=np.float64)
        if len(self.times) == 0:
            raise InputError(f"{self.path}: no scans on {topic or 'any ' + self.kind + ' topic'}")
        bad = np.flatnonzero(np.diff(self.times) <= 0)
        if len(bad):
            raise InputError(f"{self.path}: scan {int(bad[0]) + 1} is not later than the one before "
                             f"({self.times[bad[0]]:.6f} then {self.times[bad[0] + 1]:.6f} s)")
        self.times_source = f"{self.path} ({self.kind})"
        self._it: Iterator | None = None
        self._next = 0

    def _iter(self):
        if self.kind == "custom":
            return _custom_scans(self.path, self.topic, self.scan_period_s)
        return _pc2_scans(self.path, self.topic)

    def __len__(self) -> int:
        return len(self.times)

    def read(self, k: int) -> tuple[np.ndarray, float, np.ndarray | None]:
        """Scan `k` as (points, t, intensity); in-order reads stream through the bag once."""
        if self._it is None or k < self._next:
            self._it, self._next = self._iter(), 0
        while True:
            xyz, t, inten, _ = next(self._it)
            self._next += 1
            if self._next - 1 == k:
                return xyz, t, inten

    def __getitem__(self, k: int) -> tuple[np.ndarray, float]:
        xyz, t, _ = self.read(k)
        return xyz, t

    def __iter__(self) -> Iterator[tuple[np.ndarray, float]]:
        for k in range(len(self)):
            yield self[k]
