"""`mirrorlidar reproduce`: the paper's stages on a dataset as a list of stage calls, then the report.

Every step below calls one or more stage functions of `toolkit.stages` — the very functions
behind the CLI commands — with a config naming the dataset's files, so each output folder
under ``OUT/`` carries the ``stage.json`` whose ``command`` remakes it. Nothing here
re-implements a stage. A step whose inputs are not in the dataset raises :class:`Skip` and is
recorded as "not available" in ``OUT/run.json`` (and so in the report's manifest); a step that
fails is recorded with its error, the others still run, the report is built from what was
written, and `reproduce` returns the failures so the command exits non-zero.

Dataset resolution: ``--data DIR``; else the repository's ``sample_data/`` when it holds a
dataset; else a fresh set simulated into ``OUT/data`` by :mod:`toolkit.sim`.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import shutil
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.evaluation.stats import fixed
from toolkit.io.atomic import write_json_atomic
from toolkit.stages.c2c import C2CConfig, run_c2c
from toolkit.stages.calibrate import CalibrateConfig, run_calibrate
from toolkit.stages.coverage import CoverageConfig, run_coverage
from toolkit.stages.dem import DEMConfig, run_dem
from toolkit.stages.map import MapStageConfig, run_map
from toolkit.stages.planes import PlanesConfig, run_planes
from toolkit.stages.project import ProjectConfig, run_project
from toolkit.stages.sync import SyncStageConfig, run_sync
from toolkit.stages.trajectory import TrajectoryConfig, run_trajectory

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]
MAPPING_SECONDS = 120.0  # of the NPP loop in a freshly simulated set (the whole loop is ~400 s)
SUPPLEMENT_MAPPING_SECONDS = 45.0  # when a sample_data/ has no mapping part (the bundled one has)
COVERAGE_SECONDS = 5.0  # integration time of the simulated coverage curves (0.5 s with --quick)


class Skip(Exception):  # noqa: N818 - a control-flow signal, not an error
    """The step cannot run here: its inputs are not in the dataset (or an earlier step's output is missing)."""


@dataclass
class Run:
    """State shared by the steps of one reproduce run."""

    out: Path
    data: Path | None
    seed: int = 0
    quick: bool = False
    inputs: list[Path] = field(default_factory=list)
    products: dict[str, object] = field(default_factory=dict)  # stage outputs later steps use
    extra_data: list[Path] = field(default_factory=list)  # simulated parts the dataset lacks

    def find(self, name: str, under: Path | None = None) -> list[Path]:
        """Files called `name` in the dataset and its simulated supplements (or under `under`), sorted."""
        bases = [under] if under is not None else [self.data, *self.extra_data]
        out: list[Path] = []
        for base in bases:
            if base is not None and base.is_dir():
                out += sorted(p for p in base.rglob(name) if p.is_file())
        return out

    def first(self, name: str, what: str) -> Path:
        found = self.find(name)
        if not found:
            raise Skip(f"no {name} ({what}) in {self.data}")
        self.inputs.append(found[0])
        return found[0]

    def dir(self, *parts: str) -> Path:
        """A folder under OUT (created)."""
        d = self.out.joinpath(*parts)
        d.mkdir(parents=True, exist_ok=True)
        return d

    def path(self, *parts: str) -> Path:
        """A path under OUT (its parent folder created)."""
        p = self.out.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def record_inputs(self, result) -> None:
        """The inputs a stage run recorded in its stage.json (its config's YAML is not read again)."""
        self.inputs += [Path(e["path"]) for e in result.record["inputs"].values()]


@dataclass
class Stage:
    """One step of reproduce: a name, the report sections it feeds, and the stage calls."""

    name: str
    sections: tuple[str, ...]
    run: Callable[[Run], str]


# ------------------------------------------------------------------------------------------------
# Dataset


def has_dataset(folder: Path) -> bool:
    return folder.is_dir() and any(p.suffix in (".pcap", ".csv", ".yaml", ".pcd", ".tif", ".parquet")
                                   for p in folder.rglob("*") if p.is_file())


def simulate_dataset(run: Run) -> str:
    """A fresh simulated dataset in OUT/data, larger than sample_data/ (``quick``: sample size)."""
    from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration
    from toolkit.sim.capture import simulate_capture
    from toolkit.sim.dem import DemDatasetConfig, simulate_dem
    from toolkit.sim.mapping_dataset import MappingDatasetConfig, write_mapping_dataset
    from toolkit.sim.rig import RigConfig
    from toolkit.sim.sample import simulate_sample

    data = run.out / "data"
    data.mkdir(parents=True, exist_ok=True)
    run.data = data
    if run.quick:
        simulate_sample(data, seed=run.seed)
        return f"simulated the sample-size set into {data}"
    rig = RigConfig()
    rig.clock.pps_lock_s = 0.3  # a pre-lock segment, as a real power-up
    simulate_capture(data / "capture", "parking", seconds=3.0, rpm=200.0, seed=run.seed, rig=rig)
    simulate_calibration(data / "calibration", seed=run.seed,
                         cfg=CalibrationDatasetConfig(seconds_per_station=2.0, decimate=2, tls_step_deg=0.2,
                                                      gt_voxel_m=0.06, write_e57=False))
    simulate_dem(data / "dem", seed=run.seed, cfg=DemDatasetConfig(rig_seconds=3.0))
    write_mapping_dataset(data / "mapping", seed=run.seed, cfg=MappingDatasetConfig(vlp16=True, seconds=MAPPING_SECONDS))
    return (f"simulated capture (3 s), calibration (5 stations × 2 s), DEM (3 s rig cloud), "
            f"mapping ({MAPPING_SECONDS:g} s, rig + VLP-16) into {data}")


def supplement_mapping(run: Run) -> str:
    """A sample_data/ without a mapping part (the bundled one has ``mapping/``): simulate a short
    run into OUT/data/mapping."""
    from toolkit.sim.mapping_dataset import MappingDatasetConfig, write_mapping_dataset

    if run.find("map.yaml"):
        raise Skip("the dataset has a mapping run")
    seconds = 30.0 if run.quick else SUPPLEMENT_MAPPING_SECONDS
    folder = run.out / "data" / "mapping"
    folder.mkdir(parents=True, exist_ok=True)
    write_mapping_dataset(folder, seed=run.seed, cfg=MappingDatasetConfig(vlp16=True, seconds=seconds))
    run.extra_data.append(folder)
    return f"{run.data} has no mapping run: simulated {seconds:g} s of the NPP run (rig + VLP-16) into {folder}"


def _copy_truth(src: Path, dst: Path) -> None:
    """Simulated data: its truth travels with the run, for the report (not a stage output)."""
    if src.is_file():
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)


# ------------------------------------------------------------------------------------------------
# Steps: each a list of stage calls


def stage_sync(run: Run) -> str:
    pcap = run.first("capture.pcap", "raw capture")
    cfg = SyncStageConfig(capture=pcap, output=run.path("sync", "points.parquet"))
    res = run_sync(cfg)
    run.record_inputs(res)
    run.products["points"] = cfg.output
    _copy_truth(pcap.parent / "manifest.json", run.out / "sync" / "capture_manifest.json")
    lv = res.health["livox"]
    return f"{pcap.name}: {lv['points_written']:,} points, {lv['drops']} drops, {lv['reorders']} reorders"


def stage_calibration(run: Run) -> str:
    cfg_path = run.first("calib.yaml", "calibration config")
    cfg = CalibrateConfig(calibration_config=cfg_path, compare_models=True, residuals=True,
                          output=run.out / "calibration")
    res = run_calibrate(cfg)
    run.record_inputs(res)
    _copy_truth(cfg_path.parent / "truth.json", run.out / "calibration" / "truth.json")
    run.products["calibration"] = (cfg_path, cfg.output / f"calib_{res.model}.json")
    return "; ".join(f"{m}: RMS {s['rms_m'] * 1000:.2f} mm, {s['iterations']} it"
                     for m, s in res.statistics["models"].items())


def stage_planes(run: Run) -> str:
    """Table 1: the validation stations (else the calibration ones) projected with the fitted
    calibration (`project`, no-return rows dropped), pooled, against the TLS cloud; each
    feature seen from the nearest of those stations (the planes stage's rule)."""
    from toolkit.calibration import load_config

    feats = run.first("features.yaml", "planar features")
    if "calibration" not in run.products:
        raise Skip("needs the calibration step's result")
    cfg_path, calib = run.products["calibration"]
    config = load_config(cfg_path)
    stations = list(config.validation) or list(config.stations)
    clouds = []
    for s in stations:
        pc = ProjectConfig(log=s.log, calibration=calib, station=s.name, drop_no_return=True,
                           output=run.path("projected", f"{s.name}.parquet"))
        run_project(pc)
        clouds.append(pc.output)
    cfg = PlanesConfig(reference=config.ground_truth, clouds=clouds, features=feats, stations_from=calib,
                       stations=[s.name for s in stations], output=run.out / "evaluation" / "planes")
    res = run_planes(cfg)
    run.record_inputs(res)
    n_ref = sum(r["n_ref"] for r in res.rows if r["feature"] != "cumulative")
    return f"{len(stations)} stations, {len(res.rows) - 1} features, {n_ref:,} reference points in them"


def stage_mapping(run: Run) -> str:
    """The rig's and the VLP-16's maps (`map`), and the EKF odometry kept for comparison."""
    configs = run.find("map.yaml")
    if not configs:
        raise Skip(f"no map.yaml (mapping config) in {run.data}")
    cfg_path = configs[0]
    msgs = []
    trajectories = run.products.setdefault("trajectories", {})
    for name, path in (("livox", cfg_path), ("vlp16", cfg_path.parent / "map_vlp16.yaml")):
        if not path.is_file():
            msgs.append(f"{name}: no {path.name}")
            continue
        cfg = MapStageConfig(map_config=path, output=run.out / "mapping" / name)
        res = run_map(cfg)
        run.record_inputs(res)
        s = res.statistics
        run.products[f"map_{name}"] = cfg.output / "map.ply"
        trajectories[f"mapping_{name}"] = cfg.output / "trajectory_tum.txt"
        msgs.append(f"{name}: {s['nodes']} nodes, {s['ndt_accepted']} NDT accepted, {s['loop_closures']} loop closures")
    truth = cfg_path.parent / "truth_tum.txt"
    if truth.is_file():
        _copy_truth(truth, run.out / "mapping" / "truth_tum.txt")
        run.products["truth_tum"] = truth
    ekf = cfg_path.parent / "odometry_filtered.csv"
    if ekf.is_file():  # the EKF odometry alone, the baseline the graph has to beat (data, as TUM)
        a = np.loadtxt(ekf, delimiter=",", skiprows=1, ndmin=2)
        dst = run.path("mapping", "odometry_ekf", "trajectory_tum.txt")
        np.savetxt(dst, a, fmt="%.9f")
        trajectories["ekf"] = dst
    if not any(k.startswith("map_") for k in run.products):
        raise Skip("; ".join(msgs))
    return "; ".join(msgs)


def stage_c2c(run: Run) -> str:
    livox, vlp = run.products.get("map_livox"), run.products.get("map_vlp16")
    if livox is None or vlp is None:
        raise Skip("needs the Livox and the VLP-16 maps from the mapping step")
    out = run.out / "evaluation" / "c2c_livox_vlp16"
    cfg = C2CConfig(compared=livox, reference=vlp, max_distance_m=1.0, export=out / "livox_distance.ply", output=out)
    s = run_c2c(cfg).statistics
    return f"{s['count']:,} points, mean {s['mean'] * 100:.2f} cm"


def stage_dem(run: Run) -> str:
    dem_path = run.first("dem.tif", "DEM GeoTIFF")
    clouds = run.find("rig_cloud.laz", dem_path.parent) or run.find("rig_cloud.las", dem_path.parent)
    if not clouds:
        raise Skip(f"no rig_cloud.laz (the system's cloud) beside {dem_path}")
    out = run.out / "evaluation" / "dem"
    cfg = DEMConfig(cloud=clouds[0], dem=dem_path, auto_sections=True, corridor_m=2.0,
                    fill_gaps=out / "dem_filled.tif", output=out)
    res = run_dem(cfg)
    run.record_inputs(res)
    st = res.statistics
    truth = dem_path.parent / "truth.json"
    if truth.is_file():
        _copy_truth(truth, out / "dem_truth.json")
        run.products["dem_truth"] = truth
    run.products["dem_cloud"] = clouds[0]
    return f"{st['count']:,} points, median dz {fixed(st['median'] * 100, 1)} cm, rms {fixed(st['rms'] * 100, 1)} cm"


def stage_trajectory(run: Run) -> str:
    """APE/RPE of every trajectory the run produced (mapping, odometry) against the truth."""
    estimates: dict[str, Path] = run.products.get("trajectories", {})  # name -> TUM file
    if not estimates:
        raise Skip("no trajectory was estimated in this run (mapping step)")
    truth = run.products.get("truth_tum") or next(iter(run.find("truth_tum.txt")), None)
    if truth is None:
        raise Skip("no reference trajectory (truth_tum.txt) in the dataset")
    msgs, failed = [], []
    for name, path in estimates.items():
        cfg = TrajectoryConfig(reference=truth, estimate=path, align="se3", max_diff_s=0.05,
                               output=run.out / "evaluation" / f"trajectory_{name}")
        try:
            res = run_trajectory(cfg)
        except Exception as exc:  # one estimate failing must not hide the others' numbers
            failed.append(f"{name}: {type(exc).__name__}: {exc}")
            continue
        msgs.append(f"{name}: APE RMSE {res.statistics['ape']['rmse'] * 100:.1f} cm "
                    f"({res.statistics['alignment']} alignment)")
    if failed:
        raise RuntimeError("; ".join(failed + msgs))
    return "; ".join(msgs)


def stage_coverage(run: Run) -> str:
    """Angular coverage vs integration time of the bare Livox, the rig and a VLP-16; ranges of
    the synced capture (|raw point| = L) and of the terrain cloud from the rig's position."""
    ranges = []
    points = run.products.get("points")
    if points is not None:
        ranges.append(f"rig capture (Livox L)={points}")
    dem_cloud, dem_truth = run.products.get("dem_cloud"), run.products.get("dem_truth")
    if dem_cloud is not None and dem_truth is not None:
        truth = json.loads(Path(dem_truth).read_text())
        T = np.asarray(truth["rig_pose_world_from_livox"], dtype=float)
        origin = T[:3, 3] + np.array(list(truth.get("origin_en", [0.0, 0.0])) + [0.0])  # scene -> EPSG:2180
        ranges.append(f"rig terrain cloud={dem_cloud}@" + ",".join(repr(float(v)) for v in origin))
    seconds = 0.5 if run.quick else COVERAGE_SECONDS
    cfg = CoverageConfig(simulate_seconds=seconds, rpm=100.0, resolution_deg=0.5, ranges=ranges,
                         output=run.out / "evaluation" / "coverage")
    res = run_coverage(cfg)
    cov = {k: v["final_coverage"] for k, v in res.statistics["sensors"].items()}
    return f"{seconds:g} s: " + ", ".join(f"{k} {v * 100:.1f} %" for k, v in cov.items())


STAGES: list[Stage] = [
    Stage("sync", ("sync",), stage_sync),
    Stage("calibration", ("calibration",), stage_calibration),
    Stage("planes", ("planes",), stage_planes),
    Stage("mapping", ("mapping", "maps"), stage_mapping),
    Stage("c2c", ("maps",), stage_c2c),
    Stage("dem", ("dem",), stage_dem),
    Stage("trajectory", ("trajectory",), stage_trajectory),
    Stage("coverage", ("coverage",), stage_coverage),
]


# ------------------------------------------------------------------------------------------------
# Driver


def resolve_data(data: str | os.PathLike | None, simulate: bool) -> Path | None:
    if data is not None:
        return Path(data)
    if simulate:
        return None
    for cand in (Path.cwd() / "sample_data", REPO_ROOT / "sample_data"):
        if has_dataset(cand):
            return cand
    return None


OWNED = ("data", "sync", "calibration", "projected", "evaluation", "mapping", "report_figures", "run.json",
         "report.html", "report.pdf", "report_manifest.json")


def prepare_out(out: Path, data: Path | None) -> None:
    """Empty the artefacts of an earlier reproduce run in `out` so no stale result is reported.

    A folder that holds other files and no ``run.json`` is refused rather than cleaned.
    """
    from toolkit.errors import InputError

    if out.exists() and not out.is_dir():
        raise InputError(f"-o/--output {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    entries = [p for p in out.iterdir() if not p.name.startswith(".")]
    if entries and not (out / "run.json").is_file():
        raise InputError(f"-o/--output {out}: folder is not empty and holds no earlier reproduce run (run.json); "
                         "choose an empty or new folder")
    keep = data.resolve() if data is not None else None
    for name in OWNED:
        p = out / name
        if keep is not None and (p.resolve() == keep or p.resolve() in keep.parents):
            continue  # the user's --data inside the output folder is never removed
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def _record(name: str, sections, fn: Callable[[], str]) -> dict:
    t0 = time.perf_counter()
    entry = {"name": name, "sections": list(sections)}
    try:
        entry["message"] = fn()
        entry["status"] = "ok"
    except Skip as exc:
        entry["status"], entry["message"] = "not available", str(exc)
    except Exception as exc:  # a step failed: record it, keep going with the others, fail at the end
        log.debug("stage %s failed:\n%s", name, traceback.format_exc())
        entry["status"], entry["message"] = "failed", f"{type(exc).__name__}: {exc}"
    entry["seconds"] = round(time.perf_counter() - t0, 3)
    return entry


def failures(run_log: dict) -> list[dict]:
    """The entries of a run log whose step failed."""
    return [e for e in run_log.get("stages", []) if e.get("status") == "failed"]


def reproduce(out: str | os.PathLike, data: str | os.PathLike | None = None, simulate: bool = False,
              seed: int = 0, quick: bool = False, pdf: bool = True,
              on_stage: Callable[[dict], None] | None = None, stages: list[Stage] | None = None):
    """Run every step into `out`, then build the report; returns (run_log, ReportResult).

    `stages` defaults to :data:`STAGES`. A failed step is in ``failures(run_log)``; the CLI exits
    non-zero on any."""
    from reports.build import RUN_LOG, build_report

    t0 = time.perf_counter()
    out = Path(out)
    steps = STAGES if stages is None else stages
    run = Run(out=out, data=resolve_data(data, simulate), seed=seed, quick=quick)
    prepare_out(out, run.data)
    entries = []
    if run.data is None:
        entries.append(_record("simulate", (), lambda: simulate_dataset(run)))
        if on_stage:
            on_stage(entries[-1])
    elif data is None and any(st.name == "mapping" for st in steps) and not run.find("map.yaml"):
        # only an older sample_data/ without its mapping part: simulate a short run instead
        entries.append(_record("simulate-mapping", ("mapping", "maps"), lambda: supplement_mapping(run)))
        if on_stage:
            on_stage(entries[-1])
    for st in steps:
        entries.append(_record(st.name, st.sections, lambda st=st: st.run(run)))
        if on_stage:
            on_stage(entries[-1])
    inputs = []
    for p in run.inputs:
        p = Path(p).resolve()
        if p not in inputs:
            inputs.append(p)
    from reports.provenance import dataset_provenance, merge

    # the data's origin as their manifests state it (sample_data/ is simulated too)
    prov = merge([dataset_provenance(d) for d in [run.data, *run.extra_data] if d is not None])
    run_log = {
        "command": " ".join(["mirrorlidar"] + [shlex.quote(a) for a in sys.argv[1:]]),
        "configuration": {"out": str(out), "data": str(run.data) if run.data else None, "seed": seed,
                          "quick": quick, "simulated": prov.simulated,
                          "freshly_simulated": data is None and (simulate or run.data == out / "data"),
                          "simulated_supplements": [str(p) for p in run.extra_data]},
        "provenance": prov.to_dict(),
        "inputs": [str(p) for p in inputs],
        "stages": entries,
        "stages_seconds": round(time.perf_counter() - t0, 3),
    }
    write_json_atomic(out / RUN_LOG, run_log)
    report = build_report(out, pdf=pdf, title="mirrorlidar reproduce: Będkowski & Pełka, Sensors 2023")
    run_log["total_seconds"] = round(time.perf_counter() - t0, 3)
    write_json_atomic(out / RUN_LOG, run_log)
    return run_log, report
