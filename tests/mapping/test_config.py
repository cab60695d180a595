"""The pydantic `map` config: defaults, cross-field checks, options handed to the stages."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from toolkit.mapping.config import MapConfig


def test_minimal_config_and_options():
    cfg = MapConfig.model_validate({"lidar": {"kind": "mirror", "points": "p.parquet", "calibration": "c.json"},
                                    "trajectory": {"source": "csv", "csv": "o.csv"},
                                    "mapping": {"submap_distance_m": 2.0, "ndt_voxel_m": [1.5, 0.75]}})
    opts = cfg.mapping.options(ahrs=False, map_voxel_m=0.1)
    assert opts.submap_distance_m == 2.0 and opts.ndt.voxel_m == (1.5, 0.75)
    assert not opts.ahrs_priors and opts.map_voxel_m == 0.1


@pytest.mark.parametrize("data, field", [
    ({"lidar": {"kind": "mirror", "points": "p.parquet"}}, "calibration"),
    ({"lidar": {"kind": "vlp16"}}, "pcap"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap"}, "trajectory": {"source": "csv"}}, "trajectory.csv"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap"}, "trajectory": {"source": "csv", "csv": "a"},
      "attitude": "imu"}, "trajectory.bag"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap", "min_range_m": 5, "max_range_m": 2}}, "max_range_m"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap"}, "mapping": {"submap_distance_m": 0}}, "submap_distance_m"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap"}, "mapping": {"unknown": 1}}, "unknown"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap"}, "mapping": {"ndt_voxel_m": [0]}}, "ndt_voxel_m"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap", "time_offset_s": float("nan")}}, "time_offset_s"),
    ({"lidar": {"kind": "vlp16", "pcap": "v.pcap"}, "trajectory": {"source": "csv", "csv": "a",
                                                                   "time_offset_s": float("inf")}}, "time_offset_s"),
])
def test_bad_configs_are_rejected(data, field):
    with pytest.raises(ValidationError, match=field.split(".")[-1]):
        MapConfig.model_validate(data)
