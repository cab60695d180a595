"""Stage ``evaluate trajectory``: APE and RPE (through evo) of an estimate against a reference.

Reads both TUM files through `toolkit.io.trajectory`, calls
`toolkit.evaluation.trajectory.evaluate_trajectory` (which falls back to origin alignment on a
degenerate path, with a warning) and writes ``trajectory.json``, ``trajectory_errors.csv``,
``ape.csv``, ``rpe.csv`` and the figures. Option names follow evo's: pose relation, delta and
delta unit, alignment, scale correction.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import ClassVar, Literal

from pydantic import Field

from toolkit.stages._base import Finite, PositiveFinite, StageConfig, StageResult, arg_path, fmt_number

ALIGNMENTS = ("se3", "sim3", "scale", "origin", "none")


class TrajectoryConfig(StageConfig):
    """Inputs and options of ``mirrorlidar evaluate trajectory``."""

    COMMAND: ClassVar[tuple[str, ...]] = ("evaluate", "trajectory")
    INPUTS: ClassVar[tuple[str, ...]] = ("reference", "estimate")

    reference: Path = Field(description="Reference trajectory (TUM).")
    estimate: Path = Field(description="Estimated trajectory (TUM).")
    align: Literal["se3", "sim3", "scale", "origin", "none"] = Field(
        "se3", description="Alignment of the estimate before the errors (evo/Umeyama).")
    max_diff_s: PositiveFinite = Field(0.01, description="Time association tolerance (s).")
    t_offset_s: Finite = Field(0.0, ge=-1e6, le=1e6, description="Added to the estimate's times (s).")
    pose_relation: Literal["trans", "rot_deg", "full"] = Field(
        "trans", description="Pose relation of APE and RPE: translation (m), rotation angle (deg) or full.")
    delta: PositiveFinite = Field(1.0, description="RPE delta between the pose pairs, in delta_unit.")
    delta_unit: Literal["m", "frames"] = Field("m", description="Unit of delta: metres travelled or frames.")
    all_pairs: bool = Field(False, description="RPE over all pairs, not only consecutive ones.")

    def cli_args(self) -> list[str]:
        args = [arg_path(self.reference), arg_path(self.estimate), "--align", self.align,
                "--max-diff-s", fmt_number(self.max_diff_s), "--t-offset-s", fmt_number(self.t_offset_s),
                "--pose-relation", self.pose_relation, "--delta", fmt_number(self.delta),
                "--delta-unit", self.delta_unit]
        if self.all_pairs:
            args.append("--all-pairs")
        return args


class TrajectoryStageResult(StageResult):
    """APE/RPE statistics (``trajectory.json``) and, when computed here, evo's full result."""

    CONFIG = TrajectoryConfig

    def __init__(self, config: TrajectoryConfig, statistics: dict, core=None) -> None:
        super().__init__(config, statistics)
        self.core = core  # toolkit.evaluation.trajectory.TrajectoryResult

    def is_empty(self) -> bool:
        import math

        rmse = self.statistics.get("ape", {}).get("rmse")
        return rmse is None or (isinstance(rmse, float) and math.isnan(rmse))

    def empty_reason(self) -> str:
        return f"{self.config.estimate}: no pose matched the reference within {self.config.max_diff_s} s"

    def save(self, path) -> list[Path]:
        if self.core is None:
            raise ValueError("a loaded trajectory result is saved already")
        return list(self.core.save(path).values())

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> TrajectoryStageResult:
        stats = json.loads((path / "trajectory.json").read_text(encoding="utf-8"))
        return cls(config, stats)  # type: ignore[arg-type]


def run_trajectory(config: TrajectoryConfig) -> TrajectoryStageResult:
    """APE and RPE of ``config.estimate`` against ``config.reference``."""
    from toolkit.evaluation.trajectory import evaluate_trajectory
    from toolkit.io.trajectory import read_tum
    from toolkit.stages._runner import execute

    def compute(out: Path | None) -> TrajectoryStageResult:
        ref, est = Path(config.reference).absolute(), Path(config.estimate).absolute()
        res = evaluate_trajectory(read_tum(ref), read_tum(est), align=config.align, max_diff=config.max_diff_s,
                                  t_offset=config.t_offset_s, relation=config.pose_relation,
                                  rpe_delta=config.delta, rpe_unit=config.delta_unit,
                                  rpe_all_pairs=config.all_pairs, reference_name=str(ref), estimate_name=str(est))
        result = TrajectoryStageResult(config, res.summary(), res)
        result.warnings += list(res.warnings)
        return result

    return execute(config, compute)
