"""Host-clock steps (toolkit.sync.hostclock): the running maxima, and steps found wherever the
capture's chunks happen to be cut."""

import numpy as np
import pytest

from tests.helpers.grading import grade
from tests.helpers.synth import make_capture
from toolkit.io.capture import open_capture
from toolkit.sync import SyncConfig, Synchronizer, sync_chunks
from toolkit.sync.hostclock import _window_max


@pytest.mark.parametrize("n", [1, 2, 49, 50, 51, 300])
@pytest.mark.parametrize("w", [1, 3, 50])
def test_window_max_is_the_brute_force_maximum(n, w):
    a = np.random.default_rng(n * w).normal(size=n)
    ahead = [a[i:i + w].max() for i in range(n)]
    behind = [a[max(0, i - w):i].max() if i else -np.inf for i in range(n)]
    np.testing.assert_array_equal(_window_max(a, w, ahead=True), ahead)
    np.testing.assert_array_equal(_window_max(a, w, ahead=False), behind)


@pytest.fixture(scope="module")
def stepped(tmp_path_factory):
    path = tmp_path_factory.mktemp("hc") / "s.pcap"
    truth = make_capture(path, seconds=3.0, seed=71, host_steps=((18.2, -1.0), (19.3, 2.5)))
    return path, truth


@pytest.mark.slow
@pytest.mark.parametrize("chunk_bytes", [20_000, 300_000, 8 << 20])
def test_two_steps_found_at_any_chunking(stepped, chunk_bytes):
    path, truth = stepped
    sync = Synchronizer(SyncConfig())
    tabs = list(sync_chunks(open_capture(path, chunk_bytes=chunk_bytes).iter_chunks(), synchronizer=sync))
    out = {k: np.concatenate([t[k] for t in tabs]) for k in tabs[0]}
    g = grade(out, truth)
    assert g["whole_second_errors"] == 0 and g["n_found"] == g["n_out"] == g["unique_found"]
    hc = sync.health()["host_clock"]
    assert hc["steps"] == 2
    np.testing.assert_allclose([s["step_s"] for s in hc["step_list"]], [-1.0, 2.5], atol=2e-3)


def test_chunks_are_not_held_without_bound_when_the_encoder_stops(stepped):
    from dataclasses import replace

    from toolkit.sync.hostclock import HostClockSteps

    path, _ = stepped
    chunks = list(open_capture(path, chunk_bytes=20_000).iter_chunks())
    steps = HostClockSteps()
    held = []
    for c in chunks[:3] + [replace(c, encoder=None) for c in chunks[3:]]:  # the encoder stream stops
        steps.feed(c)
        held.append(len(steps._pending))
    assert max(held) <= steps.max_held + 1


def test_a_wild_encoder_time_is_no_step(tmp_path):
    from tests.helpers.synth import rewrite_pcap, udp_port

    truth = make_capture(tmp_path / "w.pcap", seconds=2.0, seed=72)

    def edit(recs):
        enc = [k for k, (_, _, f) in enumerate(recs) if udp_port(f) == 10001]
        for j, val in ((300, 10**15), (900, 5), (1400, 17_000_000)):  # far future, boot, a second back
            recs[enc[j]][2][42 + 8:42 + 16] = val.to_bytes(8, "little")
        return recs

    rewrite_pcap(tmp_path / "w.pcap", tmp_path / "wild.pcap", edit)
    sync = Synchronizer(SyncConfig())
    tabs = list(sync_chunks(open_capture(tmp_path / "wild.pcap").iter_chunks(), synchronizer=sync))
    out = {k: np.concatenate([t[k] for t in tabs]) for k in tabs[0]}
    h = sync.health()
    assert h["host_clock"]["steps"] == 0 and h["encoder"]["wild_time"] == 3
    g = grade(out, truth)
    assert g["whole_second_errors"] == 0 and g["angle_p99_deg"] < 0.03 and g["n_found"] == g["n_out"]
