"""The stage layer (DESIGN.md §2): one module per pipeline stage, each one function
``run_<stage>(config) -> result``.

| stage | function | config | result |
|---|---|---|---|
| sync | `run_sync` | `SyncStageConfig` (holds `toolkit.sync.SyncConfig`) | `SyncStageResult` |
| project | `run_project` | `ProjectConfig` | `ProjectResult` |
| calibrate | `run_calibrate` | `CalibrateConfig` (over `toolkit.calibration.CalibrationConfig`) | `CalibrateResult` |
| map | `run_map` | `MapStageConfig` (over `toolkit.mapping.config.MapConfig`) | `MapResult` |
| evaluate planes | `run_planes` | `PlanesConfig` | `PlanesStageResult` |
| evaluate c2c | `run_c2c` | `C2CConfig` | `C2CStageResult` |
| evaluate dem | `run_dem` | `DEMConfig` | `DEMStageResult` |
| evaluate trajectory | `run_trajectory` | `TrajectoryConfig` | `TrajectoryStageResult` |
| evaluate coverage | `run_coverage` | `CoverageConfig` | `CoverageStageResult` |

A config with ``output`` set writes there (guards, temporary folder, ``stage.json``: see
`toolkit.stages._runner`); without, the stage computes in memory. Every result has
``statistics``, ``config``, ``save(path)`` and ``Result.load(path)``. Names load lazily.
"""

from __future__ import annotations

import importlib

from toolkit import _STAGE_NAMES

_LAZY = {n: mod for mod, names in _STAGE_NAMES.items() for n in names}
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'toolkit.stages' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
