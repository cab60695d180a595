"""Calibration JSON: round trip, normalisation, one-line errors."""

import json

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.calibration_file import (
    MAX_CALIBRATION_BYTES,
    MirrorCalibration,
    load_calibration,
    save_calibration,
)


def _calib(**kw):
    data = {"model": "physical", "mirror_plane": [-2.0, 1.0, 0.0, 0.3],
            "axis": {"py": 0.01, "pz": 0.0, "fi": 0.02, "ka": -0.01},
            "stations": {"s1": {"pose_tait_bryan": [1, 2, 3, 0.1, 1.5707963267948966, 0]}}}
    data.update(kw)
    return data


def test_round_trip_and_normalisation(tmp_path):
    c = MirrorCalibration.model_validate(_calib())
    assert np.linalg.norm(c.mirror_plane[:3]) == pytest.approx(1.0)
    assert c.mirror_plane[3] == pytest.approx(0.3 / np.sqrt(5))
    p = tmp_path / "c.json"
    save_calibration(p, c)
    c2 = load_calibration(p)
    assert c2 == c
    assert c2.station_pose("s1")[2, 3] == 3


@pytest.mark.parametrize("patch, needle", [
    ({"mirror_plane": [0, 0, 0, 1]}, "zero"),
    ({"mirror_plane": [1, 0, 0]}, "mirror_plane"),
    ({"model": "magic"}, "model"),
    ({"axis": {"py": "x"}}, "axis.py"),
    ({"mirror_plane": [1e200, 0, 0, 0.1]}, "m from the rotation axis"),  # normalises to d = 1e-201 m
    ({"mirror_plane": [0, 0, 1, 250.0]}, "is d in metres"),  # d in mm
])
def test_bad_fields_name_the_field(tmp_path, patch, needle):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(_calib(**patch)))
    with pytest.raises(InputError) as e:
        load_calibration(p)
    assert needle in str(e.value) and "\n" not in str(e.value) and str(p) in str(e.value)


def test_missing_required_and_bad_json(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps({"model": "physical", "axis": {}}))
    with pytest.raises(InputError, match="mirror_plane"):
        load_calibration(p)
    p.write_text("{not json")
    with pytest.raises(InputError, match="line 1"):
        load_calibration(p)
    with pytest.raises(InputError, match="not found"):
        load_calibration(tmp_path / "nope.json")


def test_unknown_station_lists_known_ones():
    c = MirrorCalibration.model_validate(_calib())
    with pytest.raises(InputError, match="s1"):
        c.station_pose("s9")


@pytest.mark.parametrize("text, needle", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"model": "physical", "mirror_plane": [' + "9" * 5000 + ', 0, 0, 0.1], "axis": {}}', "digits"),
])
def test_hostile_json_is_a_one_line_error(tmp_path, text, needle):
    p = tmp_path / "hostile.json"
    p.write_text(text)
    with pytest.raises(InputError, match=needle) as e:
        load_calibration(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_an_oversized_file_is_refused_in_one_message(tmp_path):
    p = tmp_path / "huge.json"
    with open(p, "wb") as fh:
        fh.truncate(MAX_CALIBRATION_BYTES + 1)  # sparse: the size is all that is checked
    with pytest.raises(InputError) as e:
        load_calibration(p)
    assert str(e.value) == (f"{p}: {MAX_CALIBRATION_BYTES + 1:,} bytes is not a calibration JSON "
                            f"(at most {MAX_CALIBRATION_BYTES:,} bytes expected)")
