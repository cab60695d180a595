"""A folder of scans as one sequence (issue 16), like KISS-ICP's dataloaders: one small contract.

`ScanFolder(path)` lists the scans (PCD, PLY, LAS/LAZ, E57 through `toolkit.io.clouds`, and
KITTI's raw ``.bin`` float32 x y z reflectance) in natural order of their file names
(``scan2`` before ``scan10``), with one time per scan: from ``times.txt`` beside them (one number
per line, in file order) when present, else index × `scan_period_s`. ``len(folder)`` and
``folder[k] -> (points (N,3) float64, t)`` read one scan at a time, so a long sequence never
has to fit in memory.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from toolkit.errors import InputError

#: the scan formats, by extension; `.bin` is KITTI's velodyne format (float32 x y z r)
SCAN_EXTENSIONS = (".pcd", ".ply", ".las", ".laz", ".e57", ".bin")
TIMES_FILE = "times.txt"
#: scans of a folder whose reader warnings are shown; the rest are counted (`ScanFolder.reader_warnings`)
SHOWN_READER_WARNINGS = 3
#: the loggers of the cloud readers that warn about a file they still read
READER_LOGGERS = ("toolkit.io.clouds.pcd", "toolkit.io.clouds.las", "toolkit.io.clouds.e57")


def natural_key(name: str) -> tuple:
    """Sort key that orders digit runs by value: scan2 < scan10."""
    return tuple(int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name))


def read_kitti_bin(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """KITTI velodyne scan: float32 records (x, y, z, reflectance); returns (xyz, reflectance)."""
    p = Path(path)
    size = p.stat().st_size
    if size == 0 or size % 16:
        raise InputError(f"{p}: a KITTI .bin scan holds 16-byte records (x y z r float32); size {size} is not a "
                         "positive multiple of 16")
    a = np.fromfile(p, dtype="<f4").reshape(-1, 4)
    return a[:, :3].astype(np.float64), a[:, 3].astype(np.float64)


def read_scan_with_intensity(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (N,3) float64 of one scan file (any of `SCAN_EXTENSIONS`) and its intensity
    (reflectance) when the file has one; non-finite points dropped."""
    p = Path(path)
    if p.suffix.lower() == ".bin":
        xyz, inten = read_kitti_bin(p)
    else:
        import warnings

        from toolkit.io.clouds import read_cloud

        with warnings.catch_warnings():  # dropped NaN points (PCL's invalid points) are expected in scans
            warnings.simplefilter("ignore")
            c = read_cloud(p)
        xyz = c.xyz
        inten = next((np.asarray(c.fields[k], dtype=np.float64) for k in ("intensity", "reflectance", "scalar_intensity")
                      if k in c.fields), None)
    xyz = np.asarray(xyz, dtype=np.float64)
    ok = np.isfinite(xyz).all(axis=1)
    return xyz[ok], None if inten is None else inten[ok]


def read_scan(path: str | os.PathLike) -> np.ndarray:
    """Points (N,3) float64 of one scan file (any of `SCAN_EXTENSIONS`), non-finite ones dropped."""
    return read_scan_with_intensity(path)[0]


class _FolderWarnings(logging.Filter):
    """The readers' warnings about a folder's scans: each scan's once (it is read twice: odometry,
    then nodes), those of the first `SHOWN_READER_WARNINGS` scans shown, the rest kept and counted,
    so 66 scans with the same quirk say it three times, not 132. Attached to the readers' loggers
    only while one scan is read: folders read one scan at a time, not from threads at once."""

    def __init__(self) -> None:
        super().__init__()
        self.by_scan: dict[str, list[str]] = {}
        self.current = ""
        self._told = False

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        seen = self.by_scan.setdefault(self.current, [])
        if text in seen:
            return False
        seen.append(text)
        if len(self.by_scan) <= SHOWN_READER_WARNINGS:
            return True
        if self._told:
            return False
        self._told = True
        record.msg, record.args = "%s (further reader warnings of this folder are counted, not shown)", (text,)
        return True

    @contextlib.contextmanager
    def reading(self, path: Path):
        """Filter the readers' warnings while `path` is read."""
        self.current = str(path)
        loggers = [logging.getLogger(n) for n in READER_LOGGERS]
        for lg in loggers:
            lg.addFilter(self)
        try:
            yield
        finally:
            for lg in loggers:
                lg.removeFilter(self)


class ScanFolder:
    """The scans of one folder in natural file-name order, with their times."""

    def __init__(self, path: str | os.PathLike, scan_period_s: float = 0.1):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: scan folder not found")
        if not (np.isfinite(scan_period_s) and scan_period_s > 0):
            raise InputError(f"--scan-period: must be a positive number of seconds, got {scan_period_s}")
        files = [f for f in self.path.iterdir() if f.is_file() and f.suffix.lower() in SCAN_EXTENSIONS]
        if not files:
            raise InputError(f"{self.path}: no scans ({' '.join(SCAN_EXTENSIONS)}) in the folder")
        kinds = {f.suffix.lower().replace(".laz", ".las") for f in files}
        if len(kinds) > 1:
            raise InputError(f"{self.path}: scans of several formats ({' '.join(sorted(kinds))}); keep one per folder")
        self.files = sorted(files, key=lambda f: natural_key(f.name))
        self.times = self._times(scan_period_s)
        self._warnings = _FolderWarnings()

    def _times(self, period: float) -> np.ndarray:
        tf = self.path / TIMES_FILE
        n = len(self.files)
        if not tf.is_file():
            self.times_source = f"index x {period} s"
            return np.arange(n) * period
        self.times_source = str(tf)
        try:
            t = np.loadtxt(tf, dtype=np.float64, ndmin=1, usecols=0)
        except ValueError as exc:
            raise InputError(f"{tf}: expected one time (s) per line: {exc}") from None
        if len(t) != n:
            raise InputError(f"{tf}: {len(t)} times for {n} scans in {self.path}")
        if not np.all(np.isfinite(t)):
            raise InputError(f"{tf}: line {int(np.flatnonzero(~np.isfinite(t))[0]) + 1}: time is not finite")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            raise InputError(f"{tf}: line {int(bad[0]) + 2}: times must increase ({t[bad[0]]} then {t[bad[0] + 1]})")
        return t

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, k: int) -> tuple[np.ndarray, float]:
        with self._warnings.reading(self.files[k]):
            return read_scan(self.files[k]), float(self.times[k])

    def read(self, k: int) -> tuple[np.ndarray, float, np.ndarray | None]:
        """Scan `k` with its intensity: (points, t, intensity or None)."""
        with self._warnings.reading(self.files[k]):
            xyz, inten = read_scan_with_intensity(self.files[k])
        return xyz, float(self.times[k]), inten

    def reader_warnings(self) -> list[str]:
        """One line per kind of reader warning of the scans read so far: how many scans had it,
        and the first one (the file's path taken out of the text, so one quirk is one line)."""
        kinds: dict[str, list[str]] = {}
        for scan, texts in self._warnings.by_scan.items():
            for text in texts:
                kinds.setdefault(text.replace(f"{scan}: ", "", 1), []).append(Path(scan).name)
        return [f"{len(names)} of {len(self)} scans: {text} (first: {names[0]})" for text, names in kinds.items()]

    def __iter__(self) -> Iterator[tuple[np.ndarray, float]]:
        for k in range(len(self)):
            yield self[k]
