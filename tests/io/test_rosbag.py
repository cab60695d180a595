"""ROS1/ROS2 bag writers and readers; CustomMsg bytes are checked with rosbags' own deserialiser."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolkit.errors import InputError
from toolkit.io.rosbag import (
    BagWriter,
    _reader,
    iter_livox_custom,
    iter_pointcloud2,
    list_topics,
    read_imu,
    read_odometry,
)


@pytest.fixture(params=["a.bag", "b_ros2"])
def bagpath(tmp_path, request):
    return tmp_path / request.param


def test_livox_custom_round_trip(bagpath):
    rng = np.random.default_rng(0)
    counts = np.array([5, 0, 17, 3])
    n = counts.sum()
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32).astype(np.float64)
    off = rng.integers(0, 100_000_000, n)
    refl = rng.integers(0, 256, n)
    tag = rng.integers(0, 4, n)
    line = rng.integers(0, 6, n)
    stamps = 1_700_000_000_000_000_000 + np.arange(4) * 100_000_000
    tb = stamps - 5000
    with BagWriter(bagpath) as w:
        w.write_livox_custom("/livox/lidar", stamps, tb, counts, off, xyz, refl, tag, line, lidar_id=3,
                             frame_id="livox_frame_long_name")
    chunks = list(iter_livox_custom(bagpath))
    assert [c.xyz.shape[0] for c in chunks] == counts.tolist()
    np.testing.assert_array_equal(np.concatenate([c.xyz for c in chunks]), xyz)
    np.testing.assert_array_equal(np.concatenate([c.t_ns - c.timebase_ns for c in chunks]), off)
    np.testing.assert_array_equal(np.concatenate([c.line for c in chunks]), line)
    assert [c.stamp_ns for c in chunks] == stamps.tolist()
    # independent: rosbags deserialises our hand-serialised bytes to the same content
    with _reader(bagpath) as r:
        msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()]
    assert msgs[2].point_num == 17 and msgs[2].lidar_id == 3 and msgs[2].timebase == tb[2]
    p = msgs[2].points[4]
    k = counts[0] + counts[1] + 4
    assert (p.offset_time, p.reflectivity, p.tag, p.line) == (off[k], refl[k], tag[k], line[k])
    assert np.float32(p.x) == np.float32(xyz[k, 0]) and msgs[0].header.frame_id == "livox_frame_long_name"


@pytest.mark.parametrize("relative", [True, False])
def test_pointcloud2_time(bagpath, relative):
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-5, 5, (100, 3))
    stamp = 1_650_000_000_250_000_000
    t = stamp * 1e-9 + np.linspace(0, 0.099, 100)
    with BagWriter(bagpath) as w:
        w.write_pointcloud2("/points", stamp, xyz, np.arange(100), t, relative=relative)
    (c,) = list(iter_pointcloud2(bagpath))
    np.testing.assert_allclose(c.t, t, atol=1e-6 if relative else 1e-9, rtol=0)
    np.testing.assert_allclose(c.xyz, xyz, atol=1e-5)
    np.testing.assert_array_equal(c.intensity, np.arange(100))


def test_odometry_and_imu(bagpath):
    rng = np.random.default_rng(2)
    m = 20
    R = Rotation.random(m, random_state=3)
    poses = np.tile(np.eye(4), (m, 1, 1))
    poses[:, :3, :3] = R.as_matrix()
    poses[:, :3, 3] = rng.normal(size=(m, 3))
    ns = 10**18 + np.arange(m) * 10**8
    tw = rng.normal(size=(m, 6))
    with BagWriter(bagpath) as w:
        w.write_odometry("/odom", ns, poses, tw)
        w.write_imu("/imu", ns, R.as_quat(), tw[:, 3:], tw[:, :3])
    assert list_topics(bagpath) == {"/odom": "nav_msgs/msg/Odometry", "/imu": "sensor_msgs/msg/Imu"}
    t, P, T = read_odometry(bagpath)
    np.testing.assert_allclose(t, ns * 1e-9)
    np.testing.assert_allclose(P, poses, atol=1e-12)
    np.testing.assert_allclose(T, tw)
    t2, q, w_, a = read_imu(bagpath, "/imu")
    np.testing.assert_allclose(np.abs(np.sum(q * R.as_quat(), axis=1)), 1, atol=1e-12)
    np.testing.assert_allclose(a, tw[:, :3])


def test_errors(tmp_path):
    with pytest.raises(InputError, match="no such bag"):
        list_topics(tmp_path / "none.bag")
    p = tmp_path / "x.bag"
    with BagWriter(p) as w:
        w.write_imu("/imu", [1], [[0, 0, 0, 1]], [[0, 0, 0]], [[0, 0, 9.8]])
    with pytest.raises(InputError, match="no Odometry topic"):
        read_odometry(p)
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"garbage" * 10)
    with pytest.raises(InputError, match="not a readable"):
        list_topics(bad)


def test_livox_custom_reads_the_busiest_of_several_topics(bagpath):
    """A relay republishing the lidar (or a second lidar): without a topic, one topic is read, not
    both mixed; the choice and the others are reported."""
    def write(w, topic, m, seed):
        rng = np.random.default_rng(seed)
        stamps = 1_700_000_000_000_000_000 + np.arange(m) * 100_000_000
        w.write_livox_custom(topic, stamps, stamps, np.full(m, 4), np.arange(4 * m) * 1000,
                             rng.uniform(1, 5, (4 * m, 3)), np.full(4 * m, 9))

    with BagWriter(bagpath) as w:
        write(w, "/livox/lidar", 3, 0)
        write(w, "/relay/livox/lidar", 2, 1)
    stats: dict = {}
    assert len(list(iter_livox_custom(bagpath, stats=stats))) == 3
    assert stats == {"livox_topic": "/livox/lidar", "livox_other_topics": {"/relay/livox/lidar": 2}}
    assert len(list(iter_livox_custom(bagpath, "/relay/livox/lidar"))) == 2
