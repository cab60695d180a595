"""Atomic outputs: renamed into place only on success, with ordinary permissions."""

import json
import os
import stat

import numpy as np
import pytest

from toolkit.io.atomic import atomic_path, write_json_atomic, write_text_atomic


def test_success_renames_with_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "a.txt", "hello")
    finally:
        os.umask(old)
    p = tmp_path / "a.txt"
    assert p.read_text() == "hello"
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    assert [q.name for q in tmp_path.iterdir()] == ["a.txt"]


def test_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "b.json"
    p.write_text("earlier")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            assert tmp.suffix == ".json" and tmp.parent == tmp_path
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert p.read_text() == "earlier"
    assert [q.name for q in tmp_path.iterdir()] == ["b.json"]


def test_json_takes_numpy_scalars_and_arrays(tmp_path):
    write_json_atomic(tmp_path / "a.json", {"b": np.float64(0.5) > 1.0, "i": np.int64(3), "f": np.float32(0.25),
                                           "a": np.arange(2)})
    assert json.loads((tmp_path / "a.json").read_text()) == {"b": False, "i": 3, "f": 0.25, "a": [0, 1]}
