"""Synchronisation (paper §4, Fig. 7): PPS timestamp repair, encoder-angle association, capture health.

- ``toolkit.sync.timestamps``: the paper's helper register and the robust host-time estimator.
- ``toolkit.sync.angles``: ``EncoderTrack`` — unwrapped, smoothed encoder counts, interpolated.
- ``toolkit.sync.pipeline``: ``SyncConfig``, ``Synchronizer`` (streaming), ``sync_chunks``, ``PointJob``.
- ``toolkit.sync._kernels``: the compiled per-point pass of ``PointJob`` (decode, time, angle, flags).
- ``toolkit.sync.flags``: the bits of the ``flags`` column.
- ``toolkit.sync.health``: the health summary and its terminal table.
- ``toolkit.sync.run``: ``sync_capture(capture, out, config)`` — file in, Parquet + health out.
"""

from toolkit.sync.flags import FLAG_NAMES
from toolkit.sync.pipeline import SyncConfig, Synchronizer, sync_chunks
from toolkit.sync.run import SyncResult, sync_capture

__all__ = ["FLAG_NAMES", "SyncConfig", "SyncResult", "Synchronizer", "sync_capture", "sync_chunks"]
