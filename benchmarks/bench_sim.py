"""Speed of the rig simulator: 10 s of rig data (1 M Livox firings, 10 000 encoder packets, pcap).

Target (issue 3): <= 10 s on this machine. Peer: Open3D's RaycastingScene casting the same
number of rays into the same scene, the unavoidable core of any ray-traced lidar simulator;
the ratio says how much the physics (Risley refraction, mirror, noise, clocks) and the packet
encoding add on top of the ray casting.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import repeat, write_results  # noqa: E402
from toolkit.sim import livox  # noqa: E402
from toolkit.sim.capture import default_pose, write_capture_pcap  # noqa: E402
from toolkit.sim.rig import RigConfig, scan_rig, static_pose  # noqa: E402
from toolkit.sim.scenes import build_scene  # noqa: E402

SECONDS = 10.0


def pattern_accuracy() -> str:
    """Off-axis-angle agreement of the simulated Mid-40 pattern with the real recording."""
    from scipy import stats

    from toolkit.io.clouds import read_cloud

    real_pcd = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "livox-mid40" / "mid40_static_scene2.pcd"
    if not real_pcd.exists():
        return "Livox pattern accuracy: real recording not available, not measured."
    xyz = read_cloud(real_pcd).xyz
    real = livox.off_axis_deg(xyz[np.linalg.norm(xyz, axis=1) > 0.1])
    fitted, _ = livox.fit_wedge_angles(real, seconds=0.5)
    t = livox.point_times(1.0)
    lines = ["### Livox Mid-40 pattern vs the real recording (1 s, 100 000 rays)", "",
             "| parameters | wedge angles | KS statistic (≤ 0.08) | max off-axis (real "
             f"{real.max():.2f}°, within 0.7°) |", "|---|---|---|---|"]
    for name, p in (("published (HELIOS++)", livox.RisleyParams()), ("fitted to the recording", fitted)):
        off = livox.off_axis_deg(livox.risley_directions(t, p))
        ks = stats.ks_2samp(off, real).statistic
        lines.append(f"| {name} | {p.wedge1_deg:.4f}°, {p.wedge2_deg:.4f}° | {ks:.4f} | {off.max():.2f}° |")
    return "\n".join(lines)


def main() -> None:
    scene = build_scene("parking")
    rig = RigConfig()
    T = default_pose(scene)
    tmp = Path(tempfile.mkdtemp())
    holder = {}

    def full():
        scan = scan_rig(scene, rig, 0.0, SECONDS, static_pose(T), seed=0)
        write_capture_pcap(tmp / "capture.pcap", scan, rig, seed=0)
        holder["scan"] = scan

    def scan_only():
        holder["scan"] = scan_rig(scene, rig, 0.0, SECONDS, static_pose(T), seed=0)

    def pcap_only():
        write_capture_pcap(tmp / "capture.pcap", holder["scan"], rig, seed=0)

    n = int(SECONDS * livox.POINT_RATE_HZ)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(T[:3, 3], d.shape).copy()

    def peer():
        scene.cast(o, d)

    rows = [("full: scan_rig + pcap (1 M firings, 10 k encoder packets)", repeat(full)),
            ("scan_rig only", repeat(scan_only)),
            ("write_capture_pcap only", repeat(pcap_only)),
            ("peer: Open3D RaycastingScene, 1 M rays", repeat(peer))]
    peer_t = rows[-1][1]["median"]
    scan = holder["scan"]
    lines = ["| operation | wall time median (min–max) | ratio to peer | target |", "|---|---|---|---|"]
    for name, r in rows:
        target = "—"
        if name.startswith("full"):
            target = "≤ 10 s: **met**" if r["median"] <= 10.0 else "≤ 10 s: **not met**"
        lines.append(f"| {name} | {r['median']:.2f} s ({r['min']:.2f}–{r['max']:.2f}), {r['runs']} runs | "
                     f"{r['median'] / peer_t:.1f}× | {target} |")
    body = "\n".join(lines) + (
        f"\n\n{SECONDS:g} s of rig data in the `parking` scene ({len(scene.triangles)} triangles): "
        f"{len(scan):,} Livox firings, {int(scan.hit.sum()):,} returns, {len(scan.encoder.seq):,} encoder packets, "
        f"pcap {(tmp / 'capture.pcap').stat().st_size / 1e6:.1f} MB. Single process; the machine is shared "
        "with other jobs, so the spread is wide.")
    body += "\n\n" + pattern_accuracy()
    path = write_results("sim", "Rig simulator speed (`scan_rig` + `write_capture_pcap`)", body)
    print(path.read_text())


if __name__ == "__main__":
    main()
