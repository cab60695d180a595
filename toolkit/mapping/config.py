"""The `mirrorlidar map` configuration (one pydantic model, split by concern like KISS-ICP's).

```yaml
lidar:       {kind: mirror | vlp16, points: points.parquet, calibration: calib.json,   # mirror
              pcap: vlp16.pcap, time_offset_s: 0.0,                                     # vlp16
              extrinsic_tait_bryan: [px, py, pz, om, fi, ka],   # base_link <- sensor
              min_range_m: 1.0, max_range_m: 80.0, decimate: 1}
trajectory:  {source: csv | bag | ekf | kiss_icp, csv: odom.csv, bag: odom.bag,
              odometry_topic: /odometry/filtered, wheel_topic: ..., imu_topic: /imu/data,
              time_offset_s: 0.0, kiss_voxel_m: 0.5,
              kiss_sweeps_per_frame: 2, kiss_gyro: true}   # kiss_gyro: rotation prior from the bag's IMU
attitude:    accelerometer | imu | trajectory | none   # source of the roll/pitch priors
mapping:     {submap_distance_m: 1.5, loop_radius_m: 5.0, ...}   # see MappingSection
output:      {map_voxel_m: 0.05, las: false}
```
Paths are relative to the YAML file.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from toolkit.mapping.graph import GraphOptions
from toolkit.mapping.ndt import NdtOptions
from toolkit.mapping.pipeline import MappingOptions


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LidarSection(_Strict):
    """The lidar stream: the mirror rig's synced point table or a VLP-16 pcap."""

    kind: Literal["mirror", "vlp16"] = "mirror"
    points: str | None = None
    calibration: str | None = None
    pcap: str | None = None
    time_offset_s: float = Field(0.0, allow_inf_nan=False)
    time_offset_file: str | None = None
    extrinsic_tait_bryan: list[float] = Field(default_factory=lambda: [0.0] * 6, min_length=6, max_length=6)
    min_range_m: float = Field(1.0, ge=0.0)
    max_range_m: float = Field(80.0, gt=0.0)
    decimate: int = Field(1, ge=1)
    chunk_rows: int = Field(1_000_000, ge=1000)

    @model_validator(mode="after")
    def _inputs(self) -> LidarSection:
        if self.kind == "mirror" and (self.points is None or self.calibration is None):
            raise ValueError("lidar.kind mirror needs lidar.points and lidar.calibration")
        if self.kind == "vlp16" and self.pcap is None:
            raise ValueError("lidar.kind vlp16 needs lidar.pcap")
        if self.max_range_m <= self.min_range_m:
            raise ValueError("lidar.max_range_m must be larger than lidar.min_range_m")
        return self


class TrajectorySection(_Strict):
    """Where the unwarping trajectory and the odometry factors come from (§5)."""

    source: Literal["csv", "bag", "ekf", "kiss_icp"] = "csv"
    csv: str | None = None
    bag: str | None = None
    odometry_topic: str = "/odometry/filtered"
    wheel_topic: str = "/husky_velocity_controller/odom"
    imu_topic: str = "/imu/data"
    time_offset_s: float = Field(0.0, allow_inf_nan=False)
    kiss_voxel_m: float = Field(0.5, gt=0.0)
    kiss_max_range_m: float = Field(60.0, gt=0.0)
    kiss_sweeps_per_frame: int = Field(2, ge=1)
    kiss_gyro: bool = True

    @model_validator(mode="after")
    def _inputs(self) -> TrajectorySection:
        if self.source == "csv" and self.csv is None:
            raise ValueError("trajectory.source csv needs trajectory.csv")
        if self.source in ("bag", "ekf") and self.bag is None:
            raise ValueError(f"trajectory.source {self.source} needs trajectory.bag")
        return self


class MappingSection(_Strict):
    """Submaps, NDT candidates and the factor graph."""

    submap_distance_m: float = Field(1.5, ge=0.05, le=1000.0)  # below 5 cm a submap holds a few points only
    submap_voxel_m: float = Field(0.05, ge=0.0)
    ndt_voxel_m: list[Annotated[float, Field(gt=0.0, allow_inf_nan=False)]] = Field(
        default_factory=lambda: [2.0, 1.0], min_length=1)
    ndt_source_downsample_m: float = Field(0.5, gt=0.0)
    ndt_target_downsample_m: float = Field(0.2, gt=0.0)
    ndt_min_fitness: float = Field(0.5, ge=0.0, le=1.0)
    ndt_consecutive_skip: int = Field(2, ge=1)
    loop_radius_m: float = Field(5.0, ge=0.0)
    loop_min_separation_m: float = Field(15.0, ge=0.0)
    loop_stride: int = Field(2, ge=1)
    odom_sigma_m_per_m: float = Field(0.03, gt=0.0)
    ahrs_sigma_deg: float = Field(0.5, gt=0.0)
    huber_k: float = Field(1.345, gt=0.0)
    ahrs_window: bool = True
    ahrs_correlation_s: float = Field(2.0, gt=0.0)
    accel_sigma_floor_deg: float = Field(0.02, gt=0.0)
    refine_passes: int = Field(0, ge=0, le=3)

    def options(self, ahrs: bool, map_voxel_m: float) -> MappingOptions:
        """The stage options."""
        return MappingOptions(
            submap_distance_m=self.submap_distance_m, submap_voxel_m=self.submap_voxel_m,
            ndt=NdtOptions(voxel_m=tuple(self.ndt_voxel_m), source_downsample_m=self.ndt_source_downsample_m,
                           target_downsample_m=self.ndt_target_downsample_m, min_fitness=self.ndt_min_fitness),
            graph=GraphOptions(odom_sigma_m_per_m=self.odom_sigma_m_per_m, ahrs_sigma_deg=self.ahrs_sigma_deg,
                               huber_k=self.huber_k),
            ndt_consecutive_skip=self.ndt_consecutive_skip, loop_radius_m=self.loop_radius_m,
            loop_min_separation_m=self.loop_min_separation_m, loop_stride=self.loop_stride, ahrs_priors=ahrs,
            map_voxel_m=map_voxel_m, refine_passes=self.refine_passes, ahrs_window=self.ahrs_window,
            ahrs_correlation_s=self.ahrs_correlation_s, accel_sigma_floor_deg=self.accel_sigma_floor_deg)


class OutputSection(_Strict):
    """What is written besides trajectory_tum.txt, map.ply and graph.json."""

    map_voxel_m: float = Field(0.05, ge=0.0)
    las: bool = False


class MapConfig(_Strict):
    """The whole `mirrorlidar map` config."""

    lidar: LidarSection
    trajectory: TrajectorySection = TrajectorySection(source="kiss_icp")
    attitude: Literal["accelerometer", "imu", "trajectory", "none"] = "trajectory"
    mapping: MappingSection = MappingSection()
    output: OutputSection = OutputSection()

    @model_validator(mode="after")
    def _attitude(self) -> MapConfig:
        if self.attitude in ("imu", "accelerometer") and self.trajectory.bag is None:
            raise ValueError(f"attitude {self.attitude} needs trajectory.bag (the IMU topic is read from it)")
        if self.attitude == "trajectory" and self.trajectory.source == "kiss_icp":
            raise ValueError("attitude trajectory needs an odometry trajectory; with kiss_icp use imu or none")
        return self
