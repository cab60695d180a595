"""Capture formats and packet validation through `mirrorlidar sync` (issue 18).

Each case writes its bad capture here (tests/helpers/synth.py: captures with known truth, and
independent pcap/pcapng byte writers), runs the CLI and asserts the exit code, the one-line
message or the graded result, the health counts, and that no output or temporary file is left.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import app
from tests.helpers import rigdata
from tests.helpers.grading import grade
from tests.helpers.synth import _classic_records, make_capture, pcap_to_pcapng, rewrite_pcap, udp_port
from toolkit.io.tables import read_table
from toolkit.sync import sync_capture
from toolkit.sync.flags import FLAG_REPEATED_STAMP

#: whole `mirrorlidar sync` runs on damaged captures: the whole module is left out of `make test-fast`
pytestmark = pytest.mark.slow

LIVOX_PORT, ENCODER_PORT = 56001, 10001


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def assert_one_line_error(r, *needles):
    assert r.exit_code == 2, (r.exit_code, r.output)
    err = r.stderr.strip()
    assert err.startswith("Error: ") and "\n" not in err and "Traceback" not in r.output, err
    for n in needles:
        assert n in err, (n, err)


def files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def sync_ok(cap: Path, out: Path, *args):
    r = run("sync", cap, "-o", out, *args)
    assert r.exit_code == 0, r.output
    assert not [n for n in files(out.parent) if ".part" in n]
    return read_table(out), json.loads(out.with_name(out.stem + ".health.json").read_text())


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A 2.5 s capture with known truth (no network duplicates, so counts are exact)."""
    d = tmp_path_factory.mktemp("base")
    truth = make_capture(d / "c.pcap", seconds=2.5, seed=41, drop=0.0, dup=0.0)
    return d / "c.pcap", truth


def _livox(recs):
    return [i for i, (_, _, f) in enumerate(recs) if udp_port(f) == LIVOX_PORT]


# ----------------------------------------------------------------------------- timestamp types
def test_packets_of_an_unsupported_timestamp_type_are_dropped_and_counted(base, tmp_path):
    cap, truth = base
    bad_idx = []
    first_point = {tuple(np.rint(p * 1000).astype(int)): j for j, p in enumerate(truth.xyz[:, 0]) if np.any(p)}

    def edit(recs):
        for k in _livox(recs)[100::50]:  # every 50th Livox packet says timestamp type 2
            j = first_point.get(struct.unpack_from("<3i", recs[k][2], 42 + 18))
            if j is not None:  # (a packet of the truth whose first point has a return)
                recs[k][2][42 + 8] = 2
                bad_idx.append(j)
        return recs

    rewrite_pcap(cap, tmp_path / "ts2.pcap", edit)
    tab, h = sync_ok(tmp_path / "ts2.pcap", tmp_path / "out.parquet")
    assert h["reader"]["livox_unsupported_timestamp_type"] == len(bad_idx) > 10
    assert any("unsupported timestamp type" in w for w in h["warnings"])
    mask = np.any(truth.xyz != 0, axis=2) & truth.delivered[:, None]
    mask[np.asarray(bad_idx)] = False
    g = grade(tab, truth, mask)
    assert g["whole_second_errors"] == 0 and g["n_found"] == g["n_out"] == g["n_expected"]


def test_a_capture_all_of_an_unsupported_timestamp_type_names_file_and_offset(base, tmp_path):
    cap, _ = base

    def edit(recs):
        for k in _livox(recs):
            recs[k][2][42 + 8] = 2
        return recs

    rewrite_pcap(cap, tmp_path / "all2.pcap", edit)
    r = run("sync", tmp_path / "all2.pcap", "-o", tmp_path / "out.parquet")
    assert_one_line_error(r, "all2.pcap", "byte offset", "timestamp_type 2")
    off = int(r.stderr.split("byte offset ")[1].split(":")[0])
    data = (tmp_path / "all2.pcap").read_bytes()
    assert data[off] == 2 and data[off - 8] == 5 and data[off + 1] == 0  # the first Livox packet's stamp type
    assert files(tmp_path) == ["all2.pcap"]


# ----------------------------------------------------------------------------- pcapng
def test_pcapng_interfaces_sections_and_byte_orders_read_like_the_pcap(base, tmp_path):
    cap, truth = base
    ng = tmp_path / "c.pcapng"
    pcap_to_pcapng(cap, ng, sections=3)  # encoder on a raw-IP interface, Livox with if_tsresol=9
    a, ha = sync_ok(cap, tmp_path / "a.parquet")
    b, hb = sync_ok(ng, tmp_path / "b.parquet")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert hb["reader"]["pcapng_sections"] == 3
    g = grade(b, truth)
    assert g["whole_second_errors"] == 0 and g["n_found"] == g["n_expected"]


def _blocks(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, type, length) of the blocks of a little-endian pcapng, parsed independently."""
    out, p = [], 0
    while p + 8 <= len(data):
        t, n = struct.unpack_from("<II", data, p)
        if t == 0x0A0D0D0A and data[p + 8:p + 12] != b"\x4d\x3c\x2b\x1a":
            break
        out.append((p, t, n))
        p += n
    return out


def test_pcapng_truncated_tail_and_a_big_foreign_block(base, tmp_path):
    cap, truth = base
    ng = tmp_path / "c.pcapng"
    pcap_to_pcapng(cap, ng, sections=1)
    data = ng.read_bytes()
    blocks = _blocks(data)
    mid = blocks[len(blocks) // 2][0]
    custom = struct.pack("<II", 0x00000BAD, 12 + (3 << 20)) + b"\x00" * (3 << 20) + struct.pack("<I", 12 + (3 << 20))
    last = blocks[-1]
    (tmp_path / "x.pcapng").write_bytes(data[:mid] + custom + data[mid:last[0] + last[2] // 2])
    tab, h = sync_ok(tmp_path / "x.pcapng", tmp_path / "out.parquet")
    assert h["reader"]["truncated_records"] == 1
    g = grade(tab, truth)
    assert g["whole_second_errors"] == 0 and g["n_found"] == g["n_out"] >= g["n_expected"] - 100


@pytest.mark.parametrize("length", [0x10000000, 0xFFFFFFF0, 14, 0x20000])
def test_pcapng_block_with_a_lying_length_is_a_clear_error(base, tmp_path, length):
    cap, _ = base
    ng = tmp_path / "c.pcapng"
    pcap_to_pcapng(cap, ng, sections=1)
    data = bytearray(ng.read_bytes())
    off = [b for b in _blocks(bytes(data)) if b[1] == 6][500][0]
    data[off + 4:off + 8] = struct.pack("<I", length)
    (tmp_path / "bad.pcapng").write_bytes(bytes(data))
    r = run("sync", tmp_path / "bad.pcapng", "-o", tmp_path / "out.parquet")
    assert_one_line_error(r, "bad.pcapng", f"byte offset {off}", "pcapng block")
    assert sorted(files(tmp_path)) == ["bad.pcapng", "c.pcapng"]


# ----------------------------------------------------------------------------- Livox validation, devices
@pytest.mark.parametrize("stamp", ["random", "plausible"])
def test_garbage_livox_packets_are_rejected_and_do_not_disturb_pps(base, tmp_path, stamp):
    cap, truth = base
    rng = np.random.default_rng(5)
    n_garbage = []

    def edit(recs):
        out = []
        for k, rec in enumerate(recs):
            out.append(rec)
            if udp_port(rec[2]) == LIVOX_PORT and k % 13 == 0:
                f = bytearray(rec[2])
                f[42:] = rng.integers(0, 256, len(f) - 42, dtype=np.uint8).tobytes()
                f[42], f[42 + 8], f[42 + 9] = 5, 4, 0  # version 5, PPS stamp, data type 0: only noise
                if stamp == "plausible":  # a fraction of a second, as a real stamp
                    f[52:60] = int(rng.integers(0, 10**9)).to_bytes(8, "little")
                out.append((rec[0], rec[1], f))
                n_garbage.append(k)
        return out

    rewrite_pcap(cap, tmp_path / "garbage.pcap", edit)
    for method in ("robust", "helper"):
        tab, h = sync_ok(tmp_path / "garbage.pcap", tmp_path / f"{method}.parquet", "--method", method)
        assert h["reader"]["livox_invalid_packets"] == len(n_garbage) > 100
        assert any(f"{len(n_garbage)} malformed Livox packets (implausible stamps or points)" in w
                   for w in h["warnings"]), h["warnings"]
        assert h["pps"]["missed_pps"] == 0 and h["methods"]["disagreeing_packets"] == 0
        g = grade(tab, truth)
        assert g["whole_second_errors"] == 0 and g["n_found"] == g["n_out"] == g["n_expected"]
        assert not np.any(tab["flags"] & 32)


def test_a_second_livox_on_the_port_is_left_out_and_listed(base, tmp_path):
    cap, truth = base
    truth2 = make_capture(tmp_path / "other.pcap", seconds=2.5, seed=42, drop=0.0, dup=0.0)
    other = [r for r in _classic_records(tmp_path / "other.pcap") if udp_port(r[2]) == LIVOX_PORT]

    def edit(recs):
        extra = []
        for sec, usec, f in other:
            f = bytearray(f)
            f[29] = 101  # source 192.168.1.101
            extra.append((sec, usec, f))
        return sorted(recs + extra, key=lambda r: (r[0], r[1]))

    rewrite_pcap(cap, tmp_path / "two.pcap", edit)
    tab, h = sync_ok(tmp_path / "two.pcap", tmp_path / "out.parquet")
    rd = h["reader"]
    assert rd["livox_device"] == "192.168.1.100:65000"
    assert rd["livox_devices"] == {"192.168.1.100:65000": int(truth.delivered.sum()), "192.168.1.101:65000": len(other)}
    assert rd["livox_other_device_packets"] == len(other)
    assert any("other Livox devices" in w for w in h["warnings"])
    g = grade(tab, truth)
    assert g["n_found"] == g["n_out"] == g["n_expected"] and g["whole_second_errors"] == 0
    # the other one, chosen by its address (--lidar; the reader option `lidar`)
    tab2, h2 = sync_ok(tmp_path / "two.pcap", tmp_path / "b.parquet", "--lidar", "192.168.1.101")
    g2 = grade(tab2, truth2)
    assert g2["n_found"] == g2["n_out"] == g2["n_expected"] and g2["whole_second_errors"] == 0
    assert h2["reader"]["livox_device"] == "192.168.1.101:65000"
    stage = json.loads((tmp_path / "b.stage.json").read_text())
    assert stage["command"][stage["command"].index("--lidar") + 1] == "192.168.1.101"
    r = run("sync", tmp_path / "two.pcap", "-o", tmp_path / "c.parquet", "--lidar", "192.168.1.100:65001")
    assert_one_line_error(r, "two.pcap", "no Livox device", "192.168.1.101:65000")
    from toolkit.errors import InputError

    with pytest.raises(InputError, match="no Livox device '10.0.0.9'.*192.168.1.100:65000"):
        sync_capture(tmp_path / "two.pcap", tmp_path / "c.parquet", lidar="10.0.0.9")
    assert not (tmp_path / "c.parquet").exists()


def test_packets_repeating_a_stamp_are_kept_flagged_and_counted(base, tmp_path):
    cap, truth = base
    stuck = []

    def edit(recs):
        lv = _livox(recs)
        first = recs[lv[600]][2][52:60]
        for j in range(600, 800):  # the Livox clock stuck for 200 packets
            recs[lv[j]][2][52:60] = first
            stuck.append(j)
        return recs

    rewrite_pcap(cap, tmp_path / "stuck.pcap", edit)
    tab, h = sync_ok(tmp_path / "stuck.pcap", tmp_path / "out.parquet")
    nonempty = np.any(truth.xyz != 0, axis=2)
    n_stuck_points = int(nonempty[np.asarray(stuck)].sum())
    assert h["livox"]["duplicates"] == 0  # distinct points are never taken for duplicates
    assert h["livox"]["repeated_stamps"] == len(stuck)
    assert int(np.count_nonzero(tab["flags"] & FLAG_REPEATED_STAMP)) == n_stuck_points
    g = grade(tab, truth)
    assert g["n_found"] == g["n_out"] == g["n_expected"] == h["livox"]["points_written"]
    assert h["livox"]["points_kept_fraction"] == 1.0
    # the points whose time is right are exactly the ones not flagged
    ok = (tab["flags"] & FLAG_REPEATED_STAMP) == 0
    assert grade({k: v[ok] for k, v in tab.items()}, truth)["whole_second_errors"] == 0


def test_network_duplicates_are_dropped_and_not_counted_as_losses(tmp_path):
    truth = make_capture(tmp_path / "d.pcap", seconds=2.5, seed=43, drop=0.0, dup=0.02)
    tab, h = sync_ok(tmp_path / "d.pcap", tmp_path / "out.parquet")
    assert h["livox"]["duplicates"] == truth.n_livox_dups > 20
    g = grade(tab, truth)
    assert g["n_found"] == g["n_out"] == g["unique_found"] == g["n_expected"] and g["whole_second_errors"] == 0
    assert h["livox"]["points_lost"] == 0 and h["livox"]["points_kept_fraction"] == 1.0


def test_the_kept_fraction_counts_the_packets_left_out(tmp_path):
    truth = make_capture(tmp_path / "p.pcap", seconds=2.5, seed=43, drop=0.0, dup=0.0, prelock_s=0.5)
    tab, h = sync_ok(tmp_path / "p.pcap", tmp_path / "out.parquet")
    g = grade(tab, truth, np.any(truth.xyz != 0, axis=2) & (truth.delivered & truth.locked)[:, None])
    assert g["n_found"] == g["n_out"] == g["n_expected"] and g["whole_second_errors"] == 0
    nonempty = np.any(truth.xyz != 0, axis=2)
    prelock_points = int(nonempty[~truth.locked & truth.delivered].sum())
    assert h["livox"]["points_lost"] == prelock_points > 10000
    assert h["livox"]["points_kept_fraction"] == pytest.approx(g["n_out"] / (g["n_out"] + prelock_points))


# ----------------------------------------------------------------------------- encoder
def test_encoder_counts_out_of_range_are_rejected_and_counted(base, tmp_path):
    cap, truth = base
    wild = []

    def edit(recs):
        for k, (_, _, f) in enumerate(recs):
            if udp_port(f) == ENCODER_PORT and k % 37 == 0:
                f[42 + 16:42 + 20] = b"\xff\xff\xff\xff"
                wild.append(k)
        return recs

    rewrite_pcap(cap, tmp_path / "wild.pcap", edit)
    tab, h = sync_ok(tmp_path / "wild.pcap", tmp_path / "out.parquet")
    assert h["encoder"]["out_of_range"] == len(wild) > 20
    g = grade(tab, truth)
    assert g["angle_p99_deg"] < 0.03 and g["no_angle"] < 0.001 * g["n_out"] and g["whole_second_errors"] == 0


def test_an_aliasing_mirror_speed_is_warned(tmp_path):
    make_capture(tmp_path / "fast.pcap", seconds=1.5, rpm=45000.0, seed=44)
    _, h = sync_ok(tmp_path / "fast.pcap", tmp_path / "out.parquet")
    assert any("implausible mirror speed" in w for w in h["warnings"]), h["warnings"]


# ----------------------------------------------------------------------------- LVX
@pytest.fixture()
def lvx(tmp_path):
    return rigdata.write_lvx_and_encoder(tmp_path)


def test_lvx_frame_duration_zero_is_an_error(lvx, tmp_path):
    path, enc = lvx
    data = bytearray(path.read_bytes())
    data[24:28] = struct.pack("<I", 0)
    path.write_bytes(bytes(data))
    before = files(tmp_path)
    r = run("sync", path, "--encoder", enc, "-o", tmp_path / "out.parquet")
    assert_one_line_error(r, path.name, "byte offset 24", "frame_duration 0")
    assert files(tmp_path) == before


def test_lvx_frame_chain_that_does_not_move_forward_is_an_error(lvx, tmp_path):
    from toolkit.io.lvx import read_lvx_header

    path, enc = lvx
    pos = read_lvx_header(path).data_offset
    data = bytearray(path.read_bytes())
    data[pos + 8:pos + 16] = struct.pack("<Q", pos + 1)  # next = pos + 1
    path.write_bytes(bytes(data))
    r = run("sync", path, "--encoder", enc, "-o", tmp_path / "out.parquet")
    assert_one_line_error(r, path.name, f"byte offset {pos}", "corrupt LVX frame header")
    assert not (tmp_path / "out.parquet").exists()


def test_lvx_frame_index_that_jumps_is_an_error(lvx, tmp_path):
    from toolkit.io.lvx import read_lvx_header

    path, enc = lvx
    data = bytearray(path.read_bytes())
    pos = read_lvx_header(path).data_offset
    second = struct.unpack_from("<Q", data, pos + 8)[0]
    data[second + 16:second + 24] = struct.pack("<Q", 40)  # frame 1 says it is frame 40 (2 s later)
    path.write_bytes(bytes(data))
    r = run("sync", path, "--encoder", enc, "-o", tmp_path / "out.parquet")
    assert_one_line_error(r, path.name, f"byte offset {second + 16}", "frame index 40")
    assert not (tmp_path / "out.parquet").exists()


# ----------------------------------------------------------------------------- options
@pytest.mark.parametrize("args", [("--livox-port", "0"), ("--livox-port", "70000"), ("--encoder-port", "-1")])
def test_port_out_of_range_is_an_error(base, tmp_path, args):
    cap, _ = base
    r = run("sync", cap, "-o", tmp_path / "out.parquet", *args)
    assert_one_line_error(r, "port")
    assert files(tmp_path) == []


def test_lvx_start_nan_is_an_error(lvx, tmp_path):
    path, enc = lvx
    before = files(tmp_path)
    r = run("sync", path, "--encoder", enc, "--lvx-start-s", "nan", "-o", tmp_path / "out.parquet")
    assert_one_line_error(r, "lvx")
    assert files(tmp_path) == before


def test_a_capture_with_no_synchronisable_point_is_an_error(base, tmp_path):
    cap, _ = base
    r = run("sync", cap, "-o", tmp_path / "out.parquet", "--livox-port", "56002")
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert_one_line_error(r, cap.name, "no points synchronised", "0 Livox packets")
    assert files(tmp_path) == []


# ----------------------------------------------------------------------------- bags
@pytest.fixture(scope="module")
def bag_parts(base, tmp_path_factory):
    from toolkit.io.livox import decode_livox_packets
    from toolkit.io.pcap import iter_streams, write_pcap_arrays

    cap, truth = base
    d = tmp_path_factory.mktemp("bag")
    lv, lh, ev, eh = [], [], [], []
    for b in iter_streams(cap):
        m, r = b["livox"].rows(1318)
        lv.append(r)
        lh.append(b["livox"].host_time[m])
        m, r = b["encoder"].rows(24)
        ev.append(r)
        eh.append(b["encoder"].host_time[m])
    write_pcap_arrays(d / "enc.pcap", np.concatenate(eh), 10000, 10001, np.concatenate(ev))
    lv, lh = np.concatenate(lv), np.concatenate(lh)
    return d, truth, decode_livox_packets(lv), lh


def _write_bag(path, dec, lh, topics):
    from toolkit.io.rosbag import BagWriter

    xyz, stamps, refl = dec.points_xyz(), dec.stamp_ns(), dec.reflectivity()
    msg = np.floor((lh - lh[0]) / 0.1).astype(int)
    with BagWriter(path) as w:
        for m in np.unique(msg):
            sel = np.flatnonzero(msg == m)
            tb = int(stamps[sel[0]])
            off = ((stamps[sel][:, None] + np.arange(100) * 10_000).reshape(-1) - tb) % (1 << 32)
            for topic in topics:  # a relay republishes every message on a second topic
                w.write_livox_custom(topic, [int(lh[sel[-1]] * 1e9)], [tb], [sel.size * 100], off,
                                     xyz[sel].reshape(-1, 3), refl[sel].reshape(-1))


def test_bag_with_the_same_custom_msg_on_two_topics(bag_parts, tmp_path):
    d, truth, dec, lh = bag_parts
    bag = tmp_path / "relay.bag"
    _write_bag(bag, dec, lh, ["/livox/lidar", "/relay/livox/lidar"])
    tab, h = sync_ok(bag, tmp_path / "out.parquet", "--encoder", d / "enc.pcap")
    g = grade(tab, truth)
    assert g["whole_second_errors"] == 0 and g["n_found"] == g["n_out"] == g["n_expected"]
    assert set(h["reader"]["livox_other_topics"]) | {h["reader"]["livox_topic"]} == {"/livox/lidar",
                                                                                     "/relay/livox/lidar"}


def test_the_same_messages_twice_do_not_crash_the_synchroniser(bag_parts):
    """A bag index that lists its chunks twice (a chunk-info loop) replays every message."""
    from toolkit.io.capture import open_capture
    from toolkit.sync import Synchronizer, sync_chunks

    d, truth, dec, lh = bag_parts
    bag = d / "once.bag"
    _write_bag(bag, dec, lh, ["/livox/lidar"])
    chunks = list(open_capture(bag, encoder_log=d / "enc.pcap").iter_chunks())
    sync = Synchronizer()
    tabs = [t for t in sync_chunks(chunks[:12] + chunks[:12] + chunks[12:], synchronizer=sync) if t is not None]
    out = {k: np.concatenate([t[k] for t in tabs]) for k in tabs[0]}
    g = grade(out, truth)
    assert g["n_found"] == g["n_out"] == g["unique_found"] and g["whole_second_errors"] == 0
    assert sync.health()["livox"]["duplicates"] > 0


def test_truncated_bag_is_a_clear_error(bag_parts, tmp_path):
    d, _, dec, lh = bag_parts
    bag = tmp_path / "cut.bag"
    _write_bag(bag, dec, lh, ["/livox/lidar"])
    data = bag.read_bytes()
    bag.write_bytes(data[: len(data) * 3 // 5])
    r = run("sync", bag, "--encoder", d / "enc.pcap", "-o", tmp_path / "out.parquet")
    assert_one_line_error(r, "cut.bag")
    assert files(tmp_path) == ["cut.bag"]


def test_lvx_of_two_devices_reads_one_chosen_by_serial_number(tmp_path):
    from toolkit.io.lvx import LvxDevice, LvxWriter

    lv, t_lv = rigdata.livox_packets(seed=1)
    other, _ = rigdata.livox_packets(seed=2)
    enc, t_enc = rigdata.encoder_packets()
    from toolkit.io.pcap import write_pcap_arrays

    write_pcap_arrays(tmp_path / "enc.pcap", t_enc + rigdata.HOST_OFFSET, 10000, 10001, enc)
    devices = [LvxDevice("3GGDJ1000000001", index=0), LvxDevice("3GGDJ1000000002", index=1)]
    frame = np.floor((t_lv - t_lv[0]) * 1000.0 / 50).astype(int)  # the writer's frame of each packet
    with LvxWriter(tmp_path / "two.lvx", devices=devices) as w:
        for f in np.unique(frame):
            sel = frame == f
            w.write_packets(lv[sel], t_lv[sel] - t_lv[0], device_index=0)
            w.write_packets(other[sel][::2], t_lv[sel][::2] - t_lv[0], device_index=1)
    start = str(t_lv[0] + rigdata.HOST_OFFSET)
    tab, h = sync_ok(tmp_path / "two.lvx", tmp_path / "out.parquet", "--encoder", tmp_path / "enc.pcap",
                     "--lvx-start-s", start)
    assert h["reader"]["livox_device"] == "3GGDJ1000000001"
    assert h["reader"]["livox_devices"]["3GGDJ1000000002"] == h["reader"]["livox_other_device_packets"] > 0
    res = sync_capture(tmp_path / "two.lvx", tmp_path / "b.parquet", encoder_log=tmp_path / "enc.pcap",
                       lvx_start=float(start), lidar="3GGDJ1000000002")
    assert res.health["reader"]["livox_device"] == "3GGDJ1000000002"
    assert res.health["livox"]["packets"] == h["reader"]["livox_other_device_packets"]
    assert res.health["livox"]["points_written"] < tab["t"].size
