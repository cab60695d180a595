"""The report's manifest: versions, configuration, input hashes, timings, sections run.

Written as ``report_manifest.json`` beside the report and printed as its last section, so any
report can be traced to the code, the inputs and the settings that produced it.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from toolkit.io.tables import file_sha256

PACKAGES = ("mirrorlidar", "numpy", "scipy", "open3d", "pandas", "pyarrow", "matplotlib", "pyvista",
            "vtk", "click", "pydantic", "jinja2", "weasyprint", "kiss-icp", "gtsam", "evo", "laspy",
            "rasterio", "pyproj", "dpkt", "velodyne-decoder", "rosbags")

HASH_LIMIT_BYTES = 2 << 30  # files larger than this are identified by size and mtime only


def versions() -> dict[str, str]:
    """Python, platform and the installed versions of the packages that shape a report."""
    out = {"python": platform.python_version(), "platform": platform.platform(),
           "machine": platform.machine(), "cpus": str(os.cpu_count())}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_revision(path: str | os.PathLike | None = None) -> str | None:
    """The source tree's commit (with ``+dirty`` when it has local changes), if it is a git repo."""
    where = Path(path) if path else Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes (`toolkit.io.tables.file_sha256`)."""
    return file_sha256(path)


def file_entry(path: str | os.PathLike, base: str | os.PathLike) -> dict:
    """{path (relative to base when inside it), bytes, sha256} of one file."""
    p = Path(path)
    try:
        rel = p.resolve().relative_to(Path(base).resolve()).as_posix()
    except ValueError:
        rel = str(p.resolve())
    size = p.stat().st_size
    entry = {"path": rel, "bytes": size}
    if size <= HASH_LIMIT_BYTES:
        entry["sha256"] = sha256(p)
    else:
        entry["mtime"] = p.stat().st_mtime
    return entry


def build_manifest(run_dir: str | os.PathLike, sections: list[dict], not_run: list[dict],
                   artefacts: list[Path], run_log: dict | None, build_seconds: float) -> dict:
    """Assemble the manifest dictionary (see the module docstring)."""
    run_dir = Path(run_dir)
    run_log = run_log or {}
    seen: set[Path] = set()
    files = []
    for p in artefacts:
        rp = Path(p).resolve()
        if rp in seen or not rp.is_file():
            continue
        seen.add(rp)
        files.append(file_entry(rp, run_dir))
    inputs = []
    for p in run_log.get("inputs", []):
        q = Path(p) if Path(p).is_absolute() else run_dir / p
        if q.is_file():
            inputs.append(file_entry(q, run_dir))
    return {
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "run_dir": str(run_dir.resolve()),
        "command": run_log.get("command", " ".join(Path(sys.argv[0]).name.split() + sys.argv[1:])),
        "source_revision": git_revision(),
        "versions": versions(),
        "configuration": run_log.get("configuration", {}),
        "inputs": inputs,
        "artefacts": files,
        "timings_s": {**{s["name"]: s.get("seconds") for s in run_log.get("stages", [])},
                      "report": round(build_seconds, 3)},
        "stages": run_log.get("stages", []),
        "sections": sections,
        "not_run": not_run,
    }
