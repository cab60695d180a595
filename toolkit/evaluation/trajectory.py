"""Trajectory errors through evo's API (APE and RPE), with SE(3) / Sim(3) / origin alignment.

Nothing here re-implements evo: poses are associated by time (``evo.core.sync``), the estimate
is aligned with Umeyama's method (``PoseTrajectory3D.align``), and the metrics are evo's
``APE`` and ``RPE`` objects. The result carries the statistics, the per-pose errors and the
aligned trajectories, and saves tables and figures.

Degenerate inputs (documented fallbacks, each recorded in ``trajectory.json``'s ``warnings``):
Umeyama's fit (``se3``, ``sim3``, ``scale``) is undetermined when the matched reference or
estimate positions span less than a plane (a straight, stationary or single-point path:
evo raises ``GeometryException``); the estimate is then aligned by its first pose (``origin``,
the alignment that needs no spread) and ``alignment`` says so beside ``alignment_requested``.
An RPE delta in metres that no pair of poses reaches (a stationary path) falls back to
consecutive frames. Estimate or reference poses that share one timestamp are refused: time
association would pick one of them arbitrarily.
"""

from __future__ import annotations

import copy
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.evaluation.figures import close, new_figure, save_figure
from toolkit.geometry.trajectory import Trajectory
from toolkit.io.atomic import atomic_path, write_json_atomic

log = logging.getLogger(__name__)

ALIGNMENTS = ("se3", "sim3", "scale", "origin", "none")
RELATIONS = ("trans", "rot_deg", "full")


@dataclass
class PoseErrors:
    """One evo metric: statistics (rmse, mean, median, std, min, max, sse) and errors."""

    name: str
    unit: str
    statistics: dict
    errors: np.ndarray
    timestamps: np.ndarray


@dataclass
class TrajectoryResult:
    """APE and RPE of an estimate against a reference, after alignment."""

    ape: PoseErrors
    rpe: PoseErrors
    alignment: str
    alignment_matrix: np.ndarray  # (4,4) applied to the estimate (rotation·scale, translation)
    scale: float
    n_matched: int
    reference: Trajectory = field(repr=False)
    estimate_aligned: Trajectory = field(repr=False)
    settings: dict = field(default_factory=dict)

    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """``trajectory.json``: APE/RPE statistics, alignment (requested and applied), the two
        inputs (``reference`` and ``estimate``: their names, when the caller gave them),
        settings and warnings."""
        return {"ape": {"relation": self.ape.name, "unit": self.ape.unit, **self.ape.statistics},
                "rpe": {"relation": self.rpe.name, "unit": self.rpe.unit, **self.rpe.statistics},
                "alignment": self.alignment, "alignment_matrix": self.alignment_matrix, "scale": self.scale,
                "n_matched": self.n_matched, **self.settings, "warnings": list(self.warnings)}

    def table(self) -> list[dict]:
        """Rows (metric, rmse, mean, median, std, min, max) for reports."""
        keys = ("rmse", "mean", "median", "std", "min", "max")
        return [{"metric": f"{m.name} [{m.unit}]", **{k: m.statistics[k] for k in keys}} for m in (self.ape, self.rpe)]

    def save(self, outdir: str | os.PathLike) -> dict[str, Path]:
        """Write ``trajectory.json``, ``trajectory_errors.csv`` (the table), ``ape.csv``,
        ``rpe.csv`` and the figures ``trajectory_xy``, ``ape``, ``rpe`` (PNG + SVG)."""
        import pandas as pd

        out = Path(outdir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"json": out / "trajectory.json", "table": out / "trajectory_errors.csv",
                 "ape": out / "ape.csv", "rpe": out / "rpe.csv"}
        write_json_atomic(paths["json"], self.summary())
        for key, df in (("table", pd.DataFrame(self.table())),
                        ("ape", pd.DataFrame({"t": self.ape.timestamps, "error": self.ape.errors})),
                        ("rpe", pd.DataFrame({"t": self.rpe.timestamps, "error": self.rpe.errors}))):
            with atomic_path(paths[key]) as tmp:
                df.to_csv(tmp, index=False)
        for stem, fig in (("trajectory_xy", self.plot_xy()), ("ape", self.plot_errors(self.ape)),
                          ("rpe", self.plot_errors(self.rpe))):
            paths[f"fig_{stem}"], _ = save_figure(fig, out, stem)
            close(fig)
        return paths

    def plot_xy(self):
        """Top view: reference (dashed) and the aligned estimate coloured by APE."""
        fig = new_figure(6.4, 5.6)
        ax = fig.add_subplot()
        r = self.reference.positions
        e = self.estimate_aligned.positions
        ref_name = self.settings.get("reference")
        ax.plot(r[:, 0], r[:, 1], "k--", lw=1, label="reference" + (f" ({Path(ref_name).name})" if ref_name else ""))
        sc = ax.scatter(e[:, 0], e[:, 1], c=self.ape.errors, s=4, cmap="jet", lw=0)
        fig.colorbar(sc, ax=ax, label=f"APE [{self.ape.unit}]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        est_name = self.settings.get("estimate")
        if est_name:
            ax.plot([], [], "o", color="#1f77b4", ms=3, label=f"estimate ({Path(est_name).name})")
        ax.legend(loc="best")
        ax.set_title(f"aligned ({self.alignment}), APE rmse {self.ape.statistics['rmse']:.3f} {self.ape.unit}")
        return fig

    @staticmethod
    def plot_errors(m: PoseErrors):
        fig = new_figure(7.0, 3.4)
        ax = fig.add_subplot()
        t0 = m.timestamps[0] if m.timestamps.size else 0.0
        ax.plot(m.timestamps - t0, m.errors, lw=0.8, color="#1f77b4")
        for k, ls in (("rmse", "-"), ("median", "--"), ("mean", ":")):
            ax.axhline(m.statistics[k], color="#c0392b", ls=ls, lw=0.8, label=k)
        ax.set_xlabel("t − t₀ [s]")
        ax.set_ylabel(f"{m.name} [{m.unit}]")
        ax.legend(loc="best", fontsize=8)
        return fig


def evaluate_trajectory(
    reference: Trajectory,
    estimate: Trajectory,
    align: str = "se3",
    max_diff: float = 0.01,
    t_offset: float = 0.0,
    relation: str = "trans",
    rpe_delta: float = 1.0,
    rpe_unit: str = "m",
    rpe_all_pairs: bool = False,
    reference_name: str | None = None,
    estimate_name: str | None = None,
) -> TrajectoryResult:
    """APE and RPE (evo) of `estimate` against `reference`.

    `align`: ``se3`` (Umeyama rigid), ``sim3`` (with scale), ``scale`` (scale only),
    ``origin`` (first poses coincide) or ``none``. Poses are associated by nearest timestamp
    within `max_diff` seconds (`t_offset` added to the estimate's times). `relation`: ``trans``
    (m), ``rot_deg`` or ``full`` (dimensionless). RPE uses `rpe_delta` in `rpe_unit` ``m``
    (travelled distance) or ``frames``. `reference_name` / `estimate_name` (e.g. the file
    paths) are recorded in the summary, so a result says which input was which. Degenerate
    paths fall back as the module docstring describes, with a warning.
    """
    from evo.core import metrics, sync
    from evo.core.filters import FilterException
    from evo.core.geometry import GeometryException
    from evo.core.metrics import PoseRelation, Unit
    from evo.core.trajectory import TrajectoryException

    if align not in ALIGNMENTS:
        raise InputError(f"alignment {align!r}: choose one of {', '.join(ALIGNMENTS)}")
    if relation not in RELATIONS:
        raise InputError(f"pose relation {relation!r}: choose one of {', '.join(RELATIONS)}")
    if rpe_unit not in ("m", "frames"):
        raise InputError(f"RPE delta unit {rpe_unit!r}: choose m or frames")
    for traj, what, name in ((reference, "reference", reference_name), (estimate, "estimate", estimate_name)):
        dup = _duplicate_times(traj.t)
        if dup:
            raise InputError(f"{what}{f' {name}' if name else ''}: {dup[0]} poses share one timestamp "
                             f"(first at t = {dup[1]:.9f} s); time association would pick one arbitrarily")
    warnings: list[str] = []
    ref_e, est_e = reference.to_evo(), estimate.to_evo()
    try:
        ref_s, est_s = sync.associate_trajectories(ref_e, est_e, max_diff=max_diff, offset_2=t_offset)
    except sync.SyncException as exc:
        raise InputError(f"trajectories cannot be associated by time: {exc}") from None
    n = ref_s.num_poses
    if n < 3:
        raise InputError(f"only {n} poses matched within {max_diff} s; need at least 3")
    est_a = copy.deepcopy(est_s)
    T = np.eye(4)
    scale = 1.0
    applied = align
    try:
        if align in ("se3", "sim3", "scale"):
            try:
                R, t, s = est_a.align(ref_s, correct_scale=align == "sim3", correct_only_scale=align == "scale")
            except (GeometryException, np.linalg.LinAlgError) as exc:
                est_a = copy.deepcopy(est_s)
                applied = "origin"
                warnings.append(f"{align} alignment is undetermined ({exc}: the matched positions span less "
                                "than a plane, e.g. a straight or stationary path); aligned by the first pose "
                                "(origin) instead")
                log.warning("trajectory: %s", warnings[-1])
                T = np.asarray(est_a.align_origin(ref_s), dtype=float)
            else:
                scale = float(s)
                if align != "scale":
                    T[:3, :3] = s * R
                    T[:3, 3] = t
                else:
                    T[:3, :3] *= s
        elif align == "origin":
            T = np.asarray(est_a.align_origin(ref_s), dtype=float)
    except (TrajectoryException, np.linalg.LinAlgError, ValueError) as exc:
        raise InputError(f"alignment {align} failed: {exc}") from None
    pr = {"trans": PoseRelation.translation_part, "rot_deg": PoseRelation.rotation_angle_deg,
          "full": PoseRelation.full_transformation}[relation]
    ape = metrics.APE(pr)
    ape.process_data((ref_s, est_a))
    rpe = metrics.RPE(pr, delta=rpe_delta if rpe_unit == "m" else int(rpe_delta),
                      delta_unit=Unit.meters if rpe_unit == "m" else Unit.frames, all_pairs=rpe_all_pairs)
    rpe_used = (rpe_delta, rpe_unit)
    try:
        try:
            rpe.process_data((ref_s, est_a))
        except FilterException as exc:
            if rpe_unit != "m":
                raise metrics.MetricsException(str(exc)) from None
            warnings.append(f"no pair of poses is {rpe_delta:g} m apart along the reference ({exc}); RPE over "
                            "consecutive frames instead")
            log.warning("trajectory: %s", warnings[-1])
            rpe = metrics.RPE(pr, delta=1, delta_unit=Unit.frames, all_pairs=rpe_all_pairs)
            rpe.process_data((ref_s, est_a))
            rpe_used = (1, "frames")
    except (metrics.MetricsException, FilterException) as exc:
        raise InputError(f"RPE with delta {rpe_delta} {rpe_unit}: {exc}") from None
    ts = np.asarray(ref_s.timestamps, dtype=float)
    rpe_t = ts[np.asarray(rpe.delta_ids, dtype=int)] if len(rpe.delta_ids) else np.zeros(0)
    res = TrajectoryResult(
        ape=PoseErrors(f"APE {pr.value}", ape.unit.value, _stats(ape), np.asarray(ape.error, float), ts),
        rpe=PoseErrors(f"RPE {pr.value}", rpe.unit.value, _stats(rpe), np.asarray(rpe.error, float), rpe_t),
        alignment=applied, alignment_matrix=T, scale=scale, n_matched=n,
        reference=Trajectory.from_evo(ref_s), estimate_aligned=Trajectory.from_evo(est_a),
        settings={"reference": reference_name, "estimate": estimate_name, "alignment_requested": align,
                  "max_diff_s": max_diff, "t_offset_s": t_offset, "rpe_delta": rpe_used[0], "rpe_unit": rpe_used[1],
                  "rpe_delta_requested": rpe_delta, "rpe_unit_requested": rpe_unit, "rpe_all_pairs": rpe_all_pairs},
        warnings=warnings,
    )
    log.info("trajectory: %d poses, APE rmse %.4f, RPE rmse %.4f", n, res.ape.statistics["rmse"],
             res.rpe.statistics["rmse"])
    return res


def _duplicate_times(t: np.ndarray) -> tuple[int, float] | None:
    """(number of poses sharing a timestamp with another, the first such time) or None."""
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return None
    u, counts = np.unique(t, return_counts=True)
    if counts.max() < 2:
        return None
    return int(counts[counts > 1].sum()), float(u[np.argmax(counts > 1)])


def _stats(metric) -> dict:
    return {k: float(v) for k, v in metric.get_all_statistics().items()}


def ape_rmse_interpolated(estimate, truth) -> float:
    """evo APE (translation part) RMSE after SE(3) Umeyama alignment, both trajectories
    interpolated at the estimate's times inside the truth's span.

    `estimate` and `truth` are any objects with `.t` (s) and `.interpolate(t) -> (M,4,4)`, such
    as `toolkit.unwarp.Trajectory`; the quick figure used by the mapping tests and benchmark.
    A truth without spread (a straight path, where Umeyama's alignment is undetermined) is aligned
    by its first pose instead, with a warning.
    """
    from evo.core import metrics
    from evo.core.geometry import GeometryException
    from evo.core.trajectory import PoseTrajectory3D

    t = estimate.t[(estimate.t >= truth.t[0]) & (estimate.t <= truth.t[-1])]
    ref = PoseTrajectory3D(poses_se3=list(truth.interpolate(t)), timestamps=t)
    est = PoseTrajectory3D(poses_se3=list(estimate.interpolate(t)), timestamps=t)
    try:
        est.align(ref, correct_scale=False)
    except GeometryException:  # a straight path has no spread to align by: by the first pose, as evaluate_trajectory
        log.warning("APE: the truth has no spread for an SE(3) alignment (a straight path); aligned by the first pose")
        est.align_origin(ref)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))
