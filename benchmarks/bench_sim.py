"""Speed of the rig simulator: 10 s of rig data (1 M Livox firings, 10 000 encoder packets, pcap).

Target (issue 3): <= 10 s on this machine. Peer: Open3D's RaycastingScene casting the same
number of rays into the same scene, the unavoidable core of any ray-traced lidar simulator;
the ratio says how much the physics (Risley refraction, mirror, noise, clocks) and the packet
encoding add on top of the ray casting.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import behind_section, fmt_time, interleave, targets_table, write_results  # noqa: E402
from toolkit.sim import livox  # noqa: E402
from toolkit.sim.capture import default_pose, write_capture_pcap  # noqa: E402
from toolkit.sim.rig import RigConfig, scan_rig, static_pose  # noqa: E402
from toolkit.sim.scenes import build_scene  # noqa: E402

SECONDS = 10.0


ROOT = Path(__file__).resolve().parents[1]


def sample_data_mb() -> float | None:
    """Size of the committed sample_data/ (issue 3: ≤ 30 MB), from git's index."""
    import subprocess

    try:
        names = subprocess.run(["git", "ls-files", "-z", "sample_data"], cwd=ROOT, check=True,
                               capture_output=True).stdout.split(b"\0")
    except (OSError, subprocess.CalledProcessError):
        return None
    files = [ROOT / n.decode() for n in names if n]
    return sum(f.stat().st_size for f in files if f.exists()) / 1e6 if files else None


def pattern_accuracy() -> tuple[str, list]:
    """Off-axis-angle agreement of the simulated Mid-40 pattern with the real recording."""
    from scipy import stats

    from toolkit.io.clouds import read_cloud

    real_pcd = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "livox-mid40" / "mid40_static_scene2.pcd"
    if not real_pcd.exists():
        return "Livox pattern accuracy: real recording not available, not measured.", []
    xyz = read_cloud(real_pcd).xyz
    real = livox.off_axis_deg(xyz[np.linalg.norm(xyz, axis=1) > 0.1])
    fitted, _ = livox.fit_wedge_angles(real, seconds=0.5)
    t = livox.point_times(1.0)
    targets = []
    lines = ["### Livox Mid-40 pattern vs the real recording (1 s, 100 000 rays)", "",
             "| parameters | wedge angles | KS statistic (≤ 0.08) | max off-axis (real "
             f"{real.max():.2f}°, within 0.7°) |", "|---|---|---|---|"]
    for name, p in (("published (HELIOS++)", livox.RisleyParams()), ("fitted to the recording", fitted)):
        off = livox.off_axis_deg(livox.risley_directions(t, p))
        ks = stats.ks_2samp(off, real).statistic
        lines.append(f"| {name} | {p.wedge1_deg:.4f}°, {p.wedge2_deg:.4f}° | {ks:.4f} | {off.max():.2f}° |")
        if name.startswith("published"):
            targets += [(3, "Livox pattern vs the real Mid-40: KS statistic ≤ 0.08 (published parameters)",
                         f"{ks:.4f}", ks <= 0.08),
                        (3, "maximum off-axis angle within 0.7° of the real one", f"{off.max():.2f}° vs "
                         f"{real.max():.2f}°", abs(off.max() - real.max()) <= 0.7)]
    return "\n".join(lines), targets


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

    names = {"full": "full: scan_rig + pcap (1 M firings, 10 k encoder packets)", "scan": "scan_rig only",
             "pcap": "write_capture_pcap only", "peer": "peer: Open3D RaycastingScene, 1 M rays"}
    stats = interleave({names["full"]: full, names["scan"]: scan_only, names["pcap"]: pcap_only,
                        names["peer"]: peer}, runs=5, warmup=1)
    peer_t = stats[names["peer"]]["median"]
    scan = holder["scan"]
    lines = ["| operation | wall time median (min–max), runs | CPU s (median) | time / peer | target |",
             "|---|---|---|---|---|"]
    for name, r in stats.items():
        target = "—"
        if name == names["full"]:
            target = "≤ 10 s: **met**" if r["median"] <= 10.0 else "≤ 10 s: **not met**"
        lines.append(f"| {name} | {fmt_time(r)}, {r['runs']} | {r['cpu']:.2f} | {r['median'] / peer_t:.1f}× | "
                     f"{target} |")
    full_r = stats[names["full"]]
    body = "\n".join(lines) + (
        f"\n\n{SECONDS:g} s of rig data in the `parking` scene ({len(scene.triangles)} triangles): "
        f"{len(scan):,} Livox firings, {int(scan.hit.sum()):,} returns, {len(scan.encoder.seq):,} encoder packets, "
        f"pcap {(tmp / 'capture.pcap').stat().st_size / 1e6:.1f} MB. Single process; the four rows alternated run "
        "by run (5 timed rounds after a warm-up round), so they saw the same load. The peer casts the same number "
        "of rays into the same scene: it is the floor under any ray-traced simulator, not a simulator itself.")
    pattern, ptargets = pattern_accuracy()
    body += "\n\n" + pattern
    mb = sample_data_mb()
    targets = [(3, "simulate 10 s of rig data (1 M Livox points, encoder, pcap) ≤ 10 s",
                f"{full_r['median']:.2f} s ({full_r['min']:.2f}–{full_r['max']:.2f})", full_r["median"] <= 10.0),
               *ptargets]
    if mb is not None:
        targets.append((3, "committed sample_data/ ≤ 30 MB", f"{mb:.1f} MB", mb <= 30.0))
    body += "\n\n" + targets_table(targets)
    body += "\n\n" + behind_section([
        f"sim: the whole simulator takes {full_r['median'] / peer_t:.1f}× the bare Open3D ray casting of the same "
        "1 M rays. The casting is the floor; the rest is the Risley refraction, the mirror reflection, noise, "
        "clocks and the packet encoding, each in NumPy (within the 10 s target)."])
    shutil.rmtree(tmp, ignore_errors=True)
    path = write_results("sim", "Rig simulator speed (`scan_rig` + `write_capture_pcap`)", body)
    print(path.read_text())


if __name__ == "__main__":
    main()
