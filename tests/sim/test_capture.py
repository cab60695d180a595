"""Raw capture streams: encoder and PPS to spec, Livox stamps, network effects, truth table."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit.constants import COUNTS_PER_REV
from toolkit.io import encoder as enc_io
from toolkit.io import livox as livox_io
from toolkit.io import pcap as pcap_io
from toolkit.io.tables import read_table
from toolkit.sim.capture import simulate_capture
from toolkit.sim.rig import RigConfig

pytestmark = pytest.mark.slow  # simulates captures through the CLI (~8 s)


def _read(path):
    livox, enc = [], []
    for batch in pcap_io.iter_streams(path):
        lv, en = batch["livox"], batch["encoder"]
        m, rows = lv.rows(1318)
        livox.append((lv.host_time[m], rows))
        m, rows = en.rows(24)
        enc.append((en.host_time[m], rows))
    lt = np.concatenate([a for a, _ in livox])
    lp = livox_io.decode_livox_packets(np.concatenate([b for _, b in livox]))
    et = np.concatenate([a for a, _ in enc])
    es = enc_io.decode_encoder_packets(np.concatenate([b for _, b in enc]), host_time=et)
    return lt, lp, es


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("cap")
    rig = RigConfig(rpm=90.0)
    rig.clock.pps_lock_s = 0.4
    rig.network.drop_prob = 0.01
    rig.network.duplicate_prob = 0.01
    stats = simulate_capture(out, "parking", seconds=1.5, rpm=90.0, seed=4, rig=rig)
    return out, rig, stats, _read(out / "capture.pcap")


def test_encoder_stream_to_spec(capture):
    out, rig, stats, (_, _, es) = capture
    # delivered once each, except drops/duplicates; rebuild the sent stream by seq
    seq = es.seq.astype(np.int64)
    order = np.argsort(seq, kind="stable")
    seq_u, first = np.unique(seq[order], return_index=True)
    t_us = es.time_us[order][first].astype(np.int64)
    count = es.count[order][first].astype(np.int64)
    flags = es.flags[order][first]
    assert stats["encoder_duplicates"] == len(seq) - len(seq_u)
    assert np.all(np.diff(t_us) % 1000 == 0)  # 1 kHz on whole ms
    assert np.all((np.diff(t_us) // 1000) == np.diff(seq_u))  # seq counts packets, gaps are drops
    assert len(seq_u) == stats["n_encoder"] - stats["encoder_dropped"]
    # count = floor of the true position in counts (0 at the zero pulse), mirror at 90 RPM
    t = t_us * 1e-6 - rig.clock.controller_start_s
    from toolkit.sim.rig import mirror_angle

    expect = np.floor(mirror_angle(rig, t) / (2 * np.pi) * COUNTS_PER_REV).astype(np.int64) % COUNTS_PER_REV
    np.testing.assert_array_equal(count, expect)
    assert np.all(count < COUNTS_PER_REV) and np.all(flags & 1)
    # zero-pulse flag exactly on the packets where the count wrapped (consecutive packets)
    consecutive = np.diff(seq_u) == 1
    wrapped = np.diff(count) < 0
    np.testing.assert_array_equal((flags[1:] & 2 > 0)[consecutive], wrapped[consecutive])
    # PPS line high for the first 50 ms of every controller second
    np.testing.assert_array_equal(flags & 4 > 0, (t_us % 1_000_000) < 50_000)


def test_livox_stamps_follow_pps_and_drift(capture):
    out, rig, stats, (lt, lp, _) = capture
    truth = read_table(out / "truth.parquet")
    assert len(lp) == stats["n_packets"] - stats["livox_dropped"] + stats["livox_duplicates"]
    ts_type = lp.timestamp_type
    stamp = lp.stamp_ns()
    assert set(np.unique(ts_type)) == {0, 4}
    # pre-lock (type 0) packets all arrive before the locked ones were sent
    assert lt[ts_type == 0].max() < lt[ts_type == 4].min() + 0.01
    # map each packet back to its firing time through the truth table's first points
    pkt = truth["packet"]
    first_t = {}
    for p, tt, s in zip(pkt, truth["t"], truth["slot"], strict=True):
        if s == 0 and p not in first_t:
            first_t[p] = tt
    # locked packets: stamp = time since the last whole controller second, in the Livox clock
    rate = 1 + rig.clock.livox_drift_ppm * 1e-6
    t_ctrl = np.array(sorted(first_t.values())) + rig.clock.controller_start_s
    expect = np.rint((t_ctrl - np.floor(t_ctrl)) * rate * 1e9)
    got = np.sort(stamp[ts_type == 4])
    sel = t_ctrl - rig.clock.controller_start_s >= 0.4
    assert np.isin(expect[sel], got).mean() > 0.95  # the rest are on dropped packets
    assert stamp[ts_type == 4].max() < 1e9 * rate


def test_network_jitter_reorders_and_arrival_is_sorted(capture):
    out, rig, stats, (lt, lp, es) = capture
    assert np.all(np.diff(np.sort(np.concatenate([lt, es.host_time]))) >= 0)
    assert np.all(np.diff(lt) >= 0) and np.all(np.diff(es.host_time) >= 0)  # file is in arrival order
    # ... but some encoder packets overtook earlier ones
    assert np.sum(np.diff(es.time_us.astype(np.int64)) < 0) > 0
    # host clock = offset + controller clock · (1 + drift); latency = base + exponential jitter
    c = rig.clock
    lat = (es.host_time - c.host_offset_s) / (1 + c.host_drift_ppm * 1e-6) - es.time_us * 1e-6
    assert lat.min() >= rig.network.encoder_latency_s - 1e-6
    assert np.median(lat) == pytest.approx(rig.network.encoder_latency_s + np.log(2) * rig.network.jitter_s, abs=3e-5)


def test_raw_points_in_packets_match_truth(capture):
    out, rig, stats, (_, lp, _) = capture
    truth = read_table(out / "truth.parquet")
    xyz = lp.points_xyz().reshape(-1, 3)
    nz = np.any(xyz != 0, axis=1)
    # every non-zero packet point is a truth point (rounded to mm), and none is invented
    kept = ~truth["dropped"]
    assert nz.sum() >= kept.sum()
    raw = np.column_stack([truth["x"], truth["y"], truth["z"]])[kept]
    mm = np.rint(raw * 1000).astype(np.int64)
    got = np.unique(np.rint(xyz[nz] * 1000).astype(np.int64), axis=0)
    assert len(np.unique(mm, axis=0)) == len(got)


def test_manifest_lists_truth_and_parameters(capture):
    out, rig, stats, _ = capture
    m = json.loads((out / "manifest.json").read_text())
    assert m["seed"] == 4 and m["parameters"]["rpm"] == 90.0
    assert "truth.parquet" in m["truth"] and "capture.pcap" in m["files"]
    assert m["parameters"]["calibration"]["mirror_plane"] == list(rig.mirror_plane)
    assert "numpy" in m["versions"]


def test_spherical_packets_lvx_and_csv(tmp_path):
    from toolkit.io.csvlog import read_log
    from toolkit.io.lvx import iter_lvx, read_lvx_header

    rig = RigConfig(data_type=1)
    simulate_capture(tmp_path, "npp", seconds=0.2, rpm=150.0, seed=8, rig=rig, lvx=True, csv=True)
    truth = read_table(tmp_path / "truth.parquet")
    rows = []
    for batch in pcap_io.iter_streams(tmp_path / "capture.pcap"):
        rows.append(batch["livox"].rows(918)[1])
    lp = livox_io.decode_livox_packets(np.concatenate(rows))
    assert lp.data_type == 1
    xyz = lp.points_xyz().reshape(-1, 3)
    xyz = xyz[np.linalg.norm(xyz, axis=1) > 0]
    raw = np.column_stack([truth["x"], truth["y"], truth["z"]])[~truth["dropped"]]
    # 1 mm depth and 0.01° angles: within 1 mm + r·1.3e-4 of the truth's raw points
    from scipy.spatial import cKDTree

    d, _ = cKDTree(raw).query(xyz)
    assert np.all(d < 0.001 + np.linalg.norm(xyz, axis=1) * 1.3e-4)
    assert tuple(read_lvx_header(tmp_path / "capture.lvx").version)[:2] == (1, 1)
    lvx_rows = np.concatenate([b.rows(918)[1] for b in iter_lvx(tmp_path / "capture.lvx")])
    assert len(lvx_rows) == len(lp)
    log = read_log(tmp_path / "capture.csv")
    assert len(log["x"]) == len(truth["x"])
    np.testing.assert_allclose(log["t"], truth["t_controller"], atol=1e-9)
    dth = (log["angle"] - truth["angle"] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dth).max() < 2.5 * 2 * np.pi / COUNTS_PER_REV


def test_homing_before_the_first_zero_pulse():
    from toolkit.sim.rig import encoder_stream

    rig = RigConfig(rpm=30.0, homed=False, theta0=0.5)
    e = encoder_stream(rig, 0.0, 3.0, np.random.default_rng(0))
    homed = (e.flags & 1) > 0
    first = np.argmax(homed)
    assert not homed[:first].any() and homed[first:].all()
    assert e.flags[first] & 2  # homed at the zero pulse
    # the mirror needed (2π − 0.5) / (π rad/s) to reach it
    t_first = e.time_us[first] * 1e-6 - rig.clock.controller_start_s
    assert t_first == pytest.approx((2 * np.pi - 0.5) / np.pi, abs=2e-3)
    assert e.count[first] < 10


def test_cli_rejects_bad_input(tmp_path):
    from click.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    for args in (["simulate", "capture", "--rpm", "500", "-o", str(tmp_path)],
                 ["simulate", "capture", "--seconds", "-1", "-o", str(tmp_path)],
                 ["simulate", "livox-pattern", "-o", str(tmp_path / "x.csv")],
                 ["simulate", "calibration", "--decimate", "0", "-o", str(tmp_path)],
                 ["simulate", "capture", "--scene", "npp", "--station", "s1", "-o", str(tmp_path)]):
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert "Error:" in res.output and len(res.output.strip().splitlines()) == 1


def test_windowed_capture_writer_keeps_arrival_order(tmp_path):
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan
    from toolkit.sim.capture import CapturePcapWriter
    from toolkit.sim.rig import scan_rig, static_pose
    from toolkit.sim.scenes import build_scene

    scene = build_scene("parking")
    rig = RigConfig()
    rig.network.jitter_s = 0.002  # large jitter: packets overtake across window boundaries
    T = pose_from_tait_bryan(scene.stations["s2"])
    n = 0
    with CapturePcapWriter(tmp_path / "w.pcap", rig) as w:
        for i, (a, b) in enumerate(((0.0, 0.05), (0.05, 0.1), (0.1, 0.15))):
            scan = scan_rig(scene, rig, a, b, static_pose(T), seed=i, encoder_margin_s=0.0)
            n += w.add(scan, seed=i).n_records
    lt, lp, es = _read(tmp_path / "w.pcap")
    assert len(lt) + len(es) == n == w.n_records
    assert np.all(np.diff(np.sort(np.concatenate([lt, es.host_time]))) >= 0)
    assert np.all(np.diff(lt) >= 0) and np.all(np.diff(es.host_time) >= 0)
    seq = np.unique(es.seq.astype(np.int64))
    assert len(seq) >= 148 and np.all(np.diff(seq) >= 1)
