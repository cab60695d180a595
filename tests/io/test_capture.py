"""Packet sets of the capture readers: selections decode exactly like copied packets."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.io.capture import LidarPackets, PacketSelection, lidar_packets_from_rows
from toolkit.io.livox import encode_livox_packets


def _parts(data_type: int, seed: int = 0) -> list[LidarPackets]:
    rng = np.random.default_rng(seed)
    parts = []
    for p in (7, 1, 12):
        n = 100 if data_type in (0, 1) else 96
        xyz = rng.uniform(-40, 40, (p, n, 3))
        xyz[rng.random((p, n)) < 0.2] = 0.0  # empty returns
        rows = encode_livox_packets(np.arange(p) * 1_000_000, xyz, rng.integers(0, 256, (p, n)), data_type=data_type)
        parts.append(lidar_packets_from_rows(rows, np.arange(p, dtype=float)))
    return parts


@pytest.mark.parametrize("data_type", [0, 2, 1])
@pytest.mark.parametrize("drop_empty", [False, True])
def test_selection_decodes_like_the_copied_packets(data_type, drop_empty):
    parts = _parts(data_type)
    total = sum(len(p) for p in parts)
    rng = np.random.default_rng(1)
    for idx in (np.arange(total), rng.permutation(total)[:15], np.r_[8, 0, 1, 2, 19, 9, 10]):
        expected = LidarPackets.take(parts, idx).flat_columns(drop_empty)
        got = PacketSelection(parts, idx).flat_columns(drop_empty)
        for e, g in zip(expected, got, strict=True):
            assert e.dtype == g.dtype and np.array_equal(e, g)


def test_decoded_records_are_views_into_the_packet_rows():
    parts = _parts(0)
    rec = parts[0].points
    assert rec.base is not None and not rec.flags["C_CONTIGUOUS"]  # no copy of the point records
    picked = parts[0].select(np.array([3, 1]))
    assert np.array_equal(picked.points, rec[[3, 1]])


def test_lvx_reader_keeps_no_earlier_chunk(tmp_path):
    """Streaming: the LVX reader holds no reference to the packets of chunks already yielded."""
    import gc
    import weakref

    from tests.helpers.rigdata import write_lvx_and_encoder
    from toolkit.io.capture import open_capture

    lvx, enc = write_lvx_and_encoder(tmp_path)
    chunks = open_capture(lvx, encoder_log=enc, chunk_frames=5).iter_chunks()
    first = next(chunks)
    assert first.lidar is not None and len(first.lidar)
    ref = weakref.ref(first.lidar.points)
    del first
    for _ in range(3):  # mid-stream (an exhausted generator frees everything anyway)
        next(chunks)
    gc.collect()
    assert ref() is None
