"""LZF (liblzf) blocks, the codec of PCD binary_compressed data, through liblzf itself.

The C library (`lzf`, from the python-neo-lzf package that pypcd4 depends on) does the work;
this module adds what a reader of untrusted files needs around it: the output size is checked
against the most an LZF stream of that length can expand to *before* the output buffer is
allocated, so a lying size word cannot make us allocate gigabytes (issue 18).
"""

from __future__ import annotations

import lzf

# The best LZF can do is a back reference of 264 bytes coded in 3 bytes (liblzf's
# MAX_REF = 264, a 3-byte long-reference token), so n compressed bytes expand to at most 88·n.
LZF_MAX_RATIO = 88


def lzf_max_size(compressed_size: int) -> int:
    """Upper bound of the decompressed size of an LZF stream of `compressed_size` bytes."""
    return LZF_MAX_RATIO * compressed_size


def lzf_decompress(data: bytes, out_size: int) -> bytes:
    """Decompress one LZF block that must expand to exactly `out_size` bytes.

    Raises ValueError for corrupt data, a size mismatch, or an `out_size` beyond the format's
    expansion ratio (checked before any allocation).
    """
    if out_size < 0:
        raise ValueError(f"negative decompressed size {out_size}")
    if out_size == 0:
        if data:
            raise ValueError(f"{len(data)} compressed bytes for an empty block")
        return b""
    if out_size > lzf_max_size(len(data)):
        raise ValueError(
            f"{len(data)} LZF bytes cannot expand to {out_size} bytes (at most {LZF_MAX_RATIO}x, "
            f"{lzf_max_size(len(data))} bytes)"
        )
    out = lzf.decompress(data, out_size)
    if out is None or len(out) != out_size:
        got = 0 if out is None else len(out)
        raise ValueError(f"decompressed {got} bytes, expected {out_size}")
    return out


def lzf_compress(raw: bytes) -> bytes:
    """LZF-encode `raw` (valid liblzf data, readable by PCL, Open3D and pypcd4)."""
    if not raw:
        return b""
    # liblzf's worst case is one control byte per 32 literals; give it that room so it never
    # returns None ("does not compress") for incompressible data
    out = lzf.compress(raw, len(raw) + len(raw) // 32 + 16)
    if out is None:  # pragma: no cover - cannot happen with the worst-case room above
        raise RuntimeError("liblzf refused to compress")
    return out


__all__ = ["LZF_MAX_RATIO", "lzf_compress", "lzf_decompress", "lzf_max_size"]
