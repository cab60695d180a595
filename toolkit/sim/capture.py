"""Raw captures of the simulated rig: Livox + encoder UDP packets as a host would record them.

Packets leave the lidar and the mirror controller at their send times (controller clock);
each one reaches the host after a base latency plus an exponential jitter, so packets can
overtake one another; some are dropped and some duplicated. Host arrival times are in the
host's Unix clock (offset and drift against the controller). The encoding of the packets
themselves is `toolkit.io.livox` / `toolkit.io.encoder`; the file is `toolkit.io.pcap`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

import numpy as np

from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io import encoder as enc_io
from toolkit.io import livox as livox_io
from toolkit.io import pcap as pcap_io
from toolkit.io.csvlog import write_log
from toolkit.io.lvx import write_lvx
from toolkit.io.tables import write_table
from toolkit.sim import livox
from toolkit.sim.dataset import write_manifest
from toolkit.sim.rig import NetworkConfig, RigConfig, RigScan, scan_rig, static_pose
from toolkit.sim.scenes import TERRAIN_SIZE, build_scene, terrain_height

log = logging.getLogger(__name__)


@dataclasses.dataclass
class Delivery:
    """Which packets reached the host (indices, duplicates repeated) and when (host clock, s)."""

    index: np.ndarray
    host_time: np.ndarray
    dropped: np.ndarray  # bool per original packet
    n_duplicates: int


def deliver(send_time: np.ndarray, latency_s: float, net: NetworkConfig, rig: RigConfig,
            rng: np.random.Generator) -> Delivery:
    """Apply latency + exponential jitter, drops and duplicates; convert to host time."""
    n = len(send_time)
    dropped = rng.random(n) < net.drop_prob
    keep = np.flatnonzero(~dropped)
    dup = keep[rng.random(len(keep)) < net.duplicate_prob]
    idx = np.concatenate([keep, dup])
    arrive = send_time[idx] + latency_s + rng.exponential(net.jitter_s, len(idx)) if net.jitter_s > 0 else \
        send_time[idx] + latency_s
    c = rig.clock
    host = c.host_offset_s + (arrive + c.controller_start_s) * (1.0 + c.host_drift_ppm * 1e-6)
    return Delivery(index=idx, host_time=host, dropped=dropped, n_duplicates=int(len(dup)))


def livox_payloads(scan: RigScan, rig: RigConfig) -> np.ndarray:
    """(P, L) uint8 Livox SDK v1 packets of the scan (data type `rig.data_type`)."""
    npk = len(scan.packets.timestamp_ns)
    pts = scan.raw.reshape(npk, livox.POINTS_PER_PACKET, 3)
    refl = scan.intensity.reshape(npk, livox.POINTS_PER_PACKET)
    out = np.empty((npk, livox_io.PACKET_LENGTH[rig.data_type]), np.uint8)
    for ts_type in (0, 4):
        sel = scan.packets.timestamp_type == ts_type
        if sel.any():
            out[sel] = livox_io.encode_livox_packets(scan.packets.timestamp_ns[sel], pts[sel], refl[sel],
                                                     data_type=rig.data_type, timestamp_type=ts_type)
    return out


def encoder_payloads(scan: RigScan) -> np.ndarray:
    """(E, 24) uint8 encoder packets of the scan."""
    e = scan.encoder
    return enc_io.encode_encoder_packets(e.seq, e.time_us, e.count, e.flags)


@dataclasses.dataclass
class CaptureResult:
    """What was written and what the network did."""

    livox: Delivery
    encoder: Delivery
    n_records: int


class CapturePcapWriter:
    """Streams rig scans (consecutive windows of `scan_rig`) into one pcap in arrival order.

    Packets that arrive late can overtake the next window's first packets, so records are held
    back until no later window can deliver anything earlier (its packets are sent after this
    window's end and need at least the base latency).
    """

    def __init__(self, path: str | os.PathLike, rig: RigConfig):
        self.rig = rig
        self._writer = pcap_io.PcapWriter(path)
        self._pending: list[tuple[np.ndarray, np.ndarray, list[bytes]]] = []
        self.n_records = 0

    def __enter__(self) -> CapturePcapWriter:
        self._writer.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self._flush(np.inf)
        return bool(self._writer.__exit__(exc_type, exc, tb))

    def add(self, scan: RigScan, seed: int = 0) -> CaptureResult:
        """Deliver one window's Livox and encoder packets (network effects drawn with `seed`)."""
        rng = np.random.default_rng(seed + 7919)
        net, rig = self.rig.network, self.rig
        lp = livox_payloads(scan, rig)
        ep = encoder_payloads(scan)
        enc_send = scan.encoder.time_us.astype(np.float64) * 1e-6 - rig.clock.controller_start_s
        dl = deliver(scan.packets.send_time, net.livox_latency_s, net, rig, rng)
        de = deliver(enc_send, net.encoder_latency_s, net, rig, rng)
        host = np.concatenate([dl.host_time, de.host_time])
        is_livox = np.arange(len(host)) < len(dl.index)
        payloads = [lp[i].tobytes() for i in dl.index.tolist()] + [ep[i].tobytes() for i in de.index.tolist()]
        self._pending.append((host, is_livox, payloads))
        last_send = max([scan.packets.send_time.max(initial=-np.inf), enc_send.max(initial=-np.inf)])
        horizon = deliver(np.array([last_send]), min(net.livox_latency_s, net.encoder_latency_s),
                          dataclasses.replace(net, jitter_s=0.0, drop_prob=0.0, duplicate_prob=0.0), rig,
                          np.random.default_rng(0)).host_time[0]
        self._flush(horizon)
        return CaptureResult(livox=dl, encoder=de, n_records=len(host))

    def _flush(self, horizon: float) -> None:
        if not self._pending:
            return
        host = np.concatenate([h for h, _, _ in self._pending])
        lv = np.concatenate([m for _, m, _ in self._pending])
        pays = [p for _, _, ps in self._pending for p in ps]
        order = np.argsort(host, kind="stable")
        now = order[host[order] < horizon]
        later = order[host[order] >= horizon]
        net = self.rig.network
        if len(now):
            self._writer.write_batch(host[now], np.where(lv[now], net.livox_src_port, net.encoder_src_port),
                                     np.where(lv[now], net.livox_dst_port, net.encoder_dst_port),
                                     [pays[i] for i in now.tolist()])
            self.n_records += len(now)
        self._pending = [(host[later], lv[later], [pays[i] for i in later.tolist()])] if len(later) else []


def write_capture_pcap(path: str | os.PathLike, scan: RigScan, rig: RigConfig, seed: int = 0) -> CaptureResult:
    """Write the scan's Livox and encoder packets to one pcap in host arrival order."""
    with CapturePcapWriter(path, rig) as w:
        res = w.add(scan, seed)
    log.info("pcap %s: %d records (%d Livox dropped, %d encoder dropped)", path, w.n_records,
             int(res.livox.dropped.sum()), int(res.encoder.dropped.sum()))
    return CaptureResult(livox=res.livox, encoder=res.encoder, n_records=w.n_records)


def truth_columns(scan: RigScan, livox_dropped: np.ndarray | None = None, returns_only: bool = True,
                  controller_start_s: float | None = None) -> dict:
    """Truth table columns: each point's true time, raw point, true angle, Livox and world point.

    `t` is seconds from the capture start; `t_controller` (when `controller_start_s` is given)
    the same instant on the controller clock (time_us / 1e6, the time base of `sync`).
    `packet` and `slot` locate the point in the Livox stream (packet index in send order, point
    index within the packet); `dropped` marks points whose packet never reached the host.
    """
    n = len(scan)
    packet = np.arange(n) // livox.POINTS_PER_PACKET
    cols = {"t": scan.t}
    if controller_start_s is not None:
        cols["t_controller"] = scan.t + controller_start_s
    cols |= {
        "x": scan.raw[:, 0], "y": scan.raw[:, 1], "z": scan.raw[:, 2],
        "intensity": scan.intensity.astype(np.float64), "angle": scan.theta,
        "lx": scan.livox_truth[:, 0], "ly": scan.livox_truth[:, 1], "lz": scan.livox_truth[:, 2],
        "wx": scan.world[:, 0], "wy": scan.world[:, 1], "wz": scan.world[:, 2],
        "range_true": scan.range_true, "packet": packet.astype(np.int64),
        "slot": (np.arange(n) % livox.POINTS_PER_PACKET).astype(np.int16),
        "dropped": np.zeros(n, bool) if livox_dropped is None else np.repeat(livox_dropped, livox.POINTS_PER_PACKET),
    }
    if returns_only:
        cols = {k: v[scan.hit] for k, v in cols.items()}
    else:
        cols["hit"] = scan.hit
    return cols


def default_pose(scene) -> np.ndarray:
    """A standing pose (world-from-Livox, Livox pointing up) for a capture in `scene`."""
    if scene.stations:
        return pose_from_tait_bryan(scene.stations.get("s2", next(iter(scene.stations.values()))))
    if scene.path is not None:
        x, y = scene.path[0]
        return pose_from_tait_bryan([x, y, 0.9, 0.0, np.radians(-90.0), 0.0])
    c = TERRAIN_SIZE / 2
    z = float(terrain_height(np.array(c), np.array(c)))
    return pose_from_tait_bryan([c, c, z + 2.5, 0.0, np.radians(-90.0), 0.0])


def write_capture_lvx(path: str | os.PathLike, scan: RigScan, rig: RigConfig, seed: int = 0) -> int:
    """Write the scan's Livox packets (as delivered to the host) into an LVX v1.1 file."""
    rng = np.random.default_rng(seed + 7919)
    dl = deliver(scan.packets.send_time, rig.network.livox_latency_s, rig.network, rig, rng)
    order = np.argsort(dl.host_time, kind="stable")
    write_lvx(path, livox_payloads(scan, rig)[dl.index[order]], dl.host_time[order])
    return int(len(order))


def encoder_angle_at(scan: RigScan, t: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """The angle a host attaches to points at times t: encoder counts (unwrapped) linearly
    interpolated between the 1 kHz samples, in [0, 2π) — quantisation and all."""
    e = scan.encoder
    tc = e.time_us.astype(np.float64) * 1e-6
    steps = np.diff(e.count.astype(np.int64))
    steps = (steps + counts_per_rev // 2) % counts_per_rev - counts_per_rev // 2
    unwrapped = np.concatenate([[int(e.count[0])], int(e.count[0]) + np.cumsum(steps)])
    return np.mod(np.interp(t, tc, unwrapped) * (2 * np.pi / counts_per_rev), 2 * np.pi)


def reference_log_columns(scan: RigScan, rig: RigConfig) -> dict:
    """Reference CSV log columns of the returned points: raw point at the packet's 1 mm, the
    encoder angle a host attaches (counts interpolated between 1 kHz samples), time on the
    controller clock."""
    h = scan.hit
    t_ctrl = scan.t[h] + rig.clock.controller_start_s
    raw = np.rint(scan.raw[h] * 1000.0) / 1000.0
    return {"x": raw[:, 0], "y": raw[:, 1], "z": raw[:, 2],
            "angle": encoder_angle_at(scan, t_ctrl, rig.counts_per_rev),
            "intensity": scan.intensity[h].astype(np.float64), "t": t_ctrl}


def simulate_capture(out_dir: str | os.PathLike, scene_name: str = "parking", seconds: float = 2.0,
                     rpm: float = 100.0, seed: int = 0, rig: RigConfig | None = None,
                     pose: np.ndarray | None = None, lvx: bool = False, csv: bool = False,
                     progress=None) -> dict:
    """Write DIR/capture.pcap, DIR/truth.parquet (+ encoder_truth.parquet) and DIR/manifest.json;
    optionally DIR/capture.lvx (LVX v1.1) and DIR/capture.csv (reference log)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rig = rig or RigConfig()
    rig.rpm = float(rpm)
    scene = build_scene(scene_name, seed=seed)
    T = default_pose(scene) if pose is None else np.asarray(pose, dtype=np.float64)
    scan = scan_rig(scene, rig, 0.0, seconds, static_pose(T), seed=seed, progress=progress)
    res = write_capture_pcap(out / "capture.pcap", scan, rig, seed=seed)
    files = ["capture.pcap"]
    if lvx:
        write_capture_lvx(out / "capture.lvx", scan, rig, seed=seed)
        files.append("capture.lvx")
    if csv:
        write_log(out / "capture.csv", reference_log_columns(scan, rig))
        files.append("capture.csv")
    write_table(out / "truth.parquet", truth_columns(scan, res.livox.dropped,
                                                     controller_start_s=rig.clock.controller_start_s))
    e = scan.encoder
    write_table(out / "encoder_truth.parquet", {
        "t": e.time_us.astype(np.float64) * 1e-6, "angle": np.mod(e.theta, 2 * np.pi),
        "count": e.count.astype(np.int64), "flags": e.flags.astype(np.int64),
        "dropped": res.encoder.dropped})
    c = rig.clock
    params = {"scene": scene_name, "seconds": seconds, "rpm": rpm, "pose_world_from_livox": T,
              "calibration": rig.calibration_json(), "rig": rig.as_dict(),
              "notes": {"t": "controller seconds since the capture start; add clock.controller_start_s "
                             "for the controller clock (time_us/1e6) used by sync",
                        "truth.parquet": "one row per returned point, in firing order; t_controller = "
                                         "t + controller_start_s",
                        "x y z": "raw Livox point with noise (before mm rounding)",
                        "lx ly lz": "true point in the Livox frame", "wx wy wz": "true world point"}}
    stats = dict(scan.stats, n_packets=len(scan.packets.send_time), n_encoder=len(e.seq),
                 livox_dropped=int(res.livox.dropped.sum()), livox_duplicates=res.livox.n_duplicates,
                 encoder_dropped=int(res.encoder.dropped.sum()), encoder_duplicates=res.encoder.n_duplicates,
                 controller_start_s=c.controller_start_s, pcap_records=res.n_records)
    params["stats"] = stats
    write_manifest(out, "capture", params, seed, truth=["truth.parquet", "encoder_truth.parquet"], files=files)
    return stats
