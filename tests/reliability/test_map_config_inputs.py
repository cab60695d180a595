"""Bad `mirrorlidar map` configs: one line naming the file and the field, exit 2, empty OUTDIR."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from cli.main import app


@pytest.mark.parametrize(
    ("text", "needle"),
    [("lidar: {kind: laser}\n", "lidar.kind"),
     ("lidar: {points: p.parquet, calibration: c.json}\ntrajectory: {source: csv, csv: odom.csv}\n", "p.parquet"),
     ("mapping: {submap_distance_m: -1}\n", "lidar"),
     ("lidar: {extrinsic_tait_bryan: [0, 0, 0]}\n", "lidar.extrinsic_tait_bryan"),
     ("lidar: {decimate: two}\n", "lidar.decimate"),
     ("lidar: [unclosed\n", "YAML"), ("", "map.yaml")],
)  # fmt: skip
def test_map_bad_config(tmp_path, text, needle):
    cfg = tmp_path / "map.yaml"
    cfg.write_text(text)
    r = CliRunner().invoke(app, ["map", str(cfg), "-o", str(tmp_path / "out")])
    assert r.exit_code == 2, (r.exit_code, r.output)
    err = r.stderr.strip()
    assert err.startswith("Error: ") and "\n" not in err and "map.yaml" in err and needle in err, err
    out = tmp_path / "out"
    assert not out.exists() or not any(out.iterdir())
