"""Rough poses per scan (`--initial-poses`, issue 16): TUM, KITTI, or the IMM 4×4 XML model file.

`read_initial_poses(path, n_scans, times)` returns (N,4,4) world←sensor poses, one per scan in
scan order:
- TUM (``t x y z qx qy qz qw``): associated to the scans by time (nearest within `max_diff_s`);
- KITTI (12 numbers per line, the top 3×4 of the pose, row-major): one line per scan;
- the XML of `3DTK`-style IMM models (``<Transformations><scanNNN><Affine><Data>``, 16 numbers,
  column-major, plus ``<cloudname>``): matched to the scans by file name when `names` are given,
  else in document order.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from toolkit.errors import InputError


def _kitti(p: Path) -> np.ndarray:
    try:
        a = np.loadtxt(p, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise InputError(f"{p}: KITTI poses: 12 numbers per line expected: {exc}") from None
    if a.shape[1] != 12:
        raise InputError(f"{p}: KITTI poses: 12 numbers per line expected, found {a.shape[1]}")
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :] = a.reshape(-1, 3, 4)
    return T


def read_imm_xml(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """(cloud names, (N,4,4) poses) of an IMM model XML (column-major 4×4 `Data`)."""
    import xml.etree.ElementTree as ET

    p = Path(path)
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{p}: not valid XML: {exc}") from None
    tr = root.find("Transformations")
    if tr is None:
        raise InputError(f"{p}: no <Transformations> element (IMM model XML expected)")
    names, poses = [], []
    for node in tr:
        data = node.find("Affine/Data")
        if data is None or not (data.text or "").split():
            raise InputError(f"{p}: <{node.tag}>: no <Affine><Data> with 16 numbers")
        try:
            v = np.array([float(x) for x in data.text.split()])
        except ValueError:
            raise InputError(f"{p}: <{node.tag}>: Data is not 16 numbers") from None
        if len(v) != 16 or not np.all(np.isfinite(v)):
            raise InputError(f"{p}: <{node.tag}>: Data must be 16 finite numbers, found {len(v)}")
        T = v.reshape(4, 4).T  # column-major
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
            raise InputError(f"{p}: <{node.tag}>: not a rigid 4x4 transform (last row {T[3].tolist()})")
        cn = node.find("cloudname")
        names.append(cn.text.strip() if cn is not None and cn.text else node.tag)
        poses.append(T)
    if not poses:
        raise InputError(f"{p}: no transformations")
    return names, np.stack(poses)


def _orthonormalise(T: np.ndarray) -> np.ndarray:
    """Nearest rotation (SVD) in each pose: rough poses are often written with float32 digits."""
    U, _, Vt = np.linalg.svd(T[:, :3, :3])
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, -1] *= d[:, None]
    out = T.copy()
    out[:, :3, :3] = U @ Vt
    return out


def read_initial_poses(path: str | os.PathLike, n_scans: int, times: np.ndarray | None = None,
                       names: list[str] | None = None, max_diff_s: float = 0.05) -> np.ndarray:
    """One world←sensor pose (4,4) per scan from a TUM, KITTI or IMM XML file (see the module)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: initial poses file not found")
    if p.suffix.lower() == ".xml":
        xml_names, T = read_imm_xml(p)
        if names is not None:
            index = {n: k for k, n in enumerate(xml_names)}
            missing = [n for n in names if n not in index]
            if missing:
                raise InputError(f"{p}: no pose for scan {missing[0]} ({len(missing)} scans without a pose)")
            T = T[[index[n] for n in names]]
    else:
        first = next((ln.split("#", 1)[0].replace(",", " ").split() for ln in p.read_text(errors="replace").splitlines()
                      if ln.split("#", 1)[0].strip()), [])
        if len(first) == 12:
            T = _kitti(p)
        elif len(first) == 8:
            from toolkit.io.trajectory import read_tum

            traj = read_tum(p)
            if times is None:
                raise InputError(f"{p}: TUM poses need scan times")
            t = np.asarray(times, dtype=np.float64)
            k = np.clip(np.searchsorted(traj.t, t), 1, len(traj.t) - 1) if len(traj.t) > 1 else np.zeros(len(t), int)
            if len(traj.t) > 1:
                k = np.where(np.abs(traj.t[k - 1] - t) <= np.abs(traj.t[k] - t), k - 1, k)
            far = np.abs(traj.t[k] - t) > max_diff_s
            if np.any(far):
                i = int(np.flatnonzero(far)[0])
                raise InputError(f"{p}: no pose within {max_diff_s} s of scan {i} (t = {t[i]:.6f} s); "
                                 f"{int(far.sum())} scans without a pose")
            T = traj.poses[k]
        else:
            raise InputError(f"{p}: poses file: expected TUM (8 numbers per line), KITTI (12) or an IMM .xml, "
                             f"found {len(first)} numbers on the first line")
    if len(T) != n_scans:
        raise InputError(f"{p}: {len(T)} poses for {n_scans} scans")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{p}: poses must be finite")
    return _orthonormalise(T)
