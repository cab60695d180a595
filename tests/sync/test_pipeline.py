"""End-to-end sync on synthetic captures with known truth (drift, overtaking, drops, duplicates...)."""

import json

import numpy as np
import pytest

from tests.helpers.grading import grade
from tests.helpers.synth import make_capture
from toolkit.io.capture import open_capture
from toolkit.io.tables import read_table
from toolkit.sync import SyncConfig, Synchronizer, sync_capture, sync_chunks
from toolkit.sync.pipeline import FLAG_DISAGREE, FLAG_NO_ANGLE, FLAG_PRELOCK


def _run(path, **cfg):
    sync = Synchronizer(SyncConfig(**cfg))
    tabs = list(sync_chunks(open_capture(path, chunk_bytes=cfg.pop("chunk_bytes", 1 << 20)).iter_chunks(),
                            synchronizer=sync))
    out = {k: np.concatenate([t[k] for t in tabs]) for k in tabs[0]}
    return out, sync.health()


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    path = tmp_path_factory.mktemp("cap") / "c.pcap"
    truth = make_capture(path, seconds=4.0, rpm=200.0, drift_ppm=25.0, drop=0.003, dup=0.001, seed=3)
    return path, truth


def test_done_when_criteria_on_synthetic_capture(nominal):
    path, truth = nominal
    out, h = _run(path)
    g = grade(out, truth)
    assert g["whole_second_errors"] == 0
    assert g["time_rms_us"] < 10 and g["time_max_us"] < 10
    assert g["angle_rms_deg"] <= 0.01 and g["angle_p99_deg"] <= 0.03
    assert g["n_found"] == g["n_out"] == g["unique_found"]  # every row is a true point, none twice
    assert g["n_found"] >= 0.995 * g["n_expected"]
    assert np.all(np.diff(out["t"]) >= 0)
    assert np.all((out["angle"][np.isfinite(out["angle"])] >= 0) & (out["angle"][np.isfinite(out["angle"])] < 2 * np.pi))
    # health agrees with what the generator did
    assert h["livox"]["duplicates"] == truth.n_livox_dups
    assert h["livox"]["drops"] == int((~truth.delivered).sum())
    assert h["encoder"]["duplicates"] == truth.n_enc_dups
    assert h["livox"]["points_delivered"] == g["n_expected"]
    assert abs(h["livox"]["clock_drift_ppm"]["median"] - 25.0) < 0.01
    assert abs(h["rotation_rpm"]["mean"] - 200.0) < 0.5
    assert h["encoder"]["seq_anomalies"] == 0  # seq wrapped inside the capture
    assert h["pps"]["missed_pps"] == 0 and h["pps"]["encoder"]["gaps"] == 0


def test_streaming_is_chunk_size_invariant(nominal):
    path, _ = nominal
    a, _ = _run(path, chunk_bytes=1 << 22)
    b, _ = _run(path, chunk_bytes=50_000)
    for k in a:
        if k == "angle":  # unwrapping anchors differ by float rounding only
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-12)
        else:
            np.testing.assert_array_equal(a[k], b[k])


def test_without_drift_correction_time_error_is_visible(tmp_path):
    """Control: the same grading catches a 60 ppm rate error if the rate were ignored."""
    path = tmp_path / "d.pcap"
    truth = make_capture(path, seconds=3.0, drift_ppm=60.0, seed=4)
    out, h = _run(path)
    g = grade(out, truth)
    assert g["time_rms_us"] < 1.0
    naive = out["t"] - np.floor(out["t"])  # the fraction with the Livox rate left in
    t_naive = np.floor(out["t"]) + naive * (1 + 60e-6)
    dt = t_naive - out["t"]
    assert np.sqrt(np.mean(dt**2)) * 1e6 > 20


def test_overtaking_across_wraps_breaks_helper_not_robust(tmp_path):
    path = tmp_path / "o.pcap"
    # 10 % of packets delayed by 30 ms: some are overtaken across every PPS wrap
    truth = make_capture(path, seconds=4.0, burst_delay=(0.1, 0.03), seed=5)
    rob, hr = _run(path, method="robust")
    hel, hh = _run(path, method="helper")
    g_rob, g_hel = grade(rob, truth), grade(hel, truth)
    assert g_rob["whole_second_errors"] == 0 and g_rob["time_rms_us"] < 10
    assert g_hel["whole_second_errors"] > 0
    assert hr["methods"]["disagreeing_packets"] > 0
    assert hr["methods"]["disagreement_ranges_s"]
    flagged = (rob["flags"] & FLAG_DISAGREE) != 0
    assert flagged.sum() >= g_hel["whole_second_errors"]


def test_missed_pps(tmp_path):
    path = tmp_path / "m.pcap"
    truth = make_capture(path, seconds=4.0, missed_pps=(19,), seed=6)
    out, h = _run(path)
    g = grade(out, truth)
    assert g["whole_second_errors"] == 0 and g["time_rms_us"] < 10
    assert h["pps"]["missed_pps"] == 1


@pytest.mark.parametrize("mode", ["exclude", "fit"])
def test_prelock_segment(tmp_path, mode):
    path = tmp_path / "p.pcap"
    truth = make_capture(path, seconds=3.5, prelock_s=1.2, seed=7)
    out, h = _run(path, prelock=mode)
    pre = (out["flags"] & FLAG_PRELOCK) != 0
    npre = int(np.sum(~truth.locked & truth.delivered))
    assert h["livox"]["prelock_packets"] >= npre
    locked_mask = np.any(truth.xyz != 0, axis=2) & truth.delivered[:, None] & truth.locked[:, None]
    if mode == "exclude":
        assert not pre.any()
        g = grade(out, truth, locked_mask)
        assert g["n_out"] == g["n_found"] == g["n_expected"]
    else:
        assert pre.sum() > 0
        g = grade({k: v[pre] for k, v in out.items()}, truth,
                  np.any(truth.xyz != 0, axis=2) & truth.delivered[:, None] & ~truth.locked[:, None])
        assert g["n_found"] == g["n_expected"] and g["whole_second_errors"] == 0
        assert g["time_max_us"] < 10  # snapped onto the Livox grid through the lock
        assert np.all(np.diff(out["t"]) >= 0)


def test_encoder_gap_flags_points(tmp_path):
    from toolkit.io.pcap import iter_udp_batches, write_pcap_arrays

    path = tmp_path / "g.pcap"
    truth = make_capture(path, seconds=3.0, seed=8, drop=0, dup=0)
    # cut 30 ms of encoder packets out of the capture
    ht, sp, dp, pays = [], [], [], []
    for b in iter_udp_batches(path):
        for i in range(len(b)):
            pay = b.payload(i)
            if b.dst_port[i] == 10001:
                t_us = int.from_bytes(pay[8:16], "little")
                if 18_500_000 <= t_us < 18_530_000:
                    continue
            ht.append(b.host_time[i])
            sp.append(b.src_port[i])
            dp.append(b.dst_port[i])
            pays.append(pay)
    cut = tmp_path / "cut.pcap"
    write_pcap_arrays(cut, np.array(ht), np.array(sp), np.array(dp), pays, sort=False)
    out, h = _run(cut)
    no = (out["flags"] & FLAG_NO_ANGLE) != 0
    assert np.all(np.isnan(out["angle"][no])) and np.all(np.isfinite(out["angle"][~no]))
    inside = (out["t"] > 18.5005) & (out["t"] < 18.5295)
    assert np.all(no[inside]) and inside.sum() > 2000
    assert h["encoder"]["gaps"] >= 1 and h["encoder"]["longest_gap_ms"] >= 30
    g = grade({k: v[~no] for k, v in out.items()}, truth)
    assert g["angle_rms_deg"] <= 0.01


@pytest.mark.slow
def test_sync_capture_files_and_cli(nominal, tmp_path):
    from click.testing import CliRunner

    from cli.main import app

    path, truth = nominal
    out = tmp_path / "pts.parquet"
    res = sync_capture(path, out)
    tab = read_table(out)
    assert list(tab)[:6] == ["t", "x", "y", "z", "intensity", "angle"] and "flags" in tab
    h = json.loads(res.health_path.read_text())
    assert h["livox"]["points_written"] == tab["t"].size
    tim = read_table(res.timing_path)
    assert {"t_host", "controller_time_s", "pps", "livox_fraction_s", "helper_register_s"} <= set(tim)
    r = CliRunner().invoke(app, ["sync", str(path), "-o", str(tmp_path / "cli.parquet")])
    assert r.exit_code == 0, r.output
    assert "Capture health" in r.output
    np.testing.assert_array_equal(read_table(tmp_path / "cli.parquet")["t"], tab["t"])
    bad = tmp_path / "bad.pcap"
    bad.write_bytes(b"\0" * 40)
    r = CliRunner().invoke(app, ["sync", str(bad), "-o", str(tmp_path / "x.parquet")])
    assert r.exit_code == 2 and "byte offset 0" in r.output


def test_capture_without_encoder_stream_is_an_input_error(nominal, tmp_path):
    from toolkit.errors import InputError
    from toolkit.io.pcap import iter_streams, write_pcap_arrays

    path, _ = nominal
    rows, host = [], []
    for b in iter_streams(path):
        m, r = b["livox"].rows(1318)
        rows.append(r)
        host.append(b["livox"].host_time[m])
    only = tmp_path / "lidar_only.pcap"
    write_pcap_arrays(only, np.concatenate(host), 65000, 56001, np.concatenate(rows))
    with pytest.raises(InputError, match="encoder"):
        sync_capture(only, tmp_path / "x.parquet")
    assert not (tmp_path / "x.parquet").exists()
