"""The same tiled evaluation on a Dask distributed cluster gives identical results (issue 20)."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.evaluation.c2c import c2c_distances
from toolkit.evaluation.tiles import c2c_distances_tiled
from toolkit.io.clouds import read_cloud, write_cloud

pytestmark = pytest.mark.slow  # starts a Dask cluster

distributed = pytest.importorskip("distributed", reason="the 'distributed' extra (dask[distributed]) is not installed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c:
        yield c


def _pair(seed=0):
    rng = np.random.default_rng(seed)
    ref = np.column_stack([rng.uniform(0, 40, (30_000, 2)), rng.normal(0, 0.01, 30_000)])
    cmp_ = np.column_stack([rng.uniform(0, 40, (6_000, 2)), rng.normal(0, 0.02, 6_000)])
    cmp_[:100, 2] += rng.uniform(2, 20, 100)
    return ref, cmp_


@pytest.mark.parametrize("max_distance", [None, 1.0])
def test_local_cluster_equals_local_and_in_memory(cluster, tmp_path, max_distance):
    ref, cmp_ = _pair()
    a = c2c_distances(cmp_, ref, max_distance=max_distance)
    local = c2c_distances_tiled(cmp_, ref, max_distance=max_distance, tile_m=6.0)
    remote = c2c_distances_tiled(cmp_, ref, max_distance=max_distance, tile_m=6.0, scheduler=cluster.scheduler_address)
    np.testing.assert_array_equal(remote.distances, a.distances)
    np.testing.assert_array_equal(local.distances, a.distances)
    assert remote.summary() == a.summary()
    # Files indexed on disk: the workers read the tiles themselves.
    write_cloud(tmp_path / "ref.laz", ref)
    write_cloud(tmp_path / "cmp.laz", cmp_)
    R, C = read_cloud(tmp_path / "ref.laz").xyz, read_cloud(tmp_path / "cmp.laz").xyz
    want = c2c_distances(C, R, max_distance=max_distance).distances
    got = c2c_distances_tiled(tmp_path / "cmp.laz", tmp_path / "ref.laz", max_distance=max_distance, tile_m=6.0,
                              index_dir=tmp_path / "idx", scheduler=cluster.scheduler_address)
    np.testing.assert_array_equal(got.distances, want)


def test_scheduler_from_the_environment(cluster, monkeypatch):
    from toolkit.parallel import map_tasks, scheduler_address

    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", cluster.scheduler_address)
    assert scheduler_address(None) == cluster.scheduler_address
    assert map_tasks(pow, [2, 3, 4], shared={"exp": 2}) == [4, 9, 16]


def test_unreachable_scheduler_is_an_input_error():
    from toolkit.errors import InputError
    from toolkit.parallel import map_tasks

    with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
        map_tasks(abs, [1, 2], scheduler="tcp://127.0.0.1:9")


def test_c2c_command_with_scheduler_equals_local(cluster, tmp_path):
    import json

    import pyarrow.parquet as pq
    from click.testing import CliRunner

    from cli.main import app

    ref, cmp_ = _pair(seed=2)
    write_cloud(tmp_path / "ref.laz", ref)
    write_cloud(tmp_path / "cmp.laz", cmp_)
    outs = {}
    for name, extra in (("local", []), ("cluster", ["--scheduler", cluster.scheduler_address, "--tile-m", "8"])):
        r = CliRunner().invoke(app, ["evaluate", "c2c", str(tmp_path / "cmp.laz"), str(tmp_path / "ref.laz"),
                                     "--max-distance-m", "1", *extra, "-o", str(tmp_path / name)])
        assert r.exit_code == 0, r.output
        outs[name] = (json.loads((tmp_path / name / "c2c.json").read_text()),
                      pq.read_table(tmp_path / name / "distances.parquet").column("distance").to_numpy())
    np.testing.assert_array_equal(outs["cluster"][1], outs["local"][1])
    assert outs["cluster"][0] == outs["local"][0]
