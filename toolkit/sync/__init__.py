"""Synchronisation (paper §4, Fig. 7): PPS timestamp repair, encoder-angle association, capture health.

- ``toolkit.sync.timestamps``: the paper's helper register and the robust host-time estimator.
- ``toolkit.sync.angles``: ``EncoderTrack`` — unwrapped, smoothed encoder counts, interpolated.
- ``toolkit.sync.pipeline``: ``SyncConfig``, ``Synchronizer`` (streaming), ``sync_chunks``, flags.
- ``toolkit.sync.health``: the health summary and its terminal table.
- ``toolkit.sync.run``: ``sync_capture(capture, out, config)`` — file in, Parquet + health out.
"""

from toolkit.sync.pipeline import FLAG_NAMES, SyncConfig, Synchronizer, sync_chunks
from toolkit.sync.run import SyncResult, sync_capture

__all__ = ["FLAG_NAMES", "SyncConfig", "SyncResult", "Synchronizer", "sync_capture", "sync_chunks"]
