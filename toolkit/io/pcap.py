"""pcap / pcapng capture files of UDP streams (Ethernet/IPv4/UDP; DESIGN.md §4).

Writing produces classic libpcap files (µs or ns resolution, linktype Ethernet), atomically.
Reading accepts classic pcap (either byte order, µs or ns) and pcapng (any number of sections and
interfaces, each with its own link type and timestamp resolution), with
Ethernet (optionally 802.1Q-tagged), Linux cooked (SLL/SLL2), BSD loopback and raw-IP link
layers. The classic reader frames records with a compiled, GIL-free loop (``_framing``);
link/IP/UDP headers are parsed with NumPy over whole blocks, so whole captures stream in
bounded memory.

Public API
----------
- ``PcapWriter(path, nanosecond=False)`` context manager; ``.write(host_time_s, src_port,
  dst_port, payload)`` and ``.write_batch(host_time_s, src_port, dst_port, payloads, src_ip=,
  dst_ip=)`` where ``payloads`` is a (R, L) uint8 matrix or a list of bytes (records are written
  in the order given).
- ``write_pcap(path, records, nanosecond=False)``: ``records`` iterable of
  ``(host_time_s, src_port, dst_port, payload_bytes)``.
- ``write_pcap_arrays(path, host_time_s, src_port, dst_port, payloads, sort=True)``: bulk
  variant; with ``sort`` records are written in stable order of host time (arrival order).
- ``iter_udp_batches(path, chunk_bytes=..., stats=None) -> Iterator[UdpBatch]``: every UDP datagram;
  ``stats`` (dict) receives records / skipped_non_udp / truncated_records / truncated_bytes. A record
  length beyond 256 KiB is a corrupt file: ``InputError`` naming its byte offset.
- ``iter_streams(path, ports={"livox": 56001, "encoder": 10001}, by="dst")`` ->
  ``Iterator[dict[str, UdpBatch]]``: the same batches demultiplexed by UDP port.
- ``UdpBatch``: ``host_time`` (s), ``src_port``, ``dst_port``, ``payload_length``,
  ``file_offset`` (byte offset of the record in the file), ``.rows(length) -> (n, length)``
  uint8 matrix of the payloads with that length, ``.payload(i) -> bytes``, ``.select(mask)``.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)

DEFAULT_PORTS = {"livox": 56001, "encoder": 10001}
LINKTYPE_NULL, LINKTYPE_ETHERNET, LINKTYPE_RAW, LINKTYPE_SLL, LINKTYPE_IPV4, LINKTYPE_SLL2 = 0, 1, 101, 113, 228, 276
_MAGIC_US, _MAGIC_NS = 0xA1B2C3D4, 0xA1B23C4D
_FRAME_HDR = 14 + 20 + 8  # Ethernet + IPv4 + UDP
_DEFAULT_CHUNK = 32 << 20


# ----------------------------------------------------------------------------------------- writing
def _ip_int(ip) -> int:
    return int(ipaddress.IPv4Address(ip)) if isinstance(ip, str) else int(ip)


def _frame_headers(n: int, lengths: np.ndarray, host_time: np.ndarray, src_port, dst_port, src_ip, dst_ip,
                   nanosecond: bool, ident0: int) -> np.ndarray:
    """(n, 58) uint8: pcap record header + Ethernet + IPv4 + UDP headers."""
    h = np.zeros((n, 16 + _FRAME_HDR), np.uint8)
    t = np.asarray(host_time, dtype=np.float64)
    sec = np.floor(t)
    scale = 1e9 if nanosecond else 1e6
    sub = np.rint((t - sec) * scale).astype(np.int64)
    sec = sec.astype(np.int64) + (sub >= scale)
    sub = np.where(sub >= scale, sub - int(scale), sub)
    frame_len = (lengths + _FRAME_HDR).astype(np.uint32)
    rec = np.empty((n, 4), "<u4")
    rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3] = sec, sub, frame_len, frame_len
    h[:, :16] = rec.view(np.uint8).reshape(n, 16)
    e = 16
    h[:, e:e + 6] = (0x02, 0x00, 0x00, 0x00, 0x00, 0x01)  # locally administered MACs
    h[:, e + 6:e + 12] = (0x02, 0x00, 0x00, 0x00, 0x00, 0x02)
    h[:, e + 12:e + 14] = (0x08, 0x00)
    ip = e + 14
    total = (lengths + 28).astype(np.uint16)
    ident = (np.arange(n, dtype=np.int64) + ident0) & 0xFFFF
    sip = np.broadcast_to(np.asarray([_ip_int(x) for x in np.atleast_1d(src_ip)], np.uint32), (n,))
    dip = np.broadcast_to(np.asarray([_ip_int(x) for x in np.atleast_1d(dst_ip)], np.uint32), (n,))
    h[:, ip] = 0x45
    h[:, ip + 2], h[:, ip + 3] = total >> 8, total & 0xFF
    h[:, ip + 4], h[:, ip + 5] = ident >> 8, ident & 0xFF
    h[:, ip + 6] = 0x40  # don't fragment
    h[:, ip + 8], h[:, ip + 9] = 64, 17
    for k in range(4):
        h[:, ip + 12 + k] = (sip >> (24 - 8 * k)) & 0xFF
        h[:, ip + 16 + k] = (dip >> (24 - 8 * k)) & 0xFF
    words = h[:, ip:ip + 20].astype(np.uint32).reshape(n, 10, 2)
    s = (words[:, :, 0] << 8 | words[:, :, 1]).sum(axis=1)
    s = (s & 0xFFFF) + (s >> 16)
    s = (s & 0xFFFF) + (s >> 16)
    ck = (~s) & 0xFFFF
    h[:, ip + 10], h[:, ip + 11] = ck >> 8, ck & 0xFF
    u = ip + 20
    sp = np.broadcast_to(np.asarray(src_port, np.uint32), (n,))
    dp = np.broadcast_to(np.asarray(dst_port, np.uint32), (n,))
    ul = (lengths + 8).astype(np.uint32)
    h[:, u], h[:, u + 1] = sp >> 8, sp & 0xFF
    h[:, u + 2], h[:, u + 3] = dp >> 8, dp & 0xFF
    h[:, u + 4], h[:, u + 5] = ul >> 8, ul & 0xFF
    return h


class PcapWriter:
    """Streaming classic-pcap writer (Ethernet/IPv4/UDP frames), atomic on close."""

    def __init__(self, path: str | os.PathLike, nanosecond: bool = False, snaplen: int = 65535):
        self.path = Path(path)
        self.nanosecond = nanosecond
        self.snaplen = snaplen
        self._ctx = None
        self._fh = None
        self._ident = 0
        self.records = 0

    def __enter__(self) -> PcapWriter:
        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        self._fh = open(tmp, "wb")
        magic = _MAGIC_NS if self.nanosecond else _MAGIC_US
        self._fh.write(struct.pack("<IHHiIII", magic, 2, 4, 0, 0, self.snaplen, LINKTYPE_ETHERNET))
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self._fh.close()
        return bool(self._ctx.__exit__(exc_type, exc, tb))

    def write(self, host_time_s: float, src_port: int, dst_port: int, payload: bytes, **ips) -> None:
        """Write one datagram."""
        self.write_batch(np.array([host_time_s]), src_port, dst_port, [bytes(payload)], **ips)

    def write_batch(self, host_time_s, src_port, dst_port, payloads, src_ip="192.168.1.100",
                    dst_ip="192.168.1.50") -> None:
        """Write R datagrams in the given order (vectorised frame construction)."""
        host_time_s = np.asarray(host_time_s, dtype=np.float64).reshape(-1)
        n = host_time_s.shape[0]
        if n == 0:
            return
        if isinstance(payloads, np.ndarray) and payloads.ndim == 2:
            mat = np.ascontiguousarray(payloads, dtype=np.uint8)
            lengths = np.full(n, mat.shape[1], np.int64)
            flat = mat.reshape(-1)
        else:
            lst = [bytes(p) for p in payloads]
            lengths = np.fromiter((len(p) for p in lst), np.int64, count=len(lst))
            flat = np.frombuffer(b"".join(lst), np.uint8)
        if lengths.shape[0] != n:
            raise ValueError("payloads and host_time_s differ in length")
        if np.any(lengths > 65507):
            raise ValueError("UDP payload longer than 65507 bytes")
        hdr = _frame_headers(n, lengths, host_time_s, src_port, dst_port, src_ip, dst_ip, self.nanosecond,
                             self._ident)
        self._ident += n
        hl = hdr.shape[1]
        rec_len = hl + lengths
        starts = np.concatenate([[0], np.cumsum(rec_len)[:-1]])
        out = np.empty(int(rec_len.sum()), np.uint8)
        out[starts[:, None] + np.arange(hl)] = hdr
        pay_starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        dest = np.repeat(starts + hl - pay_starts, lengths) + np.arange(flat.shape[0])
        out[dest] = flat
        self._fh.write(out.tobytes())
        self.records += n


def write_pcap(path: str | os.PathLike, records: Iterable[tuple[float, int, int, bytes]],
               nanosecond: bool = False, batch: int = 8192) -> int:
    """Write (host_time_s, src_port, dst_port, payload) records to a classic pcap; returns count."""
    with PcapWriter(path, nanosecond=nanosecond) as w:
        buf: list[tuple[float, int, int, bytes]] = []

        def flush():
            if buf:
                w.write_batch(np.array([r[0] for r in buf]), np.array([r[1] for r in buf]),
                              np.array([r[2] for r in buf]), [r[3] for r in buf])
                buf.clear()

        for r in records:
            buf.append(r)
            if len(buf) >= batch:
                flush()
        flush()
        return w.records


def write_pcap_arrays(path: str | os.PathLike, host_time_s, src_port, dst_port, payloads, sort: bool = True,
                      nanosecond: bool = False, batch: int = 65536) -> int:
    """Bulk write: arrays of R records (payloads (R, L) uint8 or list of bytes); returns count."""
    t = np.asarray(host_time_s, dtype=np.float64).reshape(-1)
    sp = np.broadcast_to(np.asarray(src_port), t.shape)
    dp = np.broadcast_to(np.asarray(dst_port), t.shape)
    order = np.argsort(t, kind="stable") if sort else np.arange(t.shape[0])
    is_mat = isinstance(payloads, np.ndarray) and payloads.ndim == 2
    with PcapWriter(path, nanosecond=nanosecond) as w:
        for a in range(0, t.shape[0], batch):
            idx = order[a:a + batch]
            pl = payloads[idx] if is_mat else [payloads[i] for i in idx]
            w.write_batch(t[idx], sp[idx], dp[idx], pl)
        return w.records


# ----------------------------------------------------------------------------------------- reading
@dataclass
class UdpBatch:
    """UDP datagrams of one block of a capture; payload bytes stay in the shared block buffer."""

    host_time: np.ndarray  # float64 s
    src_port: np.ndarray  # uint16
    dst_port: np.ndarray  # uint16
    payload_offset: np.ndarray  # int64 start in `buffer`
    payload_length: np.ndarray  # int64
    file_offset: np.ndarray  # int64 byte offset of the record in the file
    buffer: np.ndarray  # uint8
    src_ip: np.ndarray | None = None  # uint32 IPv4 source address (None: not an IP source, e.g. LVX)
    payload_file_offset: np.ndarray | None = None  # int64 byte offset of each payload in the file

    def __len__(self) -> int:
        return int(self.host_time.shape[0])

    def select(self, mask) -> UdpBatch:
        """Datagrams where `mask` is true (or at the given indices)."""
        return UdpBatch(self.host_time[mask], self.src_port[mask], self.dst_port[mask], self.payload_offset[mask],
                        self.payload_length[mask], self.file_offset[mask], self.buffer,
                        None if self.src_ip is None else self.src_ip[mask],
                        None if self.payload_file_offset is None else self.payload_file_offset[mask])

    def rows(self, length: int) -> tuple[np.ndarray, np.ndarray]:
        """(mask, (n, length) uint8 matrix) of the datagrams whose payload has `length` bytes."""
        mask = self.payload_length == length
        start = self.payload_offset[mask]
        if start.size == 0:
            return mask, np.zeros((0, length), np.uint8)
        # rows of a sliding-window view: one contiguous copy per row, no (n, length) index array
        view = np.lib.stride_tricks.sliding_window_view(self.buffer, length)
        return mask, view[start]

    def payload(self, i: int) -> bytes:
        """Payload of datagram `i` as bytes."""
        o = int(self.payload_offset[i])
        return self.buffer[o:o + int(self.payload_length[i])].tobytes()


def _be16(buf: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return (buf[pos].astype(np.int64) << 8) | buf[pos + 1]


def _parse_frames(buf: np.ndarray, rec_pos: np.ndarray, cap_len: np.ndarray, host_time: np.ndarray,
                  file_base: np.ndarray, linktype: int, path, header_bytes: int = 16) -> tuple[UdpBatch, int]:
    """Vectorised link/IPv4/UDP header parse of frames at `rec_pos` (frame start) in `buf`; the
    frame starts `header_bytes` after its record's file offset `file_base`."""
    n = rec_pos.shape[0]
    end = rec_pos + cap_len
    pad = np.concatenate([buf, np.zeros(64, np.uint8)])  # header reads past a truncated frame stay in range
    if linktype == LINKTYPE_ETHERNET:
        et = _be16(pad, rec_pos + 12)
        l3 = rec_pos + 14
        vlan = (et == 0x8100) | (et == 0x88A8)
        et = np.where(vlan, _be16(pad, rec_pos + 16), et)
        l3 = np.where(vlan, l3 + 4, l3)
        is_ip = et == 0x0800
    elif linktype == LINKTYPE_SLL:
        is_ip = _be16(pad, rec_pos + 14) == 0x0800
        l3 = rec_pos + 16
    elif linktype == LINKTYPE_SLL2:
        is_ip = _be16(pad, rec_pos) == 0x0800
        l3 = rec_pos + 20
    elif linktype == LINKTYPE_NULL:
        fam = pad[rec_pos].astype(np.int64) | (pad[rec_pos + 3].astype(np.int64))
        is_ip = fam == 2
        l3 = rec_pos + 4
    elif linktype in (LINKTYPE_RAW, LINKTYPE_IPV4):
        is_ip = np.ones(n, bool)
        l3 = rec_pos
    else:
        raise InputError(f"{path}: byte offset 20: unsupported pcap link type {linktype}")
    vihl = pad[l3]
    ihl = (vihl & 0x0F).astype(np.int64) * 4
    frag = _be16(pad, l3 + 6) & 0x3FFF
    ok = is_ip & ((vihl >> 4) == 4) & (pad[l3 + 9] == 17) & (frag == 0) & (ihl >= 20)
    udp = l3 + ihl
    ok &= udp + 8 <= end
    ulen = _be16(pad, udp + 4) - 8
    plen = np.minimum(ulen, end - udp - 8)
    truncated = ok & (plen < ulen)
    ok &= plen >= 0
    if np.any(truncated):
        log.warning("%s: %d UDP datagrams truncated by the capture snaplen", path, int(truncated.sum()))
    skipped = int(n - ok.sum())
    batch = UdpBatch(host_time[ok], _be16(pad, udp[ok]).astype(np.uint16), _be16(pad, udp[ok] + 2).astype(np.uint16),
                     (udp[ok] + 8).astype(np.int64), plen[ok].astype(np.int64), file_base[ok].astype(np.int64), buf,
                     ((_be16(pad, l3[ok] + 12) << 16) | _be16(pad, l3[ok] + 14)).astype(np.uint32),
                     (file_base[ok] + header_bytes + (udp[ok] + 8 - rec_pos[ok])).astype(np.int64))
    return batch, skipped


def _classic_header(path, head: bytes):
    if len(head) < 24:
        raise InputError(f"{path}: byte offset 0: file too short for a pcap header")
    for endian in "<>":
        (magic,) = struct.unpack(endian + "I", head[:4])
        if magic in (_MAGIC_US, _MAGIC_NS):
            linktype = struct.unpack(endian + "I", head[20:24])[0] & 0x0FFFFFFF
            return endian, (1e-9 if magic == _MAGIC_NS else 1e-6), linktype
    return None


_MAX_RECORD = 262144  # larger than any snaplen a capture tool writes


def _read_block(fh, tail: np.ndarray, chunk_bytes: int) -> tuple[np.ndarray, int]:
    """A new buffer holding `tail` then up to `chunk_bytes` read from `fh`, and the count read.

    A fresh buffer per block: the batches yielded from earlier blocks keep views into theirs.
    """
    buf = np.empty(tail.size + chunk_bytes, np.uint8)
    buf[:tail.size] = tail
    got = fh.readinto(memoryview(buf)[tail.size:]) or 0
    return buf[:tail.size + got], got


def _iter_classic(path, fh, endian: str, scale: float, linktype: int, chunk_bytes: int,
                  stats: dict) -> Iterator[UdpBatch]:
    from toolkit.io._framing import frame_records  # numba is imported only when a capture is read

    big_endian = endian == ">"
    file_pos = 24
    tail = np.zeros(0, np.uint8)
    skipped_total = 0
    while True:
        buf, got = _read_block(fh, tail, chunk_bytes)
        size = buf.size
        if not size:
            break
        # record framing and header words, compiled and without the GIL
        st, sec, frac, incl, pos, err = frame_records(buf, big_endian, _MAX_RECORD)
        if err >= 0:
            bad = struct.unpack_from(endian + "I", buf, err + 8)[0]
            raise InputError(f"{path}: byte offset {file_pos + err}: corrupt pcap record length {bad}")
        if not got and pos < size:
            log.warning("%s: byte offset %d: truncated last record (%d bytes) ignored", path, file_pos + pos,
                        size - pos)
            stats["truncated_records"] = stats.get("truncated_records", 0) + 1
            stats["truncated_bytes"] = stats.get("truncated_bytes", 0) + size - pos
            pos = size
        if st.size:
            ht = sec + frac * scale
            batch, skipped = _parse_frames(buf, st + 16, incl, ht, file_pos + st, linktype, path)
            skipped_total += skipped
            stats["records"] = stats.get("records", 0) + int(st.size)
            stats["skipped_non_udp"] = stats.get("skipped_non_udp", 0) + skipped
            yield batch
        tail = buf[pos:]
        file_pos += pos
        if not got:
            break
    if skipped_total:
        log.info("%s: %d non-UDP/IPv4 frames skipped", path, skipped_total)


_SUPPORTED_LINKTYPES = (LINKTYPE_NULL, LINKTYPE_ETHERNET, LINKTYPE_RAW, LINKTYPE_SLL, LINKTYPE_IPV4, LINKTYPE_SLL2)
_SHB, _IDB, _OPB, _SPB, _EPB = 0x0A0D0D0A, 1, 2, 3, 6
_MAX_BLOCK = _MAX_RECORD + 4096  # a packet block: record + headers and options


@dataclass
class _Interface:
    """An interface description block of a pcapng section."""

    linktype: int
    units: int  # timestamp units per second (10^n or 2^n, from if_tsresol; default µs)
    offset_s: int  # if_tsoffset


def _idb(path, buf: np.ndarray, p: int, blen: int, endian: str, file_pos: int) -> _Interface:
    """Link type and timestamp resolution/offset of an interface description block at `p`."""
    linktype = struct.unpack_from(endian + "H", buf, p + 8)[0]
    units, offset = 1_000_000, 0
    q, end = p + 16, p + blen - 4
    while q + 4 <= end:
        code, olen = struct.unpack_from(endian + "HH", buf, q)
        if code == 0:
            break
        if q + 4 + olen > end:
            raise InputError(f"{path}: byte offset {file_pos + q}: pcapng interface option overruns its block")
        if code == 9 and olen >= 1:  # if_tsresol: 10^-v, or 2^-(v & 0x7f) with the top bit set
            v = int(buf[q + 4])
            e = v & 0x7F
            if e > 30 if v & 0x80 else e > 15:
                raise InputError(f"{path}: byte offset {file_pos + q}: pcapng if_tsresol {v} is out of range")
            units = (1 << e) if v & 0x80 else 10 ** e
        elif code == 14 and olen >= 8:  # if_tsoffset (seconds)
            offset = struct.unpack_from(endian + "q", buf, q + 4)[0]
        q += 4 + olen + (-olen % 4)
    return _Interface(int(linktype), units, int(offset))


def _iter_pcapng(path, fh, chunk_bytes: int, stats: dict) -> Iterator[UdpBatch]:
    """pcapng, walked block by block (hand-written: dpkt's reader knows one interface of one
    section only; captures of several interfaces, each with its own link type and if_tsresol,
    and several sections are common). Enhanced, simple (no time: skipped) and obsolete packet
    blocks; a truncated last block is ignored with a warning; a block length that cannot be
    right (not a multiple of 4, shorter than a block, a packet block beyond 256 KiB) is an error
    naming its byte offset; other blocks, of any size, are skipped without being read."""
    size = os.fstat(fh.fileno()).st_size
    file_pos = 0  # file offset of buf[0]
    tail = np.zeros(0, np.uint8)
    endian = "<"
    ifaces: list[_Interface] = []  # of the current section
    all_ifaces: list[_Interface] = []  # every section's, indexed by the records' `iface`
    section_base = 0
    skip = 0
    while True:
        if skip:
            fh.seek(skip, os.SEEK_CUR)
            file_pos += skip
            skip = 0
        buf, got = _read_block(fh, tail, chunk_bytes)
        if buf.size == 0:
            break
        rec_iface, rec_hi, rec_lo, rec_pos, rec_len, rec_file = [], [], [], [], [], []
        p = 0
        n = buf.size
        while p + 12 <= n:  # block framing: the only per-packet loop
            btype = struct.unpack_from("<I", buf, p)[0]
            if btype == _SHB:
                magic = bytes(buf[p + 8:p + 12])
                if magic == b"\x4d\x3c\x2b\x1a":
                    endian = "<"
                elif magic == b"\x1a\x2b\x3c\x4d":
                    endian = ">"
                else:
                    raise InputError(f"{path}: byte offset {file_pos + p}: pcapng section header with a bad "
                                     f"byte-order magic {magic.hex()}")
            else:
                btype = struct.unpack_from(endian + "I", buf, p)[0]
            blen = struct.unpack_from(endian + "I", buf, p + 4)[0]
            if blen < 12 or blen % 4:
                raise InputError(f"{path}: byte offset {file_pos + p}: corrupt pcapng block length {blen}")
            if btype in (_EPB, _OPB, _SPB, _IDB, _SHB) and blen > _MAX_BLOCK:
                raise InputError(f"{path}: byte offset {file_pos + p}: corrupt pcapng block length {blen} "
                                 f"(more than {_MAX_BLOCK} bytes for a packet or header block)")
            if file_pos + p + blen > size:
                log.warning("%s: byte offset %d: truncated last pcapng block (%d of %d bytes) ignored", path,
                            file_pos + p, size - file_pos - p, blen)
                stats["truncated_records"] = stats.get("truncated_records", 0) + 1
                stats["truncated_bytes"] = stats.get("truncated_bytes", 0) + size - file_pos - p
                p = n
                got = 0
                break
            if p + blen > n:
                if btype in (_EPB, _OPB, _SPB, _IDB, _SHB):
                    break  # read on
                skip = p + blen - n  # any other block: skipped without reading it
                p = n
                break
            if struct.unpack_from(endian + "I", buf, p + blen - 4)[0] != blen:
                raise InputError(f"{path}: byte offset {file_pos + p}: corrupt pcapng block (its trailing length "
                                 f"differs from the leading {blen})")
            if btype == _SHB:
                ifaces = []
                section_base = len(all_ifaces)
                stats["pcapng_sections"] = stats.get("pcapng_sections", 0) + 1
            elif btype == _IDB:
                iface = _idb(path, buf, p, blen, endian, file_pos)
                ifaces.append(iface)
                all_ifaces.append(iface)
            elif btype in (_EPB, _OPB):
                if btype == _EPB:
                    iid, hi, lo, cap = struct.unpack_from(endian + "IIII", buf, p + 8)
                else:
                    iid, _, hi, lo, cap = struct.unpack_from(endian + "HHIII", buf, p + 8)
                if iid >= len(ifaces):
                    raise InputError(f"{path}: byte offset {file_pos + p}: pcapng packet of interface {iid}, "
                                     f"which the section does not describe")
                if 28 + cap + 4 > blen:
                    raise InputError(f"{path}: byte offset {file_pos + p}: pcapng packet length {cap} overruns "
                                     f"its block ({blen} bytes)")
                rec_iface.append(section_base + iid)
                rec_hi.append(hi)
                rec_lo.append(lo)
                rec_pos.append(p + 28)
                rec_len.append(cap)
                rec_file.append(file_pos + p)
            elif btype == _SPB:
                stats["skipped_no_time"] = stats.get("skipped_no_time", 0) + 1
            p += blen
        if rec_pos:
            yield _pcapng_batch(path, buf, all_ifaces, rec_iface, rec_hi, rec_lo, rec_pos, rec_len, rec_file,
                                stats)
        tail = buf[p:] if p < n else np.zeros(0, np.uint8)
        file_pos += p
        if not got and not skip:
            if tail.size:
                log.warning("%s: byte offset %d: truncated last pcapng block (%d bytes) ignored", path, file_pos,
                            tail.size)
                stats["truncated_records"] = stats.get("truncated_records", 0) + 1
                stats["truncated_bytes"] = stats.get("truncated_bytes", 0) + int(tail.size)
            break


def _pcapng_batch(path, buf, ifaces, rec_iface, rec_hi, rec_lo, rec_pos, rec_len, rec_file, stats) -> UdpBatch:
    """UDP datagrams of pcapng packet records in `buf`, each parsed by its interface's link type,
    in file order."""
    iface = np.asarray(rec_iface, np.int64)
    raw = (np.asarray(rec_hi, np.uint64) << np.uint64(32)) | np.asarray(rec_lo, np.uint64)
    pos, cap, foff = (np.asarray(a, np.int64) for a in (rec_pos, rec_len, rec_file))
    units = np.array([f.units for f in ifaces], np.uint64)[iface]
    offs = np.array([f.offset_s for f in ifaces], np.float64)[iface]
    sec = raw // units
    host = (sec.astype(np.float64) + offs) + (raw - sec * units).astype(np.float64) / units.astype(np.float64)
    stats["records"] = stats.get("records", 0) + int(iface.size)
    parts = []
    for lt in np.unique([f.linktype for f in ifaces]):
        sel = np.flatnonzero(np.array([f.linktype == lt for f in ifaces], bool)[iface])
        if sel.size == 0:
            continue
        if int(lt) not in _SUPPORTED_LINKTYPES:
            stats["skipped_non_udp"] = stats.get("skipped_non_udp", 0) + int(sel.size)
            stats["skipped_linktypes"] = sorted(set(stats.get("skipped_linktypes", [])) | {int(lt)})
            continue
        b, skipped = _parse_frames(buf, pos[sel], cap[sel], host[sel], foff[sel], int(lt), path, 28)
        stats["skipped_non_udp"] = stats.get("skipped_non_udp", 0) + skipped
        parts.append(b)
    if not parts:
        return UdpBatch(*(np.zeros(0, t) for t in (np.float64, np.uint16, np.uint16, np.int64, np.int64, np.int64)),
                        buf, np.zeros(0, np.uint32), np.zeros(0, np.int64))
    if len(parts) == 1:
        return parts[0]
    cat = {k: np.concatenate([getattr(b, k) for b in parts]) for k in
           ("host_time", "src_port", "dst_port", "payload_offset", "payload_length", "file_offset", "src_ip",
            "payload_file_offset")}
    order = np.argsort(cat["file_offset"], kind="stable")
    return UdpBatch(**{k: v[order] for k, v in cat.items()}, buffer=buf)


def iter_udp_batches(path: str | os.PathLike, chunk_bytes: int = _DEFAULT_CHUNK,
                     stats: dict | None = None) -> Iterator[UdpBatch]:
    """Every UDP/IPv4 datagram of a pcap or pcapng file, in file order, in blocks.

    `stats` (a dict) receives counters: records, skipped_non_udp, truncated_records, truncated_bytes.
    """
    stats = {} if stats is None else stats
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such capture file")
    with open(path, "rb") as fh:
        head = fh.read(24)
        classic = _classic_header(path, head)
        if classic is not None:
            yield from _iter_classic(path, fh, *classic, chunk_bytes, stats)
            return
        if head[:4] == b"\x0a\x0d\x0d\x0a":
            fh.seek(0)
            yield from _iter_pcapng(path, fh, chunk_bytes, stats)
            return
        raise InputError(f"{path}: byte offset 0: not a pcap or pcapng file (magic {head[:4].hex()})")


def iter_streams(path: str | os.PathLike, ports: dict[str, int] | None = None, by: str = "dst",
                 chunk_bytes: int = _DEFAULT_CHUNK, stats: dict | None = None) -> Iterator[dict[str, UdpBatch]]:
    """Blocks of a capture demultiplexed into named streams by UDP port (`by` = "dst" or "src")."""
    ports = dict(DEFAULT_PORTS if ports is None else ports)
    if by not in ("dst", "src"):
        raise ValueError("by must be 'dst' or 'src'")
    for batch in iter_udp_batches(path, chunk_bytes, stats):
        key = batch.dst_port if by == "dst" else batch.src_port
        yield {name: batch.select(key == port) for name, port in ports.items()}
