"""ROS1 bags and ROS2 bags (rosbags): Livox CustomMsg, PointCloud2 with per-point time, Odometry, Imu.

A path ending in ``.bag`` is a ROS1 bag; anything else is a ROS2 bag directory (sqlite3).
Livox ``CustomMsg`` (livox_ros_driver for ROS1, livox_ros_driver2 for ROS2)::

    std_msgs/Header header, uint64 timebase (ns), uint32 point_num, uint8 lidar_id, uint8[3] rsvd,
    CustomPoint[] points: uint32 offset_time (ns after timebase), float32 x y z,
                          uint8 reflectivity, uint8 tag, uint8 line

Its point arrays are (de)serialised with NumPy views over the message bytes (ROS1 packed, 19 B per
point; CDR 20 B with alignment), not one Python object per point; the other types go through
rosbags.

Public API
----------
- ``BagWriter(path, ros=None)`` context manager (ROS version from the path; atomic):
  ``.write_livox_custom(topic, stamp_ns (M,), timebase_ns (M,), counts (M,), offset_ns (N,),
  xyz (N,3), reflectivity (N,), tag=None, line=None, lidar_id=0, frame_id="livox_frame")``;
  ``.write_pointcloud2(topic, stamp_ns, xyz (n,3), intensity (n,), t (n,) s, frame_id="lidar",
  time_field="t", relative=True)`` (one message; ``t`` relative to the stamp as float32 when
  ``relative`` else absolute float64); ``.write_odometry(topic, stamp_ns (M,), poses (M,4,4),
  twist (M,6)=None, frame_id="odom", child_frame_id="base_link")``; ``.write_imu(topic,
  stamp_ns (M,), orientation_xyzw (M,4), angular_velocity (M,3), linear_acceleration (M,3),
  frame_id="imu")``.
- ``list_topics(path) -> dict[topic, msgtype]``.
- ``iter_livox_custom(path, topic=None, stats=None) -> Iterator[LivoxCustomChunk]`` (one per
  message: ``stamp_ns``, ``timebase_ns``, per-point ``t_ns`` (timebase + offset), ``xyz``,
  ``reflectivity``, ``tag``, ``line``; without a topic, the busiest of several CustomMsg topics).
- ``iter_pointcloud2(path, topic=None) -> Iterator[CloudChunk]`` (``xyz``, ``intensity``, ``t``
  absolute seconds: the time field is found by name (t, time, timestamp, offset_time); integer
  fields are ns, float fields s; values below 1e6 s are relative to the header stamp).
- ``read_odometry(path, topic=None) -> (t_s (M,), poses (M,4,4), twist (M,6))``.
- ``read_imu(path, topic=None) -> (t_s, orientation_xyzw, angular_velocity, linear_acceleration)``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)

_CUSTOM_POINT = """uint32 offset_time
float32 x
float32 y
float32 z
uint8 reflectivity
uint8 tag
uint8 line
"""
_CUSTOM_MSG = """std_msgs/Header header
uint64 timebase
uint32 point_num
uint8 lidar_id
uint8[3] rsvd
{pkg}/CustomPoint[] points
"""
_PKG = {1: "livox_ros_driver", 2: "livox_ros_driver2"}
_P1 = np.dtype({"names": ["offset_time", "x", "y", "z", "reflectivity", "tag", "line"],
                "formats": ["<u4", "<f4", "<f4", "<f4", "u1", "u1", "u1"], "offsets": [0, 4, 8, 12, 16, 17, 18],
                "itemsize": 19})
_P2 = np.dtype({"names": _P1.names, "formats": [_P1.fields[n][0] for n in _P1.names],
                "offsets": [0, 4, 8, 12, 16, 17, 18], "itemsize": 20})
_PC2_TYPES = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}
_TIME_NAMES = ("t", "time", "timestamp", "offset_time")


def ros_version(path: str | os.PathLike) -> int:
    """1 for ``*.bag`` files, 2 otherwise."""
    return 1 if str(path).endswith(".bag") else 2


def typestore(ros: int):
    """A rosbags typestore (Noetic or Humble) with the Livox CustomMsg types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    pkg = _PKG[ros]
    types = {}
    types.update(get_types_from_msg(_CUSTOM_POINT, f"{pkg}/msg/CustomPoint"))
    types.update(get_types_from_msg(_CUSTOM_MSG.format(pkg=pkg), f"{pkg}/msg/CustomMsg"))
    store.register(types)
    return store


def _split_ns(ns: int) -> tuple[int, int]:
    return int(ns) // 1_000_000_000, int(ns) % 1_000_000_000


class BagWriter:
    """Write the project's message types into a ROS1 bag or ROS2 bag directory (atomic)."""

    def __init__(self, path: str | os.PathLike, ros: int | None = None):
        self.path = Path(path)
        self.ros = ros or ros_version(path)
        self.store = typestore(self.ros)
        self._conns: dict[str, object] = {}
        self._writer = None
        self._tmp: Path | None = None
        self._ctx = None

    def __enter__(self) -> BagWriter:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import Writer as Writer2

        if self.ros == 1:
            self._ctx = atomic_path(self.path)
            self._tmp = self._ctx.__enter__()  # not created yet: rosbags refuses an existing file
            self._writer = Writer1(self._tmp)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.parent / f".{self.path.name}.part{os.getpid()}"
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._writer = Writer2(self._tmp, version=8)
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            self._writer.close()
        except Exception:
            if exc_type is None:
                exc_type, exc, tb = Exception, None, None
            raise
        finally:
            if self.ros == 1:
                self._ctx.__exit__(exc_type, exc, tb)
            elif exc_type is None:
                if self.path.exists():
                    shutil.rmtree(self.path)
                os.replace(self._tmp, self.path)
            else:
                shutil.rmtree(self._tmp, ignore_errors=True)
        return False

    def _conn(self, topic: str, msgtype: str):
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.store)
        return self._conns[topic]

    def _serialize(self, msg, msgtype: str) -> bytes:
        if self.ros == 1:
            return bytes(self.store.serialize_ros1(msg, msgtype))
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def _header(self, stamp_ns: int, frame_id: str):
        T = self.store.types
        sec, nsec = _split_ns(stamp_ns)
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        if self.ros == 1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    # ------------------------------------------------------------------ Livox CustomMsg
    def _custom_bytes(self, stamp_ns: int, frame_id: str, timebase: int, lidar_id: int, pts: np.ndarray) -> bytes:
        sec, nsec = _split_ns(stamp_ns)
        fid = frame_id.encode()
        n = pts.shape[0]
        if self.ros == 1:
            head = struct.pack("<III", 0, sec, nsec) + struct.pack("<I", len(fid)) + fid
            head += struct.pack("<QIB3sI", timebase, n, lidar_id, b"\0\0\0", n)
            return head + pts.tobytes()
        body = struct.pack("<iI", sec, nsec) + struct.pack("<I", len(fid) + 1) + fid + b"\0"
        body += b"\0" * (-len(body) % 8)
        body += struct.pack("<QIB3s", timebase, n, lidar_id, b"\0\0\0")
        body += struct.pack("<I", n)  # already 4-aligned (8k + 16 + 4)
        return b"\0\x01\0\0" + body + pts.tobytes()[: max(0, n * 20 - 1)]

    def write_livox_custom(self, topic: str, stamp_ns, timebase_ns, counts, offset_ns, xyz, reflectivity,
                           tag=None, line=None, lidar_id: int = 0, frame_id: str = "livox_frame") -> None:
        """Write M CustomMsg messages; points are flat (N,) arrays split by `counts`."""
        msgtype = f"{_PKG[self.ros]}/msg/CustomMsg"
        conn = self._conn(topic, msgtype)
        counts = np.asarray(counts, np.int64)
        n = int(counts.sum())
        pts = np.zeros(n, dtype=_P1 if self.ros == 1 else _P2)
        pts["offset_time"] = np.asarray(offset_ns).astype(np.uint32)
        xyz = np.asarray(xyz, np.float64)
        pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        pts["reflectivity"] = np.asarray(reflectivity).astype(np.uint8)
        pts["tag"] = 0 if tag is None else np.asarray(tag).astype(np.uint8)
        pts["line"] = 0 if line is None else np.asarray(line).astype(np.uint8)
        bounds = np.concatenate([[0], np.cumsum(counts)])
        stamp_ns = np.asarray(stamp_ns, np.int64)
        timebase_ns = np.asarray(timebase_ns, np.int64)
        for m in range(counts.shape[0]):  # one message per iteration
            data = self._custom_bytes(int(stamp_ns[m]), frame_id, int(timebase_ns[m]), lidar_id,
                                      pts[bounds[m]:bounds[m + 1]])
            self._writer.write(conn, int(stamp_ns[m]), data)

    # ------------------------------------------------------------------ PointCloud2
    def write_pointcloud2(self, topic: str, stamp_ns: int, xyz, intensity, t, frame_id: str = "lidar",
                          time_field: str = "t", relative: bool = True) -> None:
        """Write one PointCloud2 (x y z intensity float32 + per-point time)."""
        T = self.store.types
        xyz = np.asarray(xyz, np.float64)
        n = xyz.shape[0]
        tdt = "<f4" if relative else "<f8"
        dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), (time_field, tdt)])
        rec = np.zeros(n, dt)
        rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        rec["intensity"] = np.asarray(intensity, np.float64)
        tt = np.asarray(t, np.float64)
        rec[time_field] = tt - stamp_ns * 1e-9 if relative else tt
        PF = T["sensor_msgs/msg/PointField"]
        fields = [PF(name=nm, offset=dt.fields[nm][1], datatype=7, count=1) for nm in ("x", "y", "z", "intensity")]
        fields.append(PF(name=time_field, offset=dt.fields[time_field][1], datatype=7 if relative else 8, count=1))
        msg = T["sensor_msgs/msg/PointCloud2"](
            header=self._header(stamp_ns, frame_id), height=1, width=n, fields=fields, is_bigendian=False,
            point_step=dt.itemsize, row_step=dt.itemsize * n, data=rec.view(np.uint8).reshape(-1), is_dense=True)
        msgtype = "sensor_msgs/msg/PointCloud2"
        self._writer.write(self._conn(topic, msgtype), int(stamp_ns), self._serialize(msg, msgtype))

    # ------------------------------------------------------------------ Odometry / Imu
    def write_odometry(self, topic: str, stamp_ns, poses, twist=None, frame_id: str = "odom",
                       child_frame_id: str = "base_link") -> None:
        """Write M nav_msgs/Odometry messages from 4×4 poses (and optional body twist v, w)."""
        from scipy.spatial.transform import Rotation

        T = self.store.types
        poses = np.asarray(poses, np.float64)
        q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()
        tw = np.zeros((poses.shape[0], 6)) if twist is None else np.asarray(twist, np.float64)
        msgtype = "nav_msgs/msg/Odometry"
        conn = self._conn(topic, msgtype)
        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        cov = np.zeros(36)
        for m, ns in enumerate(np.asarray(stamp_ns, np.int64)):
            pose = T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](*poses[m, :3, 3]),
                                                 orientation=Q(*q[m])), covariance=cov)
            twc = T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V3(*tw[m, :3]), angular=V3(*tw[m, 3:])), covariance=cov)
            msg = T[msgtype](header=self._header(int(ns), frame_id), child_frame_id=child_frame_id, pose=pose,
                             twist=twc)
            self._writer.write(conn, int(ns), self._serialize(msg, msgtype))

    def write_imu(self, topic: str, stamp_ns, orientation_xyzw, angular_velocity, linear_acceleration,
                  frame_id: str = "imu") -> None:
        """Write M sensor_msgs/Imu messages."""
        T = self.store.types
        q = np.asarray(orientation_xyzw, np.float64)
        w = np.asarray(angular_velocity, np.float64)
        a = np.asarray(linear_acceleration, np.float64)
        msgtype = "sensor_msgs/msg/Imu"
        conn = self._conn(topic, msgtype)
        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        cov = np.zeros(9)
        for m, ns in enumerate(np.asarray(stamp_ns, np.int64)):
            msg = T[msgtype](header=self._header(int(ns), frame_id), orientation=Q(*q[m]),
                             orientation_covariance=cov, angular_velocity=V3(*w[m]),
                             angular_velocity_covariance=cov, linear_acceleration=V3(*a[m]),
                             linear_acceleration_covariance=cov)
            self._writer.write(conn, int(ns), self._serialize(msg, msgtype))


# ---------------------------------------------------------------------------------------- reading
@contextlib.contextmanager
def _reader(path):
    """An open rosbags AnyReader; unreadable bags become InputError."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such bag")
    ros = ros_version(p)
    try:
        reader = AnyReader([p], default_typestore=typestore(ros))
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise InputError(f"{p}: byte offset 0: not a readable ROS{ros} bag ({exc})") from None
    try:
        yield reader
    finally:
        reader.close()


def list_topics(path: str | os.PathLike) -> dict[str, str]:
    """Topics of a bag and their message types."""
    with _reader(path) as r:
        return {c.topic: c.msgtype for c in r.connections}


def _connections(reader, path, suffixes: tuple[str, ...], topic: str | None, what: str):
    conns = [c for c in reader.connections if c.msgtype.endswith(suffixes) and (topic is None or c.topic == topic)]
    if not conns:
        have = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})) or "none"
        raise InputError(f"{path}: no {what} topic{'' if topic is None else ' ' + topic!r}; topics: {have}")
    return conns


@dataclass
class LivoxCustomChunk:
    """The points of one CustomMsg."""

    stamp_ns: int
    timebase_ns: int
    t_ns: np.ndarray  # int64 timebase + offset_time
    xyz: np.ndarray  # float64 (n, 3)
    reflectivity: np.ndarray
    tag: np.ndarray
    line: np.ndarray


def _parse_custom(raw: bytes, cdr: bool, where: str) -> tuple[int, int, np.ndarray]:
    """(stamp_ns, timebase, points) from the serialised bytes of a CustomMsg."""
    try:
        if not cdr:
            _, sec, nsec, flen = struct.unpack_from("<IIII", raw, 0)
            o = 16 + flen
            timebase, _, _, _, n = struct.unpack_from("<QIB3sI", raw, o)
            o += 20
            pts = np.frombuffer(raw, _P1, count=n, offset=o)
        else:
            sec, nsec, flen = struct.unpack_from("<iII", raw, 4)
            o = 4 + 12 + flen
            o += -(o - 4) % 8
            timebase, _, _, _ = struct.unpack_from("<QIB3s", raw, o)
            o += 16
            o += -(o - 4) % 4
            (n,) = struct.unpack_from("<I", raw, o)
            o += 4
            body = raw[o:o + n * 20] + b"\0"
            pts = np.frombuffer(body, _P2, count=n)
    except (struct.error, ValueError) as exc:
        raise InputError(f"{where}: malformed CustomMsg ({exc})") from None
    return sec * 1_000_000_000 + nsec, int(timebase), pts


def _custom_counts(reader) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in reader.connections:
        if c.msgtype.endswith("/CustomMsg"):
            out[c.topic] = out.get(c.topic, 0) + int(getattr(c, "msgcount", 0) or 0)
    return out


def custom_topics(path: str | os.PathLike) -> dict[str, int]:
    """Livox CustomMsg topics of a bag and their message counts."""
    with _reader(path) as r:
        return _custom_counts(r)


def _messages(reader, conns, path) -> Iterator:
    """reader.messages(), with the errors of a damaged bag (truncated chunks, broken indexes) as InputError."""
    k = 0
    try:
        for item in reader.messages(connections=conns):
            yield item
            k += 1
    except InputError:
        raise
    except Exception as exc:  # rosbags and its decompressors raise their own types for damaged data
        raise InputError(f"{path}: unreadable bag data after message {k} ({type(exc).__name__}: {exc})") from None


def iter_livox_custom(path: str | os.PathLike, topic: str | None = None, stats: dict | None = None
                      ) -> Iterator[LivoxCustomChunk]:
    """Livox CustomMsg messages of a bag, one chunk per message.

    Without a `topic`, of several CustomMsg topics (a relay, a second lidar) the busiest is read
    and the others left out, with a warning; `stats` (a dict) then receives ``livox_topic`` and
    ``livox_other_topics`` (their message counts).
    """
    with _reader(path) as r:
        if topic is None:
            topics = _custom_counts(r)
            if len(topics) > 1:
                topic = max(sorted(topics), key=lambda t: topics[t])
                if stats is not None:
                    stats["livox_topic"] = topic
                    stats["livox_other_topics"] = {t: n for t, n in topics.items() if t != topic}
                log.warning("%s: %d Livox CustomMsg topics; reading %s (choose with topic): others %s", path,
                            len(topics), topic, ", ".join(t for t in sorted(topics) if t != topic))
        conns = _connections(r, path, ("/CustomMsg",), topic, "livox CustomMsg")
        for k, (conn, _, raw) in enumerate(_messages(r, conns, path)):
            cdr = conn.msgtype.startswith("livox_ros_driver2") or not str(path).endswith(".bag")
            stamp, tb, pts = _parse_custom(bytes(raw), cdr, f"{path}: message {k} on {conn.topic}")
            xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float64)
            yield LivoxCustomChunk(stamp, tb, tb + pts["offset_time"].astype(np.int64), xyz,
                                   pts["reflectivity"].copy(), pts["tag"].copy(), pts["line"].copy())


@dataclass
class CloudChunk:
    """Points of one PointCloud2."""

    stamp_ns: int
    xyz: np.ndarray
    intensity: np.ndarray
    t: np.ndarray  # float64 absolute seconds


def _cloud_array(msg, where: str) -> np.ndarray:
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _PC2_TYPES:
            raise InputError(f"{where}: field {f.name!r} has unknown PointField datatype {f.datatype}")
        names.append(f.name)
        formats.append(_PC2_TYPES[f.datatype] if f.count <= 1 else (_PC2_TYPES[f.datatype], f.count))
        offsets.append(f.offset)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    if msg.is_bigendian:
        dt = dt.newbyteorder(">")
    data = np.asarray(msg.data, np.uint8)
    rows = data.reshape(msg.height, msg.row_step)[:, : msg.width * msg.point_step]
    return np.ascontiguousarray(rows).reshape(-1).view(dt)


def iter_pointcloud2(path: str | os.PathLike, topic: str | None = None) -> Iterator[CloudChunk]:
    """PointCloud2 messages with per-point absolute time (see module docstring)."""
    with _reader(path) as r:
        conns = _connections(r, path, ("/PointCloud2",), topic, "PointCloud2")
        for k, (conn, _, raw) in enumerate(r.messages(connections=conns)):
            msg = r.deserialize(raw, conn.msgtype)
            where = f"{path}: message {k} on {conn.topic}"
            arr = _cloud_array(msg, where)
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            tname = next((n for n in _TIME_NAMES if n in arr.dtype.names), None)
            if tname is None:
                raise InputError(f"{where}: no per-point time field (looked for {', '.join(_TIME_NAMES)})")
            tv = arr[tname]
            tt = tv.astype(np.float64) * (1e-9 if tv.dtype.kind in "iu" else 1.0)
            if tt.size and np.nanmax(np.abs(tt)) < 1e6:
                tt = tt + stamp * 1e-9
            inten = arr["intensity"].astype(np.float64) if "intensity" in arr.dtype.names else np.zeros(arr.size)
            xyz = np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float64)
            yield CloudChunk(stamp, xyz, inten, tt)


def _rows(reader, conns, fields, width: int) -> np.ndarray:
    """One float64 row of `width` numbers per message of `conns` (bag order), ``fields(msg)``.

    The rows go straight into one array sized by the connections' message counts, not into
    per-message Python tuples: those took ~500 B per message (~170 MiB for the IMU of a 1 h run
    at 100 Hz) where a row is 8 B per number (issue 16). A bag whose index counts fewer
    messages than it holds grows the array; the rows read are returned either way."""
    count = sum(int(getattr(c, "msgcount", 0) or 0) for c in conns)
    out = np.empty((max(count, 16), width))
    n = 0
    for conn, _, raw in reader.messages(connections=conns):
        if n == len(out):
            out = np.concatenate([out, np.empty_like(out)])
        out[n] = fields(reader.deserialize(raw, conn.msgtype))
        n += 1
    return out[:n]


def _stamp(m) -> float:
    """A message's header stamp in seconds."""
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def _odometry_fields(m) -> tuple[float, ...]:
    """The row of an Odometry message: t, position, orientation (x y z w), twist (linear, angular)."""
    p, o = m.pose.pose.position, m.pose.pose.orientation
    lv, av = m.twist.twist.linear, m.twist.twist.angular
    return (_stamp(m), p.x, p.y, p.z, o.x, o.y, o.z, o.w, lv.x, lv.y, lv.z, av.x, av.y, av.z)


def _imu_fields(m) -> tuple[float, ...]:
    """The row of an Imu message: t, orientation (x y z w), angular velocity, linear acceleration."""
    o, w, a = m.orientation, m.angular_velocity, m.linear_acceleration
    return (_stamp(m), o.x, o.y, o.z, o.w, w.x, w.y, w.z, a.x, a.y, a.z)


def read_odometry(path: str | os.PathLike, topic: str | None = None):
    """(t_s (M,), poses (M,4,4), twist (M,6)) from nav_msgs/Odometry, in bag order."""
    from toolkit.geometry.trajectory import pose_matrices

    with _reader(path) as r:
        a = _rows(r, _connections(r, path, ("/Odometry",), topic, "Odometry"), _odometry_fields, 14)
    return a[:, 0].copy(), pose_matrices(a[:, 1:4], a[:, 4:8]), a[:, 8:14].copy()


def read_imu(path: str | os.PathLike, topic: str | None = None):
    """(t_s, orientation_xyzw (M,4), angular_velocity (M,3), linear_acceleration (M,3))."""
    with _reader(path) as r:
        a = _rows(r, _connections(r, path, ("/Imu",), topic, "Imu"), _imu_fields, 11)
    return a[:, 0].copy(), a[:, 1:5].copy(), a[:, 5:8].copy(), a[:, 8:11].copy()
