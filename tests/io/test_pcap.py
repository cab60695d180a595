"""pcap writer/reader: frames checked with dpkt (independent parser), pcapng read, port demux."""

import dpkt
import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.pcap import iter_streams, iter_udp_batches, write_pcap, write_pcap_arrays


def _records(n=300, seed=0):
    rng = np.random.default_rng(seed)
    recs = []
    for i in range(n):
        ln = int(rng.integers(0, 1400))
        port = (56001, 10001, 2368)[i % 3]
        recs.append((1.7e9 + i * 1e-3 + rng.uniform(0, 1e-4), 50000 + i % 3, port, rng.bytes(ln)))
    return recs


def test_writer_frames_parse_with_dpkt(tmp_path):
    recs = _records()
    p = tmp_path / "a.pcap"
    assert write_pcap(p, recs, batch=37) == len(recs)
    with open(p, "rb") as fh:
        got = list(dpkt.pcap.Reader(fh))
    assert len(got) == len(recs)
    for (ts, frame), (t, sp, dp, pay) in zip(got, recs, strict=True):
        eth = dpkt.ethernet.Ethernet(frame)
        ip = eth.data
        assert isinstance(ip, dpkt.ip.IP) and ip.p == 17
        assert dpkt.in_cksum(frame[14:34]) == 0  # header checksum valid
        assert (ip.data.sport, ip.data.dport, bytes(ip.data.data)) == (sp, dp, pay)
        assert abs(ts - t) <= 0.5e-6 + 1e-9


@pytest.mark.parametrize("chunk", [4096, 1 << 20])
def test_reader_round_trip_and_demux(tmp_path, chunk):
    recs = _records(seed=1)
    p = tmp_path / "b.pcap"
    write_pcap(p, recs, nanosecond=True)
    streams = {"livox": [], "encoder": [], "velo": []}
    for block in iter_streams(p, {"livox": 56001, "encoder": 10001, "velo": 2368}, chunk_bytes=chunk):
        for name, b in block.items():
            streams[name].extend((b.host_time[i], b.payload(i)) for i in range(len(b)))
    for name, port in [("livox", 56001), ("encoder", 10001), ("velo", 2368)]:
        want = [(t, pay) for t, _, dp, pay in recs if dp == port]
        got = streams[name]
        assert len(got) == len(want)
        assert all(a[1] == b[1] for a, b in zip(got, want, strict=True))
        np.testing.assert_allclose([a[0] for a in got], [b[0] for b in want], atol=1e-6)


def test_bulk_writer_sorts_by_arrival_and_rows(tmp_path):
    rng = np.random.default_rng(2)
    n = 1000
    t = rng.uniform(0, 10, n)
    mat = rng.integers(0, 256, (n, 24)).astype(np.uint8)
    p = tmp_path / "c.pcap"
    write_pcap_arrays(p, t, 10000, 10001, mat, batch=128)
    batches = list(iter_udp_batches(p))
    ht = np.concatenate([b.host_time for b in batches])
    rows = np.concatenate([b.rows(24)[1] for b in batches])
    order = np.argsort(t, kind="stable")
    np.testing.assert_allclose(ht, t[order], atol=1e-6)
    np.testing.assert_array_equal(rows, mat[order])
    assert np.all(np.diff(np.concatenate([b.file_offset for b in batches])) == 16 + 42 + 24)


def test_pcapng_and_vlan_read(tmp_path):
    p = tmp_path / "d.pcapng"
    with open(p, "wb") as fh:
        w = dpkt.pcapng.Writer(fh)
        for i in range(20):
            udp = dpkt.udp.UDP(sport=65000, dport=56001, data=bytes([i]) * (10 + i))
            udp.ulen = len(udp)
            ip = dpkt.ip.IP(src=b"\xc0\xa8\x01\x02", dst=b"\xc0\xa8\x01\x03", p=17, data=udp)
            ip.len = len(ip)
            if i % 2:
                eth = dpkt.ethernet.Ethernet(type=dpkt.ethernet.ETH_TYPE_8021Q, data=ip,
                                             vlan_tags=[dpkt.ethernet.VLANtag8021Q(id=5)])
            else:
                eth = dpkt.ethernet.Ethernet(data=ip)
            w.writepkt(bytes(eth), ts=100.0 + i * 0.01)
    got = [b for blk in iter_streams(p, {"livox": 56001}) for b in [blk["livox"]]]
    pays = [g.payload(i) for g in got for i in range(len(g))]
    assert pays == [bytes([i]) * (10 + i) for i in range(20)]
    np.testing.assert_allclose(np.concatenate([g.host_time for g in got]), 100 + np.arange(20) * 0.01, atol=1e-6)


def test_not_a_pcap(tmp_path):
    p = tmp_path / "x.pcap"
    p.write_bytes(b"hello world, this is not a capture")
    with pytest.raises(InputError, match="byte offset 0"):
        list(iter_udp_batches(p))
    with pytest.raises(InputError, match="no such"):
        list(iter_udp_batches(tmp_path / "missing.pcap"))


def test_truncated_tail_is_ignored(tmp_path):
    p = tmp_path / "t.pcap"
    write_pcap(p, _records(10))
    data = p.read_bytes()
    p.write_bytes(data[:-5])
    n = sum(len(b) for b in iter_udp_batches(p))
    assert n == 9


@pytest.mark.parametrize("chunk", [1 << 12, 1 << 16, 8 << 20])
def test_pcapng_skips_a_big_foreign_block_at_any_chunk_size(tmp_path, chunk):
    import struct

    from tests.helpers.synth import make_capture, pcap_to_pcapng

    make_capture(tmp_path / "k.pcap", seconds=0.3, seed=1)
    pcap_to_pcapng(tmp_path / "k.pcap", tmp_path / "k.pcapng", sections=2)
    data = (tmp_path / "k.pcapng").read_bytes()
    p = 0
    for _ in range(100):
        p += struct.unpack_from("<I", data, p + 4)[0]
    n = 12 + (3 << 20)
    (tmp_path / "big.pcapng").write_bytes(data[:p] + struct.pack("<II", 0x40000BAD, n) + bytes(3 << 20)
                                          + struct.pack("<I", n) + data[p:])

    def payloads(f, c):
        return [(b.host_time[i], b.payload(i)) for b in iter_udp_batches(f, chunk_bytes=c) for i in range(len(b))]

    assert payloads(tmp_path / "big.pcapng", chunk) == payloads(tmp_path / "k.pcapng", 1 << 20)
    classic = payloads(tmp_path / "k.pcap", 1 << 20)  # the same datagrams and times as the classic pcap
    ng = payloads(tmp_path / "k.pcapng", chunk)
    assert [x[1] for x in ng] == [x[1] for x in classic]
    np.testing.assert_allclose([x[0] for x in ng], [x[0] for x in classic], rtol=0, atol=1e-6)
