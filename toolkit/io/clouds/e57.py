"""E57 through pye57 (libE57Format): every scan read and transformed; intensity and colour only."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pye57

from toolkit.errors import InputError
from toolkit.io.clouds.base import Cloud, check_claim, check_points, first_line

log = logging.getLogger(__name__)


def read(path: Path) -> Cloud:
    try:
        e57 = pye57.E57(str(path))
    except Exception as exc:  # libE57 raises its own exception types
        raise InputError(f"{path}: not a readable E57 file ({first_line(exc)})") from exc
    try:
        xyzs, fields = [], {}
        per_scan: list[dict[str, np.ndarray]] = []
        size = path.stat().st_size
        for i in range(e57.scan_count):
            hdr = e57.get_header(i)
            # pye57 allocates every field's array from the XML's recordCount before decoding, so
            # the count is checked first: a varying coordinate costs at least one bit a point in
            # E57's bit-packed streams, so a file of B bytes holds at most 8·B points
            check_points(path, hdr.point_count, f"E57 scan {i} recordCount")
            check_claim(path, f"E57 scan {i} of {hdr.point_count} points (1 bit a point at least)",
                        (hdr.point_count + 7) // 8, size, 0)
            has = set(hdr.point_fields)
            data = e57.read_scan(
                i,
                intensity="intensity" in has,
                colors="colorRed" in has,
                transform=True,
                ignore_missing_fields=True,
            )
            xyzs.append(np.column_stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]]))
            scan_fields = {}
            if "intensity" in data:
                scan_fields["intensity"] = np.asarray(data["intensity"])
            for src, dst in (("colorRed", "red"), ("colorGreen", "green"), ("colorBlue", "blue")):
                if src in data:
                    scan_fields[dst] = np.asarray(data[src])
            if e57.scan_count > 1:
                scan_fields["scan_index"] = np.full(len(xyzs[-1]), i, dtype=np.int32)
            per_scan.append(scan_fields)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: corrupt E57 data ({first_line(exc)})") from exc
    finally:
        e57.close()
    if not xyzs:
        return Cloud(np.empty((0, 3)))
    common = set.intersection(*(set(s) for s in per_scan))
    for k in sorted(common):
        fields[k] = np.concatenate([s[k] for s in per_scan])
    return Cloud(np.concatenate(xyzs).astype(np.float64), fields)


def write(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], final: Path) -> None:
    if len(xyz) == 0:
        raise ValueError("cannot write an empty E57 scan")
    center = np.round((xyz.min(axis=0) + xyz.max(axis=0)) / 2.0, 3)
    rel = xyz - center  # pye57 stores single-precision coordinates: keep them small, pose adds centre
    data: dict[str, np.ndarray] = {
        "cartesianX": np.ascontiguousarray(rel[:, 0]),
        "cartesianY": np.ascontiguousarray(rel[:, 1]),
        "cartesianZ": np.ascontiguousarray(rel[:, 2]),
    }
    dropped = []
    for k, v in fields.items():
        if k == "intensity":
            data["intensity"] = np.ascontiguousarray(v, dtype=np.float32)
        elif k in ("red", "green", "blue") and all(c in fields for c in ("red", "green", "blue")):
            data["color" + k.capitalize()] = np.ascontiguousarray(np.clip(v, 0, 255), dtype=np.uint8)
        else:
            dropped.append(k)
    if dropped:
        log.warning(
            "%s: E57 holds only intensity and colour; fields not written: %s", final, ", ".join(dropped)
        )
    e57 = pye57.E57(str(path), mode="w")
    try:
        e57.write_scan_raw(data, name="mirrorlidar", rotation=np.array([1.0, 0, 0, 0]), translation=center)
    finally:
        e57.close()
