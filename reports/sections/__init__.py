"""One function per report section: find the stage's artefacts, read them, return HTML.

Contract: ``build(ctx: Context) -> Section | None``. A section returns ``None`` when its
artefacts are not in the run (it is then listed as "not run" in the manifest, never faked),
and raises on malformed artefacts (listed as failed, with the error). Sections read what the
stages wrote and draw figures from saved arrays; they never recompute a stage's result.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from reports import html as H

FIGURE_DIR = "report_figures"
_SKIP_DIRS = {FIGURE_DIR, ".git", "__pycache__"}


@dataclass
class Section:
    id: str
    title: str
    html: str
    figures: list[Path] = field(default_factory=list)
    artefacts: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass
class Context:
    """Where a section looks for artefacts and writes its own figures."""

    run_dir: Path
    out_dir: Path  # folder of report.html (figure paths are relative to it)
    fig_dir: Path
    max_render_points: int = 400_000
    _files: list[Path] | None = None

    def files(self) -> list[Path]:
        if self._files is None:
            found = []
            for root, dirs, names in os.walk(self.run_dir):
                dirs[:] = sorted(d for d in dirs if d not in _SKIP_DIRS and not d.startswith("."))
                found += [Path(root) / n for n in sorted(names) if not n.startswith(".")]
            self._files = found
        return self._files

    def find(self, name: str | None = None, suffix: str | None = None, contains: str | None = None) -> list[Path]:
        """Artefacts by exact file name, suffix and/or substring of the name (sorted by path)."""
        out = []
        for p in self.files():
            if name is not None and p.name != name:
                continue
            if suffix is not None and not p.name.endswith(suffix):
                continue
            if contains is not None and contains not in p.name:
                continue
            out.append(p)
        return out

    def fig(self, stem: str) -> Path:
        self.fig_dir.mkdir(parents=True, exist_ok=True)
        return self.fig_dir / f"{stem}.png"

    def figure(self, path: Path, caption: str, cls: str = "") -> str:
        return H.figure(path, self.out_dir, caption, cls=cls)

    def rel(self, path: Path) -> str:
        try:
            return Path(path).resolve().relative_to(self.run_dir.resolve()).as_posix()
        except ValueError:
            return str(path)


def read_json(path: Path) -> dict:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def pngs_in(folder: Path) -> list[Path]:
    """Figures a stage saved in its output folder (PNG; the SVG twins are not embedded)."""
    return sorted(p for p in Path(folder).glob("*.png") if not p.name.startswith("."))


def caption_from_stem(path: Path) -> str:
    return Path(path).stem.replace("_", " ")


def stage_figures(ctx: Context, folder: Path, sec: Section, skip: set[str] | None = None) -> str:
    """HTML of every PNG a stage left in `folder`; records them in `sec.figures`."""
    figs = [p for p in pngs_in(folder) if not (skip and p.name in skip)]
    cls = "half" if len(figs) > 2 else ""  # many figures (one per feature, ...): two per row
    parts = []
    for p in figs:
        parts.append(ctx.figure(p, f"{caption_from_stem(p)} ({ctx.rel(p)})", cls=cls))
        sec.figures.append(p)
    return '<div class="figures">' + "".join(parts) + "</div>" if parts else ""


def _registry() -> list[tuple[str, str, Callable[[Context], Section | None]]]:
    from reports.sections import calibration, coverage, dem, mapping, maps, planes, sync, trajectory

    return [
        ("sync", "Capture health and timing (Fig. 7)", sync.build),
        ("calibration", "Calibration of the mirror (eq. 13)", calibration.build),
        ("planes", "Table 1: planar features (Fig. 4)", planes.build),
        ("mapping", "Mapping: factor graph and trajectory (Fig. 13)", mapping.build),
        ("maps", "Map comparison with the VLP-16 (Figs. 9-18)", maps.build),
        ("dem", "DEM comparison and cross sections (Figs. 19-22)", dem.build),
        ("trajectory", "Trajectory errors", trajectory.build),
        ("coverage", "Coverage of the field of view", coverage.build),
    ]


def registry():
    """(id, title, build) of every section, in report order."""
    return _registry()
