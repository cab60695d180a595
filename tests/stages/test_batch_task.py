"""One input of a batch (`toolkit.stages.batch.batch_task`): a failure is recorded and the batch
goes on; Ctrl-C stops it, also when Python delivered it wrapped in another exception."""

from __future__ import annotations

from pathlib import Path

import pytest

from toolkit.errors import caused_by_interrupt
from toolkit.stages.batch import batch_task
from toolkit.stages.sync import SyncStageConfig


def _config(tmp_path: Path) -> SyncStageConfig:
    return SyncStageConfig(capture=tmp_path / "run1" / "capture.pcap", output=tmp_path / "out" / "run1" / "points.parquet")


def _wrapped_interrupt(_config):
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as exc:  # as Python does for one raised inside __set_name__
        raise RuntimeError("Error calling __set_name__ on 'cached_property' instance") from exc


def test_a_failure_is_recorded_with_the_batch_name(tmp_path):
    def broken(_config):
        raise RuntimeError("disk on fire")

    cfg = _config(tmp_path)
    rec = batch_task(cfg, "capture", cfg.capture, broken)
    assert rec["status"] == "failed" and rec["reason"] == "RuntimeError: disk on fire"
    assert rec["name"] == "run1" and rec["output"] is None


def test_a_wrapped_ctrl_c_stops_the_batch(tmp_path):
    cfg = _config(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        batch_task(cfg, "capture", cfg.capture, _wrapped_interrupt)


def test_caused_by_interrupt_follows_causes_and_contexts():
    with pytest.raises(RuntimeError) as info:
        _wrapped_interrupt(None)
    assert caused_by_interrupt(info.value)
    assert caused_by_interrupt(KeyboardInterrupt())
    try:
        try:
            raise ValueError("first")
        except ValueError:
            raise RuntimeError("second")  # noqa: B904 - the implicit context is what is tested
    except RuntimeError as exc:
        assert not caused_by_interrupt(exc)
    loop = RuntimeError("loop")
    loop.__context__ = RuntimeError("back")
    loop.__context__.__context__ = loop  # a cycle ends the walk
    assert not caused_by_interrupt(loop)
