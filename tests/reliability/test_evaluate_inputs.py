"""Bad inputs to `mirrorlidar evaluate`: one line, exit 2, nothing written to the output folder."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from toolkit.io.clouds import write_cloud


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def assert_input_error(r, *needles):
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    err = r.stderr.strip()
    assert err.startswith("Error: ") and "\n" not in err and "Traceback" not in r.output, err
    for n in needles:
        assert n in err, (n, err)


def no_output(folder):
    return not folder.exists() or not any(folder.iterdir())


@pytest.fixture()
def clouds(tmp_path):
    rng = np.random.default_rng(0)
    ref = np.column_stack([rng.uniform(0, 10, 3000), rng.uniform(0, 10, 3000), np.zeros(3000)])
    write_cloud(tmp_path / "ref.pcd", ref)
    write_cloud(tmp_path / "cmp.ply", ref[:500] + [0, 0, 0.01])
    return tmp_path / "ref.pcd", tmp_path / "cmp.ply"


@pytest.mark.slow
def test_c2c_truncated_and_garbage_clouds(tmp_path, clouds):
    ref, cmp_ = clouds
    cut = tmp_path / "cut.pcd"
    cut.write_bytes(ref.read_bytes()[:-10])
    assert_input_error(run("evaluate", "c2c", cmp_, cut, "-o", tmp_path / "out"), "cut.pcd", "truncated")
    assert no_output(tmp_path / "out")
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"\x00" * 100)
    assert_input_error(run("evaluate", "c2c", junk, ref, "-o", tmp_path / "out"), "junk.ply", "not a PLY")
    assert no_output(tmp_path / "out")
    empty = tmp_path / "empty.xyz"
    empty.write_text("")
    assert_input_error(run("evaluate", "c2c", empty, ref, "-o", tmp_path / "out"), "empty.xyz")
    assert no_output(tmp_path / "out")
    r = run("evaluate", "c2c", cmp_, ref, "-o", tmp_path / "good")
    assert r.exit_code == 0, r.output  # the same command on good input works


@pytest.mark.parametrize(
    ("text", "needle"),
    [("features:\n  - {name: A}\n", "features[0]"), ("features:\n  - {name: A, box: [0, 0, 0, 1, 1]}\n", "box"),
     ("features:\n  - {name: A, center: [1, 2, x], radius: 0.5}\n", "center"),
     ("features: [unclosed\n", "features.yaml"), ("nothing: here\n", "features")],
)  # fmt: skip
def test_planes_bad_features_yaml(tmp_path, clouds, text, needle):
    ref, cmp_ = clouds
    f = tmp_path / "features.yaml"
    f.write_text(text)
    r = run(
        "evaluate", "planes", "--reference", ref, "--cloud", cmp_, "--features", f, "-o", tmp_path / "out"
    )
    assert_input_error(r, needle)
    assert no_output(tmp_path / "out")


def test_dem_not_a_raster(tmp_path, clouds):
    ref, _ = clouds
    dem = tmp_path / "dem.tif"
    dem.write_bytes(b"II*\x00garbage")
    assert_input_error(run("evaluate", "dem", ref, dem, "-o", tmp_path / "out"), "dem.tif")
    assert no_output(tmp_path / "out")


@pytest.mark.parametrize(
    ("text", "needle"),
    [("0 0 0 0 0 0 0 1\n1 1 1 1 0 0 0\n", "line 2"), ("0 0 0 0 0 0 0 1\n1 a 0 0 0 0 0 1\n", "line 2"), ("", "tum")],
)  # fmt: skip
def test_trajectory_bad_tum(tmp_path, text, needle):
    good = tmp_path / "ref.txt"
    good.write_text("".join(f"{i} {i} 0 0 0 0 0 1\n" for i in range(20)))
    bad = tmp_path / "est_tum.txt"
    bad.write_text(text)
    r = run("evaluate", "trajectory", good, bad, "-o", tmp_path / "out")
    assert_input_error(r, "est_tum.txt")
    assert needle.lower() in r.stderr.lower()
    assert no_output(tmp_path / "out")
