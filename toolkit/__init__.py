"""mirrorlidar toolkit: the Livox Mid-40 + spinning-mirror rig, from raw captures to evaluated maps.

A small public interface for scripts, loaded lazily (PEP 562) so ``import toolkit`` imports no
numerical library and changes no global state::

    import toolkit
    cloud = toolkit.read_cloud(toolkit.sample("ground_truth"))
    res = toolkit.run_c2c(toolkit.C2CConfig(compared="a.ply", reference="b.ply"))
    print(res.statistics["mean"])

- readers/writers: `read_cloud`, `write_cloud`, `Cloud`, `read_log`, `iter_log_chunks`,
  `read_table`, `iter_table_chunks`, `read_tum`, `write_tum`, `load_calibration`,
  `save_calibration`, `MirrorCalibration`, `read_dem`, `load_yaml`;
- the stages (`toolkit.stages`): `run_<stage>(config) -> result` with its config and result
  type for sync, project, calibrate, map, planes, c2c, dem, trajectory, coverage;
- the one log projection: `project_log`, `iter_projected`;
- sample data: `sample` (`toolkit.data`); errors: `InputError`.

Sub-packages follow the pipeline (DESIGN.md §1): `io`, `sync`, `geometry`, `calibration`,
`unwarp`, `mapping`, `evaluation`, `sim`, and `stages`. Nothing here prints or imports the CLI.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_STAGE_NAMES = {
    "toolkit.stages.sync": ("run_sync", "SyncStageConfig", "SyncStageResult"),
    "toolkit.stages.project": ("run_project", "ProjectConfig", "ProjectResult"),
    "toolkit.stages.calibrate": ("run_calibrate", "CalibrateConfig", "CalibrateResult"),
    "toolkit.stages.map": ("run_map", "MapStageConfig", "MapResult"),
    "toolkit.stages.planes": ("run_planes", "PlanesConfig", "PlanesStageResult"),
    "toolkit.stages.c2c": ("run_c2c", "C2CConfig", "C2CStageResult"),
    "toolkit.stages.dem": ("run_dem", "DEMConfig", "DEMStageResult"),
    "toolkit.stages.trajectory": ("run_trajectory", "TrajectoryConfig", "TrajectoryStageResult"),
    "toolkit.stages.coverage": ("run_coverage", "CoverageConfig", "CoverageStageResult"),
}

#: Public name -> module that defines it.
_LAZY: dict[str, str] = {
    **{n: "toolkit.io.clouds" for n in ("read_cloud", "write_cloud", "Cloud")},
    **{n: "toolkit.io.csvlog" for n in ("read_log", "iter_log_chunks", "write_log")},
    **{n: "toolkit.io.tables" for n in ("read_table", "iter_table_chunks")},
    **{n: "toolkit.io.trajectory" for n in ("read_tum", "write_tum")},
    **{n: "toolkit.io.calibration_file" for n in ("load_calibration", "save_calibration", "MirrorCalibration")},
    "read_dem": "toolkit.io.dem",
    "load_yaml": "toolkit.io.config_yaml",
    **{n: "toolkit.stages.projection" for n in ("project_log", "iter_projected")},
    **{n: mod for mod, names in _STAGE_NAMES.items() for n in names},
    "sample": "toolkit.data",
    "InputError": "toolkit.errors",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'toolkit' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
