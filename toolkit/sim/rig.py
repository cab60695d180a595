"""The mirror rig forward model: Livox Mid-40 rays reflected by a spinning planar mirror.

This is an independent physical forward model (it never calls ``mirror.project``): for every
Livox firing the unit ray b (Risley pattern, ``toolkit.sim.livox``) is intersected with the
real mirror plane at the true mirror angle θ(t), ``[n d]_θ = [n d]_mirror · (M_cal·Rx(θ))⁻¹``
(paper eq. 7–9), at t_m = −d/(n·b) (eq. 6); the reflected ray r = b − 2(b·n)n leaves the
mirror hit point and is cast into the scene with Open3D. The Livox measures the whole optical
path, L = t_m + distance after reflection, and reports the raw point L·b (DESIGN.md §3).

Also modelled: speed ripple of the motor, encoder counts (15 200 per revolution, zero pulse,
homing, optional harmonic errors of the ring), mirror reflectance loss, sectors occluded by the rig's pillars, range noise, angular
noise, minimum range and a reflectivity-dependent maximum range (90 m at 10 %, 260 m at 80 %),
the controller clock with PPS, the Livox clock drift and its pre-lock (timestamp_type 0)
segment, and the encoder stream at 1 kHz.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable

import numpy as np

from toolkit.constants import COUNTS_PER_REV
from toolkit.geometry import mirror as mirror_model
from toolkit.sim import livox
from toolkit.sim.scenes import Scene

log = logging.getLogger(__name__)

#: truth calibration of the simulated rig (mirror frame plane + axis), near the nominal design
TRUE_MIRROR_PLANE = tuple(float(v) for v in mirror_model.nominal_mirror_plane(np.radians(-63.0), 52.3, 0.1486))
TRUE_AXIS = {"py": 0.0021, "pz": -0.0014, "fi": float(np.radians(0.35)), "ka": float(np.radians(-0.28))}


@dataclasses.dataclass
class ClockConfig:
    """Controller, Livox and host clocks (DESIGN.md §4)."""

    controller_start_s: float = 17.25  # controller time (s since boot) at the start of the capture
    pps_high_s: float = 0.050  # PPS pulse width
    livox_drift_ppm: float = 25.0  # Livox oscillator runs fast by this much
    livox_boot_s: float = 9.731  # Livox clock reading (s since power-up) at controller time 0
    pps_lock_s: float = 0.0  # capture time (s) before which the Livox has not seen PPS (type 0 stamps)
    encoder_rate_hz: float = 1000.0
    host_offset_s: float = 1_765_000_000.0  # host clock (Unix time) minus controller time
    host_drift_ppm: float = -8.0


@dataclasses.dataclass
class NetworkConfig:
    """UDP delivery from the lidar and the controller to the host."""

    livox_latency_s: float = 0.00035
    encoder_latency_s: float = 0.00020
    jitter_s: float = 0.00025  # mean of an exponential extra delay: packets overtake one another
    drop_prob: float = 2e-4
    duplicate_prob: float = 1e-4
    livox_src_port: int = 65000
    livox_dst_port: int = 56001
    encoder_src_port: int = 10000
    encoder_dst_port: int = 10001


@dataclasses.dataclass
class RigConfig:
    """A simulated rig: truth calibration, motor, encoder, Livox and its error model."""

    mirror_plane: tuple = TRUE_MIRROR_PLANE
    axis: dict = dataclasses.field(default_factory=lambda: dict(TRUE_AXIS))
    rpm: float = 100.0
    rpm_ripple: float = 0.004  # relative speed ripple amplitude
    ripple_per_rev: float = 3.0  # ripple cycles per revolution (cogging of the disc motor)
    theta0: float = 1.234  # true mirror angle at controller time 0 (rad from the zero pulse)
    counts_per_rev: int = COUNTS_PER_REV
    homed: bool = True  # False: counts run from the power-up position until the first zero pulse
    power_up_count: int = 4711  # where the count's origin was at power-up (when not homed)
    encoder_seq0: int = 3_000_000_000  # encoder packet sequence number at controller time 0
    mirror_reflectance: float = 0.92
    mirror_radius_m: float = 0.08
    occluded_sectors_deg: tuple = ((30.0, 7.0), (150.0, 7.0), (270.0, 7.0))  # (centre, width) of pillars
    risley: livox.RisleyParams = dataclasses.field(default_factory=livox.RisleyParams)
    range_sigma_m: float = 0.02
    angle_sigma_deg: float = 0.03
    min_range_m: float = 1.0
    max_range_10pct_m: float = 90.0  # maximum range at 10 % apparent reflectivity
    max_range_80pct_m: float = 260.0  # ... and at 80 % (Mid-40 datasheet); a power law between
    data_type: int = 0
    #: harmonic errors of the ring encoder (a_1, b_1, a_2, b_2, ... rad): the true angle is
    #: θ = r + Σ_k (a_k cos k·r + b_k sin k·r) of the reading r (issue 17); off by default
    encoder_harmonics: tuple = ()
    clock: ClockConfig = dataclasses.field(default_factory=ClockConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)

    def axis_pose(self) -> np.ndarray:
        """M_cal (4,4) of the truth calibration."""
        return mirror_model.axis_pose(**self.axis)

    def calibration_json(self) -> dict:
        """The truth calibration in the calibration-JSON format (DESIGN.md §4)."""
        out = {"model": "physical", "mirror_plane": [float(v) for v in self.mirror_plane],
               "axis": {k: float(v) for k, v in self.axis.items()}, "counts_per_rev": int(self.counts_per_rev)}
        if len(self.encoder_harmonics):
            out["encoder_harmonics"] = [float(v) for v in self.encoder_harmonics]
        return out

    def as_dict(self) -> dict:
        """Plain parameters for manifests (harmonics only when set, so older manifests stay)."""
        out = dataclasses.asdict(self)
        if not len(self.encoder_harmonics):
            del out["encoder_harmonics"]
        return out


def encoder_reading(rig: RigConfig, theta: np.ndarray) -> np.ndarray:
    """What the encoder reads at true mirror angles θ: the r solving θ = r + Σ_k (a_k cos k·r +
    b_k sin k·r) (fixed-point iteration; the harmonics are far below a radian, so it contracts
    to machine precision in a few steps). Without harmonics, θ itself."""
    theta = np.asarray(theta, dtype=np.float64)
    if not len(rig.encoder_harmonics):
        return theta
    r = theta.copy()
    for _ in range(6):
        r = theta - (mirror_model.encoder_angle(r, rig.encoder_harmonics) - r)
    return r


# ------------------------------------------------------------------------------------ motor / time
def mirror_angle(rig: RigConfig, t: np.ndarray) -> np.ndarray:
    """True (unwrapped) mirror angle θ(t) at controller times t: ω(t) = ω₀(1 + a·sin(k·ω₀t))."""
    w0 = 2.0 * np.pi * rig.rpm / 60.0
    k = rig.ripple_per_rev
    t = np.asarray(t, dtype=np.float64)
    ripple = 0.0 if rig.rpm_ripple == 0 or k == 0 else rig.rpm_ripple / k * (1.0 - np.cos(k * w0 * t))
    return rig.theta0 + w0 * t + ripple


def firing_times(rig: RigConfig, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """Controller times of the Livox firings in [t0, t1) and their Livox-clock readings (s).

    The Livox fires every 10 µs of its own clock, which runs (1 + drift) faster than the
    controller's; the window holds the whole packets whose first firing falls in [t0, t1), so
    consecutive windows partition the stream.
    """
    c = rig.clock
    rate = 1.0 + c.livox_drift_ppm * 1e-6
    packet_s = livox.POINT_PERIOD_S * livox.POINTS_PER_PACKET

    def first_packet(t: float) -> int:
        return int(np.ceil(round((c.livox_boot_s + t * rate) / packet_s, 9)))

    k0, k1 = first_packet(t0), first_packet(t1)
    tau = (k0 * livox.POINTS_PER_PACKET + np.arange((k1 - k0) * livox.POINTS_PER_PACKET, dtype=np.float64)) \
        * livox.POINT_PERIOD_S
    return (tau - c.livox_boot_s) / rate, tau


# ------------------------------------------------------------------------------------------- scan
@dataclasses.dataclass
class EncoderStream:
    """Mirror-controller encoder samples (one UDP packet each, DESIGN.md §4)."""

    seq: np.ndarray
    time_us: np.ndarray
    count: np.ndarray
    flags: np.ndarray
    theta: np.ndarray  # true angle at time_us (unwrapped)


@dataclasses.dataclass
class LivoxPacketStream:
    """Per-packet Livox header data (100 points each)."""

    timestamp_type: np.ndarray  # u8: 0 before PPS lock, 4 after
    timestamp_ns: np.ndarray  # u64 value written in the packet
    send_time: np.ndarray  # controller time the packet leaves the lidar (s)


@dataclasses.dataclass
class RigScan:
    """One row per Livox firing slot, plus the packet and encoder streams."""

    t: np.ndarray  # true controller time (s)
    hit: np.ndarray  # bool: a return was measured
    raw: np.ndarray  # (N,3) raw Livox point L·b with noise (0 where no return)
    intensity: np.ndarray  # u8 Livox reflectivity
    theta: np.ndarray  # true mirror angle, wrapped to [0, 2π)
    livox_truth: np.ndarray  # (N,3) true reflected point in the Livox frame (NaN where no return)
    world: np.ndarray  # (N,3) true world point (NaN where no return)
    range_true: np.ndarray  # true optical path length L (NaN where no return)
    packets: LivoxPacketStream
    encoder: EncoderStream
    stats: dict

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (N,3) arrays."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _rotate(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """R (3,3) applied to rows of p (N,3), without BLAS (small matrices, many rows)."""
    return p[:, 0:1] * R[:, 0] + p[:, 1:2] * R[:, 1] + p[:, 2:3] * R[:, 2]


def _perturb(b: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Rotate unit rays by small random angles of std `sigma` (rad) per axis."""
    if sigma <= 0:
        return b
    noise = rng.normal(0.0, sigma, b.shape)
    noise -= _dot(noise, b)[:, None] * b  # keep the perturbation perpendicular to the ray
    out = b + noise
    out /= np.sqrt(_dot(out, out))[:, None]
    return out


def _apply_pose(T: np.ndarray, p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World origins and directions of rays (p, r) under pose(s) T ((4,4) or (N,4,4))."""
    if T.shape == (4, 4):
        return _rotate(T[:3, :3], p) + T[:3, 3], _rotate(T[:3, :3], r)
    return (np.einsum("nij,nj->ni", T[:, :3, :3], p) + T[:, :3, 3],
            np.einsum("nij,nj->ni", T[:, :3, :3], r))


def mirror_plane_livox(rig: RigConfig, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True mirror plane (n (N,3), d (N,)) in the Livox frame at angles θ (eq. 7–9).

    [n d]_θ = [n d]_mirror·(M_cal·Rx(θ))⁻¹, i.e. n_θ = R_cal·Rx(θ)·n and d_θ = d − n_θ·t_cal.
    """
    plane = np.asarray(rig.mirror_plane, dtype=np.float64)
    M = rig.axis_pose()
    c, s = np.cos(theta), np.sin(theta)
    n_rot = np.column_stack([np.full_like(theta, plane[0]), c * plane[1] - s * plane[2], s * plane[1] + c * plane[2]])
    n = _rotate(M[:3, :3], n_rot)
    return n, plane[3] - n @ M[:3, 3]


def trace_rig(scene: Scene, rig: RigConfig, t: np.ndarray, b_nominal: np.ndarray, theta: np.ndarray,
              pose_fn: Callable[[np.ndarray], np.ndarray], rng: np.random.Generator) -> dict:
    """Physical forward model for firings at times t with nominal rays b and mirror angles θ."""
    n = len(t)
    b = _perturb(b_nominal, np.radians(rig.angle_sigma_deg), rng)
    nrm, d = mirror_plane_livox(rig, theta)
    nb = _dot(nrm, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        tm = -d / nb  # eq. 6
    on_mirror = np.isfinite(tm) & (tm > 0)
    p_int = tm[:, None] * b
    # the mirror is a disc centred where the rotation axis crosses it
    M = rig.axis_pose()
    axis_dir, axis_org = M[:3, 0], M[:3, 3]
    s = -(d + nrm @ axis_org) / (nrm @ axis_dir)
    off = p_int - axis_org - s[:, None] * axis_dir
    on_mirror &= _dot(off, off) <= rig.mirror_radius_m ** 2
    r = b - 2.0 * nb[:, None] * nrm  # reflected direction
    az = np.degrees(np.arctan2(r[:, 2], r[:, 1]))
    occluded = np.zeros(n, bool)
    for centre_deg, width in rig.occluded_sectors_deg:
        occluded |= np.abs((az - centre_deg + 180.0) % 360.0 - 180.0) < width / 2.0
    origin_w, dir_w = _apply_pose(np.asarray(pose_fn(t), dtype=np.float64), p_int, r)
    cast = on_mirror & ~occluded
    dist = np.full(n, np.inf)
    refl = np.zeros(n)
    cos_inc = np.zeros(n)
    if cast.any():
        dc, rc, nc, _ = scene.cast(origin_w[cast], dir_w[cast])
        dist[cast], refl[cast] = dc, rc
        cos_inc[cast] = np.abs(_dot(nc, dir_w[cast]))
    L = tm + dist
    apparent = refl * cos_inc * rig.mirror_reflectance ** 2  # the beam meets the mirror twice
    k = np.log(rig.max_range_80pct_m / rig.max_range_10pct_m) / np.log(8.0)
    max_range = rig.max_range_10pct_m * (apparent / 0.1) ** k
    hit = cast & np.isfinite(dist) & (L >= rig.min_range_m) & (L <= max_range)
    L_meas = L + rng.normal(0.0, rig.range_sigma_m, n)
    raw = b_nominal * np.where(hit, L_meas, 0.0)[:, None]
    dist_h = np.where(hit, dist, np.nan)[:, None]
    truth_l = p_int + r * dist_h
    world = origin_w + dir_w * dist_h
    intensity = np.where(hit, np.clip(np.rint(apparent * 150.0), 1, 255), 0).astype(np.uint8)
    return {"hit": hit, "raw": raw, "livox_truth": truth_l, "world": world, "intensity": intensity,
            "range_true": np.where(hit, L, np.nan),
            "n_off_mirror": int((~on_mirror).sum()), "n_occluded": int((on_mirror & occluded).sum()),
            "n_no_return": int((cast & ~hit).sum())}


def encoder_stream(rig: RigConfig, t0: float, t1: float, rng: np.random.Generator) -> EncoderStream:
    """Encoder packets at `encoder_rate_hz` in controller time [t0, t1) (DESIGN.md §4)."""
    c = rig.clock
    period_us = int(round(1e6 / c.encoder_rate_hz))
    k0 = int(np.ceil((c.controller_start_s + t0) * 1e6 / period_us))
    k1 = int(np.ceil((c.controller_start_s + t1) * 1e6 / period_us))
    time_us = np.arange(k0, k1, dtype=np.int64) * period_us
    t = time_us * 1e-6 - c.controller_start_s
    theta = mirror_angle(rig, t)
    pos = np.floor(encoder_reading(rig, theta) / (2 * np.pi) * rig.counts_per_rev).astype(np.int64)
    count = np.mod(pos, rig.counts_per_rev)
    rev = np.floor_divide(pos, rig.counts_per_rev)
    prev_theta = encoder_reading(rig, mirror_angle(rig, t - period_us * 1e-6))
    prev_rev = np.floor_divide(np.floor(prev_theta / (2 * np.pi) * rig.counts_per_rev)
                               .astype(np.int64), rig.counts_per_rev)
    zero = rev != prev_rev
    homed = np.ones(len(t), bool)
    if not rig.homed:  # before the first zero pulse the count runs from the power-up position
        first = np.flatnonzero(zero)
        end = first[0] if first.size else len(t)
        homed[:end] = False
        origin = int(rig.power_up_count)
        count[:end] = np.mod(pos[:end] - origin, rig.counts_per_rev)
    pps = np.mod(time_us, 1_000_000) < int(round(c.pps_high_s * 1e6))
    flags = (homed * 1 | zero * 2 | pps * 4).astype(np.uint8)
    seq = ((rig.encoder_seq0 + np.arange(k0, k1, dtype=np.int64)) % 2**32).astype(np.uint32)
    return EncoderStream(seq=seq, time_us=time_us.astype(np.uint64), count=count.astype(np.uint32),
                         flags=flags, theta=theta)


def livox_packet_stream(rig: RigConfig, t: np.ndarray, tau: np.ndarray, lock_time: float) -> LivoxPacketStream:
    """Packet headers for firings (controller times t, Livox-clock readings τ), 100 per packet.

    Before `lock_time` (controller s) the stamp is ns since Livox power-up (type 0); after it the
    Livox timer restarts at every PPS rising edge (whole controller second), type 4.
    """
    c = rig.clock
    rate = 1.0 + c.livox_drift_ppm * 1e-6
    first = slice(0, None, livox.POINTS_PER_PACKET)
    tp, taup = t[first], tau[first]
    ctrl = tp + c.controller_start_s
    edge = np.floor(ctrl)
    locked = tp >= lock_time
    since_edge = (ctrl - edge) * rate
    ns = np.where(locked, np.rint(since_edge * 1e9), np.rint(taup * 1e9)).astype(np.uint64)
    ts_type = np.where(locked, 4, 0).astype(np.uint8)
    send = t[livox.POINTS_PER_PACKET - 1::livox.POINTS_PER_PACKET] + 20e-6
    return LivoxPacketStream(timestamp_type=ts_type, timestamp_ns=ns, send_time=send)


def scan_rig(scene: Scene, rig: RigConfig, t0: float, t1: float,
             pose_fn: Callable[[np.ndarray], np.ndarray], seed: int = 0, chunk: int = 200_000,
             progress: Callable[[int, int], None] | None = None, encoder_margin_s: float = 0.005) -> RigScan:
    """Simulate the rig in controller time [t0, t1) (s from the capture start).

    `pose_fn(t)` gives the world-from-Livox pose(s) at controller times t ((N,4,4) or one (4,4)).
    `progress(done, total)` is called after each chunk of firings. The encoder stream runs
    `encoder_margin_s` beyond both ends (the controller streams all the time); to simulate a
    long run as consecutive windows, pass `encoder_margin_s=0` and a different `seed` per window:
    packets and encoder samples then partition exactly and their stamps/sequence numbers continue.
    """
    rng = np.random.default_rng(seed)
    t, tau = firing_times(rig, t0, t1)
    n = len(t)
    hit = np.zeros(n, bool)
    raw = np.zeros((n, 3))
    lt = np.full((n, 3), np.nan)
    world = np.full((n, 3), np.nan)
    inten = np.zeros(n, np.uint8)
    rtrue = np.full(n, np.nan)
    theta = mirror_angle(rig, t)
    stats = {"n_off_mirror": 0, "n_occluded": 0, "n_no_return": 0}
    for s in range(0, n, chunk):
        e = min(n, s + chunk)
        b = livox.risley_directions(tau[s:e], rig.risley)
        out = trace_rig(scene, rig, t[s:e], b, theta[s:e], pose_fn, rng)
        hit[s:e], raw[s:e], lt[s:e], world[s:e] = out["hit"], out["raw"], out["livox_truth"], out["world"]
        inten[s:e], rtrue[s:e] = out["intensity"], out["range_true"]
        for k in stats:
            stats[k] += out[k]
        if progress:
            progress(e, n)
    stats["n_firings"] = n
    stats["n_returns"] = int(hit.sum())
    enc = encoder_stream(rig, t0 - encoder_margin_s, t1 + encoder_margin_s, rng)
    packets = livox_packet_stream(rig, t, tau, rig.clock.pps_lock_s)
    log.info("rig scan %.2f-%.2f s: %d firings, %d returns", t0, t1, n, stats["n_returns"])
    return RigScan(t=t, hit=hit, raw=raw, intensity=inten, theta=np.mod(theta, 2 * np.pi), livox_truth=lt,
                   world=world, range_true=rtrue, packets=packets, encoder=enc, stats=stats)


def static_pose(T: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """A pose function for a rig standing still at world-from-Livox pose T."""
    T = np.asarray(T, dtype=np.float64)
    return lambda t: T
