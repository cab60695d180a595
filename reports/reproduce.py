"""`mirrorlidar reproduce`: every available stage on a dataset, then the report.

Each stage is a small function over a :class:`Run` that calls the toolkit's stage functions
directly (no subprocesses), writes its artefacts under ``OUT/<stage>/`` through the result
objects' own ``save`` methods, and returns a one-line message. A stage whose toolkit module is
not installed, or whose inputs are not in the dataset, raises :class:`Skip`; it is recorded as
"not available" in ``OUT/run.json`` (and so in the report's manifest), never faked. A stage
that fails is recorded with its error and the run goes on.

Dataset resolution: ``--data DIR``; else the repository's ``sample_data/`` when it holds a
dataset; else a fresh set simulated into ``OUT/data`` by :mod:`toolkit.sim`.
"""

from __future__ import annotations

import importlib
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

from toolkit.io.atomic import write_json_atomic

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[1]
MAPPING_SECONDS = 120.0  # of the NPP loop in a freshly simulated set (the whole loop is ~400 s)
SUPPLEMENT_MAPPING_SECONDS = 45.0  # when a sample_data/ has no mapping part (the bundled one has)


class Skip(Exception):  # noqa: N818 - a control-flow signal, not an error
    """The stage cannot run here (module not built, inputs not in the dataset)."""


def need(module: str, *names: str):
    """Import `module` (and get `names` from it) or raise :class:`Skip` saying what is missing."""
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise Skip(f"{module} is not available ({exc})") from None
    missing = [n for n in names if not hasattr(mod, n)]
    if missing:
        raise Skip(f"{module} has no {', '.join(missing)}")
    return mod if not names else (getattr(mod, names[0]) if len(names) == 1 else
                                  tuple(getattr(mod, n) for n in names))


@dataclass
class Run:
    """State shared by the stages of one reproduce run."""

    out: Path
    data: Path | None
    seed: int = 0
    quick: bool = False
    inputs: list[Path] = field(default_factory=list)
    products: dict[str, object] = field(default_factory=dict)  # stage outputs later stages use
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
        d = self.out.joinpath(*parts)
        d.mkdir(parents=True, exist_ok=True)
        return d


@dataclass
class Stage:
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
    data = run.dir("data")
    if run.quick:
        simulate_sample = need("toolkit.sim.sample", "simulate_sample")
        simulate_sample(data, seed=run.seed)
        run.data = data
        return f"simulated the sample-size set into {data}"
    made = []
    simulate_capture = need("toolkit.sim.capture", "simulate_capture")
    from toolkit.sim.rig import RigConfig

    rig = RigConfig()
    rig.clock.pps_lock_s = 0.3  # a pre-lock segment, as a real power-up
    simulate_capture(data / "capture", "parking", seconds=3.0, rpm=200.0, seed=run.seed, rig=rig)
    made.append("capture (3 s)")
    try:
        mod = need("toolkit.sim.calibration_dataset")
        cfg = mod.CalibrationDatasetConfig(seconds_per_station=2.0, decimate=2, tls_step_deg=0.2, gt_voxel_m=0.06,
                                           write_e57=False)
        mod.simulate_calibration(data / "calibration", seed=run.seed, cfg=cfg)
        made.append("calibration (5 stations × 2 s)")
    except Skip as exc:
        log.info("no calibration dataset: %s", exc)
    try:
        mod = need("toolkit.sim.dem")
        mod.simulate_dem(data / "dem", seed=run.seed, cfg=mod.DemDatasetConfig(rig_seconds=3.0))
        made.append("DEM (3 s rig cloud)")
    except Skip as exc:
        log.info("no DEM dataset: %s", exc)
    try:
        mod = need("toolkit.sim.mapping_dataset", "write_mapping_dataset", "MappingDatasetConfig")
        write_mapping_dataset, MappingDatasetConfig = mod
        write_mapping_dataset(data / "mapping", seed=run.seed,
                              cfg=MappingDatasetConfig(vlp16=True, seconds=MAPPING_SECONDS))
        made.append(f"mapping ({MAPPING_SECONDS:g} s, rig + VLP-16)")
    except Skip as exc:
        log.info("no mapping dataset: %s", exc)
    run.data = data
    return f"simulated {', '.join(made)} into {data}"


def supplement_mapping(run: Run) -> str:
    """A sample_data/ without a mapping part (the bundled one has ``mapping/``): simulate a short
    run into OUT/data/mapping."""
    if run.find("map.yaml"):
        raise Skip("the dataset has a mapping run")
    write_mapping_dataset, MappingDatasetConfig = need("toolkit.sim.mapping_dataset", "write_mapping_dataset",
                                                       "MappingDatasetConfig")
    seconds = 30.0 if run.quick else SUPPLEMENT_MAPPING_SECONDS
    folder = run.dir("data", "mapping")
    write_mapping_dataset(folder, seed=run.seed, cfg=MappingDatasetConfig(vlp16=True, seconds=seconds))
    run.extra_data.append(folder)
    return f"{run.data} has no mapping run: simulated {seconds:g} s of the NPP run (rig + VLP-16) into {folder}"


# ------------------------------------------------------------------------------------------------
# Stages


def stage_sync(run: Run) -> str:
    pcap = run.first("capture.pcap", "raw capture")
    SyncConfig, sync_capture = need("toolkit.sync", "SyncConfig", "sync_capture")
    out = run.dir("sync")
    res = sync_capture(pcap, out / "points.parquet", SyncConfig())
    run.products["points"] = out / "points.parquet"
    truth = pcap.parent / "manifest.json"
    if truth.is_file():  # simulated capture: its parameters travel with the run
        shutil.copyfile(truth, out / "capture_manifest.json")
    lv = res.health["livox"]
    return f"{pcap.name}: {lv['points_written']:,} points, {lv['drops']} drops, {lv['reorders']} reorders"


def _project_world(calib, log_path: Path, pose: np.ndarray) -> np.ndarray:
    from toolkit.geometry.se3 import transform_points
    from toolkit.io.csvlog import read_log

    cols = read_log(log_path)
    raw = np.column_stack([cols["x"], cols["y"], cols["z"]])
    keep = np.linalg.norm(raw, axis=1) > 0
    pts = calib.project(raw[keep], cols["angle"][keep])
    return transform_points(pose, pts)


def stage_calibration(run: Run) -> str:
    cal = need("toolkit.calibration")
    load_config, calibrate = cal.load_config, cal.calibrate
    cfg_path = run.first("calib.yaml", "calibration config")
    config = load_config(cfg_path)
    run.inputs += [Path(config.ground_truth)] + [Path(s.log) for s in list(config.stations) + list(config.validation)]
    out = run.dir("calibration")
    truth = cfg_path.parent / "truth.json"
    if truth.is_file():  # simulated data: the truth travels with the run, for the report
        shutil.copyfile(truth, out / "truth.json")
    from toolkit.io.calibration_file import save_calibration

    msgs = []
    for model in ("physical", "paper"):
        res = calibrate(config, model=model)
        calib = res.to_calibration()
        path = out / f"calib_{model}.json"
        save_calibration(path, calib)
        run.products[f"calibration_{model}"] = (path, calib, config)
        _residuals(run, config, calib, out / f"residuals_{model}.parquet")
        msgs.append(f"{model}: RMS {res.rms_m * 1000:.2f} mm, {res.iterations} it")
    return "; ".join(msgs)


def _residuals(run: Run, config, calib, path: Path) -> None:
    """Signed point-to-plane residuals of every station's projected points against the TLS
    cloud (partner within the last matching radius, planar neighbourhood), as the solver uses."""
    import pandas as pd

    from toolkit.calibration.correspondences import GroundTruth, match
    from toolkit.io.atomic import atomic_path
    from toolkit.io.clouds import read_cloud

    solver = config.solver
    gt = run.products.get("gt_tree")
    if gt is None:
        gt = GroundTruth.build(read_cloud(config.ground_truth).xyz, normal_knn=solver.normal_knn)
        run.products["gt_tree"] = gt
    frames = []
    for s in list(config.stations) + list(config.validation):
        world = _project_world(calib, Path(s.log), calib.station_pose(s.name))
        if len(world) > 100_000:
            world = world[np.random.default_rng(0).choice(len(world), 100_000, replace=False)]
        m = match(gt, world, radius_m=min(solver.radius_m), max_variation=solver.max_variation)
        r = np.einsum("ij,ij->i", world[m.query] - gt.points[m.target], m.normal)
        role = "calibration" if s in config.stations else "validation"
        frames.append(pd.DataFrame({"station": f"{s.name} ({role})", "residual_m": r}))
    with atomic_path(path) as tmp:
        pd.concat(frames, ignore_index=True).to_parquet(tmp)


def stage_planes(run: Run) -> str:
    planes = need("toolkit.evaluation.planes")
    need("toolkit.evaluation.planes", "evaluate_planes", "features_from_config")
    feats = run.first("features.yaml", "planar features")
    if "calibration_physical" not in run.products:
        raise Skip("needs the calibration stage's result")
    _, calib, config = run.products["calibration_physical"]
    from toolkit.io.clouds import read_cloud

    ref = read_cloud(config.ground_truth).xyz
    val = list(config.validation) or list(config.stations)
    cloud = np.concatenate([_project_world(calib, Path(s.log), calib.station_pose(s.name)) for s in val])
    import yaml

    with open(feats, encoding="utf-8") as fh:
        features, sensor = planes.features_from_config(yaml.safe_load(fh), source=str(feats))
    if sensor is None:  # each feature seen from the nearest station whose points are evaluated
        import dataclasses

        pos = np.array([calib.station_pose(s.name)[:3, 3] for s in val])

        def centre(f):
            return f.center if f.center is not None else (f.box[:3] + f.box[3:]) / 2

        features = [f if f.sensor is not None else dataclasses.replace(
            f, sensor=pos[np.argmin(np.linalg.norm(pos - centre(f), axis=1))]) for f in features]
    res = planes.evaluate_planes(ref, cloud, features, sensor=sensor)
    res.save(run.dir("evaluation", "planes"))
    return f"{len(val)} stations against {len(ref):,} reference points"


def mapping_stage(load_config: Callable, run_map: Callable) -> Stage:
    """The mapping stage over `mirrorlidar map`'s own config loader and driver (passed in by the
    CLI, which owns them): the rig's and the VLP-16's maps, and the EKF odometry for comparison."""

    def stage_mapping(run: Run) -> str:
        configs = run.find("map.yaml")
        if not configs:
            raise Skip(f"no map.yaml (mapping config) in {run.data}")
        cfg_path = configs[0]
        run.inputs.append(cfg_path)
        out = run.dir("mapping")
        msgs = []
        trajectories = run.products.setdefault("trajectories", {})
        for name, path in (("livox", cfg_path), ("vlp16", cfg_path.parent / "map_vlp16.yaml")):
            if not path.is_file():
                msgs.append(f"{name}: no {path.name}")
                continue
            cfg = load_config(path)
            for sec, attr in (("lidar", "points"), ("lidar", "pcap"), ("trajectory", "csv")):
                v = getattr(getattr(cfg, sec), attr, None)
                if v:
                    run.inputs.append(Path(v))
            summary = run_map(cfg, run.dir("mapping", name))
            run.products[f"map_{name}"] = out / name / "map.ply"
            trajectories[f"mapping_{name}"] = out / name / "trajectory_tum.txt"
            msgs.append(f"{name}: {summary.get('nodes')} nodes, {summary.get('ndt_accepted')} NDT accepted, "
                        f"{summary.get('loop_closures')} loop closures")
        truth = cfg_path.parent / "truth_tum.txt"
        if truth.is_file():
            shutil.copyfile(truth, out / "truth_tum.txt")
            run.products["truth_tum"] = out / "truth_tum.txt"
        ekf = cfg_path.parent / "odometry_filtered.csv"
        if ekf.is_file():  # the EKF odometry alone, the baseline the graph has to beat
            a = np.loadtxt(ekf, delimiter=",", skiprows=1, ndmin=2)
            d = run.dir("mapping", "odometry_ekf")
            np.savetxt(d / "trajectory_tum.txt", a, fmt="%.9f")
            trajectories["ekf"] = d / "trajectory_tum.txt"
        if not any(k.startswith("map_") for k in run.products):
            raise Skip("; ".join(msgs))
        return "; ".join(msgs)

    return Stage("mapping", ("mapping", "maps"), stage_mapping)


def stage_c2c(run: Run) -> str:
    c2c = need("toolkit.evaluation.c2c", "c2c_distances")
    livox, vlp = run.products.get("map_livox"), run.products.get("map_vlp16")
    if livox is None or vlp is None:
        raise Skip("needs the Livox and the VLP-16 maps from the mapping stage")
    from toolkit.io.clouds import read_cloud

    a, b = read_cloud(livox).xyz, read_cloud(vlp).xyz
    res = c2c(a, b, max_distance=1.0, keep_points=True)
    out = run.dir("evaluation", "c2c_livox_vlp16")
    res.save(out, export=out / "livox_distance.ply")
    s = res.statistics
    return f"{s['count']:,} points, mean {s['mean'] * 100:.2f} cm"


def stage_dem(run: Run) -> str:
    dem_differences, fill_gaps = need("toolkit.evaluation.dem", "dem_differences", "fill_gaps")
    read_dem = need("toolkit.io.dem", "read_dem")
    dem_path = run.first("dem.tif", "DEM GeoTIFF")
    clouds = run.find("rig_cloud.laz", dem_path.parent) or run.find("rig_cloud.las", dem_path.parent)
    if not clouds:
        raise Skip(f"no rig_cloud.laz (the system's cloud) beside {dem_path}")
    run.inputs.append(clouds[0])
    from toolkit.io.clouds import read_cloud

    dem = read_dem(dem_path)
    cloud = read_cloud(clouds[0])
    xyz = cloud.xyz
    # Two cross sections (Figs. 20-21) through the middle of the cloud, east-west and north-south,
    # spanning 99 % of its extent (the rig's points thin out with range).
    lo, hi = np.percentile(xyz[:, :2], [0.5, 99.5], axis=0)
    c = np.median(xyz[:, :2], axis=0)
    lines = [np.array([[lo[0], c[1]], [hi[0], c[1]]]), np.array([[c[0], lo[1]], [c[0], hi[1]]])]
    res = dem_differences(xyz, dem, cloud_crs=cloud.crs, polylines=lines, corridor_width=2.0,
                                  names=["east-west", "north-south"])
    out = run.dir("evaluation", "dem")
    res.save(out)
    fill_gaps(dem, xyz, cloud_crs=cloud.crs).save(out)
    truth = dem_path.parent / "truth.json"
    if truth.is_file():
        shutil.copyfile(truth, out / "dem_truth.json")
        run.products["dem_truth"] = truth
    run.products["dem_cloud"] = xyz
    st = res.statistics
    return f"{st['count']:,} points, median dz {st['median'] * 100:.1f} cm, rms {st['rms'] * 100:.1f} cm"


def stage_trajectory(run: Run) -> str:
    """APE/RPE of every trajectory the run produced (mapping, odometry) against the truth."""
    evaluate_trajectory = need("toolkit.evaluation.trajectory", "evaluate_trajectory")
    read_tum = need("toolkit.io.trajectory", "read_tum")
    estimates: dict[str, Path] = run.products.get("trajectories", {})  # name -> TUM file
    if not estimates:
        raise Skip("no trajectory was estimated in this run (mapping stage)")
    truth = run.products.get("truth_tum") or next(iter(run.find("truth_tum.txt")), None)
    if truth is None:
        raise Skip("no reference trajectory (truth_tum.txt) in the dataset")
    ref = read_tum(truth)
    msgs, done = [], 0
    for name, path in estimates.items():
        try:
            try:
                res = evaluate_trajectory(ref, read_tum(path), align="se3", max_diff=0.05)
            except Exception as exc:  # a (nearly) straight path: Umeyama's SE(3) fit is degenerate
                if "egenerate" not in str(exc):
                    raise
                res = evaluate_trajectory(ref, read_tum(path), align="origin", max_diff=0.05)
        except Exception as exc:
            msgs.append(f"{name}: failed ({type(exc).__name__}: {exc})")
            continue
        res.save(run.dir("evaluation", f"trajectory_{name}"))
        done += 1
        msgs.append(f"{name}: APE RMSE {res.ape.statistics['rmse'] * 100:.1f} cm ({res.alignment} alignment)")
    if not done:
        raise RuntimeError("; ".join(msgs))
    return "; ".join(msgs)


def stage_coverage(run: Run) -> str:
    """Angular coverage vs integration time of the bare Livox, the rig and a VLP-16; ranges."""
    coverage_comparison, pattern_directions = need("toolkit.evaluation.coverage", "coverage_comparison",
                                                   "pattern_directions")
    seconds = 0.5 if run.quick else 5.0
    sensors = {}
    for name, rpm in (("livox", None), ("rig", 100.0), ("vlp16", 600.0)):
        t, d, fov = pattern_directions(name, seconds, rpm=rpm)
        sensors[name] = (d, t, fov)
    ranges = {}
    points = run.products.get("points")
    if points is not None:  # measured Livox ranges of the synced capture (|raw point| = L)
        from toolkit.io.tables import read_table

        cols = read_table(points, columns=["x", "y", "z"])
        ranges["rig capture (Livox L)"] = np.sqrt(cols["x"] ** 2 + cols["y"] ** 2 + cols["z"] ** 2)
    dem_cloud, dem_truth = run.products.get("dem_cloud"), run.products.get("dem_truth")
    if dem_cloud is not None and dem_truth is not None:  # distance of the rig's points from its position
        import json

        truth = json.loads(Path(dem_truth).read_text())
        T = np.asarray(truth["rig_pose_world_from_livox"], dtype=float)
        origin = T[:3, 3] + np.array(list(truth.get("origin_en", [0.0, 0.0])) + [0.0])  # scene → EPSG:2180
        ranges["rig terrain cloud"] = np.linalg.norm(dem_cloud - origin, axis=1)
    res = coverage_comparison(sensors, resolution_deg=0.5, ranges=ranges)
    res.save(run.dir("evaluation", "coverage"))
    cov = {k: v.coverage[-1] for k, v in res.sensors.items()}
    return f"{seconds:g} s: " + ", ".join(f"{k} {v * 100:.1f} %" for k, v in cov.items())


STAGES: list[Stage] = [
    Stage("sync", ("sync",), stage_sync),
    Stage("calibration", ("calibration",), stage_calibration),
    Stage("planes", ("planes",), stage_planes),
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


OWNED = ("data", "sync", "calibration", "evaluation", "mapping", "report_figures", "run.json", "report.html",
         "report.pdf", "report_manifest.json")


def prepare_out(out: Path, data: Path | None) -> None:
    """Empty the artefacts of an earlier reproduce run in `out` so no stale result is reported.

    A folder that holds other files and no ``run.json`` is refused rather than cleaned.
    """
    from toolkit.errors import InputError

    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    entries = [p for p in out.iterdir() if not p.name.startswith(".")]
    if entries and not (out / "run.json").is_file():
        raise InputError(f"--out {out}: folder is not empty and holds no earlier reproduce run (run.json); "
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
    except Exception as exc:  # a stage failed: record it, keep going with the others
        log.debug("stage %s failed:\n%s", name, traceback.format_exc())
        entry["status"], entry["message"] = "failed", f"{type(exc).__name__}: {exc}"
    entry["seconds"] = round(time.perf_counter() - t0, 3)
    return entry


def with_stage(stage: Stage, before: str, stages: list[Stage] | None = None) -> list[Stage]:
    """`stages` (default: :data:`STAGES`) with `stage` inserted before the one named `before`."""
    out = list(STAGES if stages is None else stages)
    names = [s.name for s in out]
    out.insert(names.index(before) if before in names else len(out), stage)
    return out


def reproduce(out: str | os.PathLike, data: str | os.PathLike | None = None, simulate: bool = False,
              seed: int = 0, quick: bool = False, pdf: bool = True,
              on_stage: Callable[[dict], None] | None = None, stages: list[Stage] | None = None):
    """Run every available stage into `out`, then build the report; returns (run_log, ReportResult).

    `stages` defaults to :data:`STAGES`; the CLI adds the mapping stage, whose driver lives in
    ``cli/map.py`` (see :func:`with_stage`)."""
    from reports.build import RUN_LOG, build_report

    t0 = time.perf_counter()
    out = Path(out)
    run = Run(out=out, data=resolve_data(data, simulate), seed=seed, quick=quick)
    prepare_out(out, run.data)
    entries = []
    if run.data is None:
        entries.append(_record("simulate", (), lambda: simulate_dataset(run)))
        if on_stage:
            on_stage(entries[-1])
    elif data is None and any(st.name == "mapping" for st in (stages or [])) and not run.find("map.yaml"):
        # only an older sample_data/ without its mapping part: simulate a short run instead
        entries.append(_record("simulate-mapping", ("mapping", "maps"), lambda: supplement_mapping(run)))
        if on_stage:
            on_stage(entries[-1])
    for st in stages if stages is not None else STAGES:
        entries.append(_record(st.name, st.sections, lambda st=st: st.run(run)))
        if on_stage:
            on_stage(entries[-1])
    inputs = []
    for p in run.inputs:
        p = Path(p).resolve()
        if p not in inputs:
            inputs.append(p)
    run_log = {
        "command": " ".join(["mirrorlidar"] + [shlex.quote(a) for a in sys.argv[1:]]),
        "configuration": {"out": str(out), "data": str(run.data) if run.data else None, "seed": seed,
                          "quick": quick, "simulated": data is None and (simulate or run.data == out / "data"),
                          "simulated_supplements": [str(p) for p in run.extra_data]},
        "inputs": [str(p) for p in inputs],
        "stages": entries,
        "stages_seconds": round(time.perf_counter() - t0, 3),
    }
    write_json_atomic(out / RUN_LOG, run_log)
    report = build_report(out, pdf=pdf, title="mirrorlidar reproduce: Będkowski & Pełka, Sensors 2023")
    run_log["total_seconds"] = round(time.perf_counter() - t0, 3)
    write_json_atomic(out / RUN_LOG, run_log)
    return run_log, report
