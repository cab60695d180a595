"""Calibration config (DESIGN.md §4): relative paths, defaults, one-line errors per bad field."""

from __future__ import annotations

import pytest
import yaml

from toolkit.calibration.config import load_config
from toolkit.errors import InputError


def _write(tmp_path, data: dict | str, touch=("gt.pcd", "s2.csv", "s1.csv")):
    for name in touch:
        (tmp_path / name).write_text("x")
    p = tmp_path / "calib.yaml"
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return p


def _base() -> dict:
    return {"ground_truth": "gt.pcd", "model": "physical",
            "stations": [{"name": "s2", "log": "s2.csv", "pose_tait_bryan": [1, 2, 3, 0, -1.5, 0]}],
            "validation": [{"name": "s1", "log": "s1.csv", "pose_tait_bryan": [0, 0, 1, 0, -1.5, 0]}],
            "solver": {"iterations": 50, "radius_m": [0.5, 0.3, 0.1], "min_range_m": 3.0, "voxel_m": 0.1,
                       "residual": "point_to_plane", "robust": "cauchy"}}


def test_paths_resolved_against_the_yaml_folder(tmp_path):
    cfg = load_config(_write(tmp_path, _base()))
    assert cfg.ground_truth == tmp_path / "gt.pcd"
    assert cfg.stations[0].log == tmp_path / "s2.csv"
    assert cfg.validation[0].log == tmp_path / "s1.csv"
    assert cfg.initial is None and cfg.model == "physical"
    assert cfg.solver.radius_m == [0.5, 0.3, 0.1] and cfg.solver.robust == "cauchy"


def test_initial_plane_is_normalised(tmp_path):
    data = _base() | {"initial": {"mirror_plane": [-2, 0, 0, 0.3], "axis": {"py": 0.01, "fi": 0.1}}}
    cfg = load_config(_write(tmp_path, data))
    assert cfg.initial.mirror_plane == pytest.approx([-1, 0, 0, 0.15])
    assert cfg.initial.axis.py == 0.01 and cfg.initial.axis.pz == 0.0


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["stations"][0].update(pose_tait_bryan=[1, 2, 3]), "stations[0].pose_tait_bryan"),
    (lambda d: d["solver"].update(residual="point_to_line"), "solver.residual"),
    (lambda d: d["solver"].update(robust="tukey"), "solver.robust"),
    (lambda d: d["solver"].update(radius_m=[]), "solver.radius_m"),
    (lambda d: d["solver"].update(voxel_m=-1), "solver.voxel_m"),
    (lambda d: d["solver"].update(seed=-1), "solver.seed"),
    (lambda d: d.update(model="pinhole"), "model"),
    (lambda d: d.pop("ground_truth"), "ground_truth"),
    (lambda d: d.update(stations=[]), "stations"),
    (lambda d: d.update(initial={"mirror_plane": [0, 0, 0, 1]}), "initial.mirror_plane"),
    (lambda d: d.update(colour="blue"), "colour"),
    (lambda d: d["validation"][0].update(name="s2"), "unique"),
])
def test_bad_fields_name_the_field(tmp_path, mutate, field):
    data = _base()
    mutate(data)
    with pytest.raises(InputError) as exc:
        load_config(_write(tmp_path, data))
    msg = str(exc.value)
    assert "\n" not in msg and str(tmp_path / "calib.yaml") in msg and field in msg


def test_missing_files_and_bad_yaml(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(InputError, match=r"validation\[0\]\.log: file not found"):
        load_config(_write(tmp_path, _base(), touch=("gt.pcd", "s2.csv")))
    with pytest.raises(InputError, match="line 3 invalid YAML"):
        load_config(_write(tmp_path, "ground_truth: gt.pcd\nstations: [a, b\nmodel: x\n"))
    with pytest.raises(InputError, match="mapping"):
        load_config(_write(tmp_path, "- 1\n- 2\n"))
