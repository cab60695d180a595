"""Shared CLI helpers."""

from __future__ import annotations

import platform
import sys

import pytest

from cli.common import reuse_freed_memory


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
                    reason="mallopt thresholds are a glibc feature")
def test_reuse_freed_memory_sets_the_glibc_thresholds():
    assert reuse_freed_memory() is True
