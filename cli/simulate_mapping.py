"""`mirrorlidar simulate mapping --out DIR`: the mobile-mapping run of paper §5 with truth.

Registered into the `simulate` group by cli/simulate.py (modules named `simulate_<name>`).
"""

from __future__ import annotations

import math

import click

from cli._stage import output_option
from toolkit.errors import InputError


@click.command(name="mapping")
@click.option("--seconds", type=float, default=None,
              help="Drive the scene's whole >= 200 m loop, stopping after this many seconds.")
@click.option("--full", is_flag=True,
              help="Drive the scene's whole >= 200 m loop (about 600 s of data, 2 GB, a few minutes). "
                   "Default: a 28 m closed loop (about 64 s of data) that is written in under a minute.")
@click.option("--waypoints", default=None,
              help="Path as 'x1,y1;x2,y2;...' in the hall (default: the short closed loop; with --full or "
                   "--seconds the scene's loop); repeat the first point last to close a loop.")
@click.option("--rpm", type=float, default=100.0, show_default=True, help="Mirror speed, 1-200 RPM.")
@click.option("--vlp16", is_flag=True, help="Also simulate the VLP-16 on the robot (vlp16.pcap, map_vlp16.yaml).")
@click.option("--pcap", is_flag=True, help="Also write the raw Livox + encoder capture (capture_NNN.pcap).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (the same seed gives the same bytes).")
@output_option("Output folder.")
def command(seconds: float | None, full: bool, waypoints: str | None, rpm: float, vlp16: bool, pcap: bool,
            seed: int, out: str) -> None:
    """Husky + mirror rig (+ VLP-16) through the NPP hall: points, odometry bag/CSV, truth, map.yaml."""
    from cli.common import echo_table
    from toolkit.sim.mapping_dataset import SHORT_LOOP, MappingDatasetConfig, write_mapping_dataset

    if seconds is not None and not 0 < seconds <= 3600:
        raise InputError(f"--seconds: must be in (0, 3600], got {seconds}")
    if not 1 <= rpm <= 200:
        raise InputError(f"--rpm: must be in [1, 200], got {rpm}")
    wp = None
    if waypoints:
        try:
            wp = tuple(tuple(float(v) for v in p.split(",")) for p in waypoints.split(";") if p.strip())
        except ValueError:
            raise InputError(f"--waypoints: expected 'x,y;x,y;...', got {waypoints!r}") from None
        if len(wp) < 2 or any(len(p) != 2 for p in wp):
            raise InputError("--waypoints: need at least two 'x,y' points")
        if not all(math.isfinite(v) for p in wp for v in p):
            raise InputError("--waypoints: coordinates must be finite numbers")
        if any(a == b for a, b in zip(wp[:-1], wp[1:], strict=True)):
            raise InputError("--waypoints: two consecutive points are the same (a segment of zero length)")
    if wp is None and seconds is None and not full:
        wp = SHORT_LOOP  # issue 19: the default run finishes in under a minute
    report = _SegmentProgress(vlp16)
    try:
        ds = write_mapping_dataset(out, seed=seed, cfg=MappingDatasetConfig(waypoints=wp, seconds=seconds, rpm=rpm,
                                                                            vlp16=vlp16, pcap=pcap), progress=report)
    finally:
        report.close()
    report.line(f"written: {ds.n_points} rig returns, {len(ds.files)} files in {report.total_s():.1f} s")
    echo_table([("seconds", ds.seconds), ("path_length_m", ds.path_length_m), ("points", ds.n_points),
                ("files", len(ds.files))], title=f"mapping dataset written to {out}")


class _SegmentProgress:
    """`write_mapping_dataset`'s progress(done, total) callback: a bar over the simulated segments
    on a terminal; otherwise one line per phase on stderr (the rig's segments, the VLP-16's)."""

    def __init__(self, vlp16: bool) -> None:
        import sys
        import time

        self.vlp16, self.tty, self.clock = vlp16, sys.stderr.isatty(), time.perf_counter
        self.t0 = self.t_phase = self.clock()
        self.bar = None

    def __call__(self, done: int, total: int) -> None:
        if self.tty:
            from tqdm import tqdm

            if self.bar is None:
                self.bar = tqdm(total=total, desc="mapping dataset", unit="segment", dynamic_ncols=True, leave=False)
            self.bar.update(done - self.bar.n)
            return
        n_seg = total // 2 if self.vlp16 else total
        if done == n_seg:
            self.line(f"rig: {n_seg} segment{'' if n_seg == 1 else 's'} of points in {self.clock() - self.t_phase:.1f} s")
            self.t_phase = self.clock()
        elif self.vlp16 and done == total:
            self.line(f"odometry bag, CSV, truth and VLP-16: {n_seg} segment{'' if n_seg == 1 else 's'} in "
                      f"{self.clock() - self.t_phase:.1f} s")

    def line(self, text: str) -> None:
        """One phase line on stderr when it is not a terminal."""
        if not self.tty:
            click.echo(f"simulate mapping: {text}", err=True)

    def total_s(self) -> float:
        return self.clock() - self.t0

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
