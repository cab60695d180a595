"""The capture registry: LVX + encoder log and bag + encoder log give the same points as the pcap."""

import numpy as np
import pytest

from tests.helpers.grading import grade
from tests.helpers.synth import make_capture
from toolkit.errors import InputError
from toolkit.io.capture import open_capture
from toolkit.io.lvx import write_lvx
from toolkit.io.pcap import iter_streams, write_pcap_arrays
from toolkit.io.rosbag import BagWriter
from toolkit.sync import SyncConfig, Synchronizer, sync_chunks


def _run(reader, **cfg):
    sync = Synchronizer(SyncConfig(**cfg))
    tabs = list(sync_chunks(reader.iter_chunks(), synchronizer=sync))
    return {k: np.concatenate([t[k] for t in tabs]) for k in tabs[0]}, sync.health()


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("src")
    truth = make_capture(d / "c.pcap", seconds=3.0, seed=21, drop=0.0, dup=0.0)
    livox_rows, livox_host, enc_rows, enc_host = [], [], [], []
    for b in iter_streams(d / "c.pcap"):
        m, r = b["livox"].rows(1318)
        livox_rows.append(r)
        livox_host.append(b["livox"].host_time[m])
        m, r = b["encoder"].rows(24)
        enc_rows.append(r)
        enc_host.append(b["encoder"].host_time[m])
    lv, lh = np.concatenate(livox_rows), np.concatenate(livox_host)
    ev, eh = np.concatenate(enc_rows), np.concatenate(enc_host)
    write_pcap_arrays(d / "enc.pcap", eh, 10000, 10001, ev)
    return d, truth, lv, lh


def test_lvx_with_encoder_log(capture):
    d, truth, lv, lh = capture
    write_lvx(d / "c.lvx", lv, lh)
    out, h = _run(open_capture(d / "c.lvx", encoder_log=d / "enc.pcap", lvx_start=float(lh[0])))
    g = grade(out, truth)
    assert g["whole_second_errors"] == 0 and g["time_rms_us"] < 10 and g["angle_rms_deg"] <= 0.01
    assert g["n_found"] == g["n_out"] == g["n_expected"]
    # the LVX frame time is only good to 50 ms: the robust estimator does not need more
    assert h["time_fit"]["residual_ms"]["max"] < 60


def test_lvx_needs_encoder_log(capture):
    d, _, lv, lh = capture
    write_lvx(d / "e.lvx", lv[:10], lh[:10])
    with pytest.raises(InputError, match="encoder log"):
        open_capture(d / "e.lvx")


@pytest.mark.slow
def test_bag_custom_msg_with_encoder_log(capture, tmp_path):
    d, truth, lv, lh = capture
    from toolkit.io.livox import decode_livox_packets

    dec = decode_livox_packets(lv)
    xyz = dec.points_xyz()
    stamps = dec.stamp_ns()
    # livox_ros_driver style: 100 ms messages, timebase = first packet stamp, offset_time per point
    msg = np.floor((lh - lh[0]) / 0.1).astype(int)
    bag = tmp_path / "c.bag"
    with BagWriter(bag) as w:
        for m in np.unique(msg):
            sel = np.flatnonzero(msg == m)
            sel = sel[np.argsort(lh[sel], kind="stable")]
            tb = int(stamps[sel[0]])
            t_pt = (stamps[sel][:, None] + np.arange(100) * 10_000).reshape(-1)
            off = (t_pt - tb) % (1 << 32)  # offsets after a PPS reset wrap, as the driver writes them
            w.write_livox_custom("/livox/lidar", [int(lh[sel[-1]] * 1e9)], [tb], [sel.size * 100], off,
                                 xyz[sel].reshape(-1, 3), dec.reflectivity()[sel].reshape(-1))
    out, h = _run(open_capture(bag, encoder_log=d / "enc.pcap"))
    g = grade(out, truth)
    assert g["whole_second_errors"] == 0
    assert g["n_found"] == g["n_out"] == g["n_expected"]
    # bags do not keep the packet grid: the Livox rate is not measured (nominal, flagged), 25 ppm → < 30 µs
    assert g["time_max_us"] < 30
    assert h["livox"]["points_nominal_rate"] == g["n_out"]
