"""Multi-view calibration of the spinning mirror (paper §2, eq. 13) and validation (eq. 3).

`calibrate(config) -> CalibrationResult`: decimate, match, linearise, solve, update — each
step a small module (`decimate`, `correspondences`, `linearise`, `solver`, `parameters`),
driven by `optimise` and `pipeline`.
"""

from toolkit.calibration.config import CalibrationConfig, SolverConfig, config_from_dict, load_config
from toolkit.calibration.correspondences import GroundTruth
from toolkit.calibration.parameters import MirrorParams
from toolkit.calibration.pipeline import (
    CalibrationProblem,
    StationData,
    calibrate,
    calibrate_problem,
    problem_from_config,
    register_station,
)
from toolkit.calibration.result import CalibrationResult, IterationRecord, StationResult

__all__ = [
    "CalibrationConfig", "SolverConfig", "config_from_dict", "load_config", "GroundTruth",
    "MirrorParams", "CalibrationProblem", "StationData", "calibrate", "calibrate_problem",
    "problem_from_config", "register_station", "CalibrationResult", "IterationRecord",
    "StationResult",
]
