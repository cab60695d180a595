"""Issue 4 "Done when": sync a simulated 200 RPM capture (toolkit.sim) and grade it against its truth.

The capture has speed ripple, a 25 ppm Livox clock drift, exponential network jitter (packets
overtake), 0.3 % drops and 0.1 % duplicates. Output points are matched to truth points by their
raw coordinates (mm, as on the wire); the few coordinates that occur twice in the truth are left
out of the grading rather than guessed.
"""

import numpy as np
import pytest

from toolkit.io.tables import read_table
from toolkit.sim import capture as sim_capture
from toolkit.sim import rig as sim_rig
from toolkit.sync import SyncConfig, sync_capture


def _key(x, y, z):
    mm = [np.rint(np.asarray(v) * 1000).astype(np.int64) + 400_000 for v in (x, y, z)]
    return (mm[0] * 800_001 + mm[1]) * 800_001 + mm[2]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("simcap")
    rig = sim_rig.RigConfig()
    rig.network.drop_prob = 0.003
    rig.network.duplicate_prob = 0.001
    stats = sim_capture.simulate_capture(out, "parking", seconds=2.0, rpm=200.0, seed=11, rig=rig)
    return out, stats, rig


def _grade(points: dict, truth: dict, start: float) -> dict:
    d = ~truth["dropped"]
    tk = _key(truth["x"][d], truth["y"][d], truth["z"][d])
    tt, ta = truth["t"][d] + start, truth["angle"][d]
    uk, cnt = np.unique(tk, return_counts=True)
    ambiguous = uk[cnt > 1]
    o = np.argsort(tk)
    tk, tt, ta = tk[o], tt[o], ta[o]
    k = _key(points["x"], points["y"], points["z"])
    gradable = ~np.isin(k, ambiguous)
    i = np.clip(np.searchsorted(tk, k), 0, tk.size - 1)
    found = (tk[i] == k) & gradable
    dt = points["t"][found] - tt[i[found]]
    da = np.angle(np.exp(1j * (points["angle"][found] - ta[i[found]])))
    return {"expected": int(d.sum()), "out": int(k.size), "found": int(found.sum()),
            "not_found": int((~(tk[i] == k)).sum()), "ambiguous": int((~gradable).sum()),
            "unique": int(np.unique(i[found]).size), "whole_second_errors": int(np.sum(np.abs(dt) > 0.5)),
            "time_rms_us": float(np.sqrt(np.mean(dt**2)) * 1e6), "angle_nan": int(np.isnan(da).sum()),
            "angle_rms_deg": float(np.degrees(np.sqrt(np.nanmean(da**2)))),
            "angle_p99_deg": float(np.degrees(np.nanpercentile(np.abs(da), 99)))}


def test_done_when_on_simulated_200rpm_capture(simulated, tmp_path):
    out, stats, rig = simulated
    res = sync_capture(out / "capture.pcap", tmp_path / "points.parquet")
    pts = read_table(tmp_path / "points.parquet")
    g = _grade(pts, read_table(out / "truth.parquet"), rig.clock.controller_start_s)
    assert g["not_found"] == 0 and g["ambiguous"] < 0.001 * g["expected"]
    assert g["whole_second_errors"] == 0
    assert g["time_rms_us"] < 10
    assert g["angle_rms_deg"] <= 0.01 and g["angle_p99_deg"] <= 0.03
    assert g["unique"] == g["found"]  # no duplicate points
    assert g["out"] >= 0.995 * g["expected"]
    h = res.health
    assert h["livox"]["duplicates"] == stats["livox_duplicates"]
    assert h["livox"]["drops"] == stats["livox_dropped"]
    assert h["encoder"]["duplicates"] == stats["encoder_duplicates"]
    assert h["encoder"]["drops"] == stats["encoder_dropped"]
    assert abs(h["livox"]["clock_drift_ppm"]["median"] - rig.clock.livox_drift_ppm) < 0.05
    assert abs(h["rotation_rpm"]["mean"] - 200.0) < 1.0


def test_helper_register_method_on_simulated_capture(simulated, tmp_path):
    out, _, rig = simulated
    res = sync_capture(out / "capture.pcap", tmp_path / "helper.parquet", SyncConfig(method="helper"))
    g = _grade(read_table(tmp_path / "helper.parquet"), read_table(out / "truth.parquet"),
               rig.clock.controller_start_s)
    # the network only jitters by ~0.25 ms here, so the paper's method holds; both methods must agree
    assert res.health["methods"]["disagreeing_packets"] == 0
    assert g["whole_second_errors"] == 0 and g["time_rms_us"] < 10
