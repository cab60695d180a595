"""Dataset assembly helpers shared by the simulators: manifest.json with hashes and versions."""

from __future__ import annotations

import os
import platform
from pathlib import Path

from toolkit.io.atomic import write_json_atomic
from toolkit.io.tables import file_sha256


def versions() -> dict[str, str]:
    """Versions of the packages that shape a simulated dataset."""
    from importlib import metadata

    out = {"python": ".".join(platform.python_version_tuple()[:2])}
    for name in ("mirrorlidar", "numpy", "open3d", "scipy", "pyarrow"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes (the project's one file hash, `toolkit.io.tables.file_sha256`)."""
    return file_sha256(path)


def write_manifest(out_dir: str | os.PathLike, kind: str, parameters: dict, seed: int | None,
                   truth: list[str], files: list[str] | None = None) -> Path:
    """Write DIR/manifest.json: kind, parameters, seed, truth file names, file hashes, versions.

    Versions are recorded without the Python patch level so regenerating on a different patch
    release gives the same bytes.
    """
    out = Path(out_dir)
    listed = sorted(set((files or []) + truth))
    manifest = {
        "kind": kind,
        "generator": "mirrorlidar simulate",
        "seed": seed,
        "parameters": parameters,
        "truth": truth,
        "files": {name: {"bytes": (out / name).stat().st_size, "sha256": sha256(out / name)}
                  for name in listed if (out / name).exists()},
        "versions": versions(),
    }
    write_json_atomic(out / "manifest.json", manifest)
    return out / "manifest.json"
