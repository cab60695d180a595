"""The public interface: `import toolkit` is lazy and side-effect free; every name it lists
resolves; `toolkit.data.sample` finds the bundled data or says what is missing."""

from __future__ import annotations

import subprocess
import sys

import pytest

import toolkit
from toolkit.errors import InputError


def _python(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.strip()


def test_import_toolkit_loads_no_numerical_library_and_keeps_the_backend():
    out = _python("import sys, toolkit; print(sorted(m for m in ('numpy', 'matplotlib', 'pydantic', 'open3d') "
                  "if m in sys.modules))")
    assert out == "[]"
    out = _python("import matplotlib; matplotlib.use('svg'); import toolkit, toolkit.stages, toolkit.evaluation; "
                  "toolkit.run_c2c; toolkit.run_dem; toolkit.run_planes; import toolkit.evaluation.figures; "
                  "print(matplotlib.get_backend())")
    assert out == "svg"


@pytest.mark.parametrize("name", toolkit.__all__)
def test_every_public_name_resolves(name):
    assert getattr(toolkit, name) is not None


def test_stage_names_resolve_from_the_stages_package():
    import toolkit.stages as st

    for name in st.__all__:
        assert getattr(st, name) is getattr(toolkit, name)
    with pytest.raises(AttributeError):
        toolkit.no_such_name  # noqa: B018


def test_sample_accessor(tmp_path, monkeypatch):
    from toolkit.data import ENV, SAMPLES, sample

    monkeypatch.setenv(ENV, str(tmp_path))
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "calib.yaml").write_text("x: 1\n")
    assert sample("calibration_config") == tmp_path / SAMPLES["calibration_config"]
    assert sample("calibration/calib.yaml") == tmp_path / "calibration" / "calib.yaml"
    with pytest.raises(InputError, match="ground_truth"):
        sample("ground_truth")
    monkeypatch.setenv(ENV, str(tmp_path / "nowhere"))
    with pytest.raises(InputError, match="simulate sample"):
        sample("dem")
