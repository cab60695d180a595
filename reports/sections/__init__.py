"""One function per report section: find the stage's artefacts, read them, return HTML.

Contract: ``build(ctx: Context) -> Section | None``. A section returns ``None`` when its
artefacts are not in the run (it is then listed as "not run" in the manifest, never faked),
and raises on malformed artefacts (listed as failed, with the error). Sections read what the
stages wrote and draw figures from saved arrays; they never recompute a stage's result.
"""

from __future__ import annotations

import json
import logging
import os
import stat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from reports import html as H
from reports.provenance import (
    UNKNOWN,
    Provenance,
    from_manifest,
    merge,
    of_paths,
    read_manifest,
    recorded_inputs,
)

log = logging.getLogger(__name__)

FIGURE_DIR = "report_figures"
_SKIP_DIRS = {FIGURE_DIR, ".git", "__pycache__"}
#: the largest JSON artefact a report opens (a stage's JSON summaries are kilobytes; a link to
#: /dev/zero or a runaway file must not be read whole)
MAX_JSON_BYTES = 64 << 20
STAGE_JSON = "stage.json"  # toolkit.stages' record of a stage output (config, inputs)


class ArtefactError(ValueError):
    """An artefact the report refuses to open (not a regular file, or too large)."""


def regular_file(path: str | os.PathLike, max_bytes: int | None = None) -> os.stat_result:
    """`path`'s stat after following links, if it is a regular file (no FIFO, device or socket)
    of at most `max_bytes`; raises :class:`ArtefactError` otherwise. Never opens the file."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ArtefactError(f"{path}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ArtefactError(f"{path}: not a regular file (a FIFO, device or socket is never read)")
    if max_bytes is not None and st.st_size > max_bytes:
        raise ArtefactError(f"{path}: {st.st_size:,} bytes, more than the {max_bytes:,} a report artefact may have")
    return st


@dataclass
class Section:
    id: str
    title: str
    html: str
    figures: list[Path] = field(default_factory=list)
    artefacts: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    provenance: Provenance | None = None  # of the data this section shows (set by the report builder)
    inputs: list[Path] = field(default_factory=list)  # input files behind the artefacts, when recorded
    views3d: list[str] = field(default_factory=list)  # interactive views (HTML only; reports.view3d)


@dataclass
class Context:
    """Where a section looks for artefacts and writes its own figures."""

    run_dir: Path
    out_dir: Path  # folder of report.html (figure paths are relative to it)
    fig_dir: Path
    max_render_points: int = 400_000
    provenance: Provenance = UNKNOWN  # of the run's data (cover page); sections refine their own
    run_inputs: list[Path] = field(default_factory=list)  # run.json's inputs, when there is one
    skipped: list[dict] = field(default_factory=list)  # files refused (not regular)
    _files: list[Path] | None = None

    def files(self) -> list[Path]:
        """Regular files of the run folder (FIFOs, devices and dangling links are skipped and
        recorded in `skipped`, never opened)."""
        if self._files is None:
            found = []
            for root, dirs, names in os.walk(self.run_dir):
                dirs[:] = sorted(d for d in dirs if d not in _SKIP_DIRS and not d.startswith("."))
                for n in sorted(names):
                    if n.startswith("."):
                        continue
                    p = Path(root) / n
                    try:
                        regular_file(p)
                    except ArtefactError as exc:
                        log.warning("report: skipping %s", exc)
                        self.skipped.append({"path": str(p), "reason": str(exc)})
                        continue
                    found.append(p)
            self._files = found
        return self._files

    @property
    def simulated(self) -> bool:
        return self.provenance.simulated

    @property
    def this_run(self) -> str:
        """How the run's own numbers are labelled beside the paper's: ``this run (simulated)``."""
        return {"simulated": "this run (simulated)", "real": "this run (real data)",
                "mixed": "this run (simulated and real data)"}.get(self.provenance.origin,
                                                                   "this run (data of unrecorded origin)")

    def stage_record(self, folder: Path) -> dict:
        """The ``stage.json`` a stage wrote into `folder` ({} when there is none)."""
        p = Path(folder) / STAGE_JSON
        if not p.is_file():
            return {}
        try:
            d = read_json(p)
        except (ArtefactError, ValueError, OSError):
            return {}
        return d if isinstance(d, dict) else {}

    def stage_inputs(self, folder: Path) -> dict[str, Path]:
        """{label: path} of the inputs the stage in `folder` recorded (``stage.json``)."""
        return recorded_inputs(self.stage_record(folder))

    def provenance_of(self, folders: list[Path], inputs: list[Path] | None = None) -> Provenance:
        """Origin of what a section shows: the manifests of its recorded inputs (stage.json, or
        `inputs`) and the simulator manifests copied beside its artefacts; the run's when
        neither is there."""
        paths = list(inputs or [])
        copies = []
        for folder in folders:
            paths += list(self.stage_inputs(folder).values())
            for m in sorted(Path(folder).glob("*manifest*.json")):
                d = read_manifest(m) if m.name != "report_manifest.json" else None
                if d is not None:
                    copies.append(from_manifest(m, d))
        if not paths and not copies:
            return self.provenance
        within = (self.run_dir, self.provenance)
        return merge(([of_paths(paths, within)] if paths else []) + copies)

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


def read_json(path: Path, max_bytes: int = MAX_JSON_BYTES) -> dict:
    """A JSON artefact, opened only when it is a regular file of at most `max_bytes`."""
    regular_file(path, max_bytes)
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
