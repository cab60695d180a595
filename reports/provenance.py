"""Where a report's data came from: simulated (generator, seed, configuration) or real (source).

The origin is read from the datasets' own ``manifest.json`` (written by
:func:`toolkit.sim.dataset.write_manifest` for every simulated part: ``generator``, ``seed``,
``kind``, ``parameters``; a real dataset's manifest says ``"origin": "real"`` and its
``source``). It is never guessed from file names: a dataset without a manifest has origin
``unknown``, and the report says so rather than implying real data.

The report labels the cover, every section header and every figure caption with the origin of
the data they show (:meth:`Provenance.short`), and ``run.json`` / ``report_manifest.json``
record :meth:`Provenance.to_dict`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

MANIFEST = "manifest.json"
SIMULATORS = ("mirrorlidar simulate",)  # manifest "generator" values that mean simulated data
_MAX_MANIFEST_BYTES = 4 << 20
_MAX_UP = 4  # folders above a file searched for its dataset's manifest


@dataclass(frozen=True)
class Provenance:
    """Origin of one dataset (or of several, merged): ``simulated``, ``real`` or ``unknown``."""

    origin: str
    sources: tuple[str, ...] = ()  # dataset folders (their manifests) or real sources
    seeds: tuple[int, ...] = ()
    kinds: tuple[str, ...] = ()
    generator: str | None = None
    unrecorded: int = 0  # inputs beside these whose origin no manifest records

    @property
    def simulated(self) -> bool:
        return self.origin == "simulated"

    def short(self) -> str:
        """A few words for headers and captions: ``simulated data (seed 0)`` / ``real data`` / ..."""
        if self.origin == "simulated":
            seeds = ", ".join(str(s) for s in self.seeds)
            extra = "; some inputs of unrecorded origin" if self.unrecorded else ""
            return f"simulated data (mirrorlidar simulate{', seed ' + seeds if seeds else ''}{extra})"
        if self.origin == "real":
            return "real data"
        if self.origin == "mixed":
            return "simulated and real data"
        return "data of unrecorded origin"

    def long(self) -> str:
        """One sentence for the cover page."""
        if self.origin == "simulated":
            parts = ", ".join(self.kinds) or "dataset"
            more = f" and {len(self.sources) - 1} more" if len(self.sources) > 1 else ""
            return (f"{'The datasets' if self.unrecorded else 'Every dataset'} of this run "
                    f"{'with a manifest are' if self.unrecorded else 'is'} SIMULATED by "
                    f"{self.generator or 'mirrorlidar simulate'} ({parts}; seed "
                    f"{', '.join(str(s) for s in self.seeds) or '?'}; manifest {self.sources[0] if self.sources else '?'}"
                    f"{more}). Its numbers grade the toolkit against known truth; they are not measurements of "
                    "the real rig.")
        if self.origin == "real":
            return f"Real recordings: {', '.join(self.sources) or 'source not recorded'}."
        if self.origin == "mixed":
            return (f"This run mixes simulated and real data ({', '.join(self.sources)}); each section says "
                    "which it shows.")
        return ("The origin of the data is not recorded (no dataset manifest.json was found next to the "
                "inputs): the numbers may come from simulated or from real data.")

    def to_dict(self) -> dict:
        return {"origin": self.origin, "simulated": self.simulated, "sources": list(self.sources),
                "seeds": list(self.seeds), "kinds": list(self.kinds), "generator": self.generator,
                "inputs_of_unrecorded_origin": self.unrecorded, "label": self.short()}


UNKNOWN = Provenance("unknown")


def read_manifest(path: str | os.PathLike) -> dict | None:
    """A dataset manifest's content, or None when `path` is not a small regular JSON file."""
    p = Path(path)
    try:
        if not p.is_file() or p.stat().st_size > _MAX_MANIFEST_BYTES:
            return None
        with open(p, encoding="utf-8") as fh:
            d = json.load(fh)
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) and ("generator" in d or "origin" in d) else None


def from_manifest(path: str | os.PathLike, d: dict | None = None) -> Provenance:
    """The provenance one manifest states."""
    d = d if d is not None else read_manifest(path)
    if d is None:
        return UNKNOWN
    gen = d.get("generator")
    seed = d.get("seed")
    kind = d.get("kind")
    if d.get("origin") == "simulated" or (isinstance(gen, str) and gen.startswith(SIMULATORS)):
        return Provenance("simulated", (str(path),), (seed,) if isinstance(seed, int) else (),
                          (kind,) if isinstance(kind, str) else (), gen if isinstance(gen, str) else None)
    if d.get("origin") == "real":
        src = d.get("source")
        return Provenance("real", (str(src) if src else str(path),), kinds=(kind,) if isinstance(kind, str) else ())
    return UNKNOWN


def manifest_above(path: str | os.PathLike, levels: int = _MAX_UP) -> Path | None:
    """The nearest dataset manifest in the folder of `path` (or `path` itself, a folder) and up
    to `levels` folders above it."""
    p = Path(path)
    here = p if p.is_dir() else p.parent
    for _ in range(levels + 1):
        cand = here / MANIFEST
        if read_manifest(cand) is not None:
            return cand
        if here.parent == here:
            break
        here = here.parent
    return None


def merge(items: Iterable[Provenance]) -> Provenance:
    """One provenance for several: simulated only when every known part is, ``mixed`` when
    simulated and real meet, ``unknown`` when nothing is known."""
    items = [p for p in items]
    known = [p for p in items if p.origin != "unknown"]
    if not known:
        return UNKNOWN
    origins = {p.origin for p in known}
    origin = origins.pop() if len(origins) == 1 else "mixed"
    unrecorded = sum(p.unrecorded for p in known) + sum(1 for p in items if p.origin == "unknown")

    def uniq(xs):
        out = []
        for x in xs:
            if x not in out:
                out.append(x)
        return tuple(out)

    gens = uniq(p.generator for p in known if p.generator)
    return Provenance(origin, uniq(s for p in known for s in p.sources), uniq(s for p in known for s in p.seeds),
                      uniq(k for p in known for k in p.kinds), gens[0] if gens else None, unrecorded=unrecorded)


def recorded_inputs(record: object) -> dict[str, Path]:
    """{label: path} of the inputs a stage record names (``stage.json`` as toolkit.stages writes
    it: ``"inputs": {label: {"path": ..., "sha256": ...}}``); {} for anything else."""
    inputs = record.get("inputs") if isinstance(record, dict) else None
    if not isinstance(inputs, dict):
        return {}
    return {str(label): Path(e["path"]) for label, e in inputs.items()
            if isinstance(e, dict) and isinstance(e.get("path"), str)}


def _stage_inputs(path: Path) -> list[Path] | None:
    """Inputs recorded by the stage that wrote `path` (``STEM.stage.json`` beside a file, or
    ``stage.json`` in its folder), None when no stage record is there."""
    for rec in (path.with_name(f"{path.stem}.stage.json"), path.parent / "stage.json"):
        try:
            if not rec.is_file() or rec.stat().st_size > _MAX_MANIFEST_BYTES:
                continue
            with open(rec, encoding="utf-8") as fh:
                d = json.load(fh)
        except (OSError, ValueError):
            continue
        if isinstance(d, dict) and isinstance(d.get("inputs"), dict):
            return list(recorded_inputs(d).values())
    return None


def of_paths(paths: Iterable[str | os.PathLike], within: tuple[Path, Provenance] | None = None,
             depth: int = 6) -> Provenance:
    """Provenance of the inputs `paths`: each input's nearest dataset manifest (see
    :func:`manifest_above`); an input a stage made (it has a ``stage.json``) has the provenance
    of that stage's inputs, followed back up to `depth` stages; an input inside the folder of
    `within` = (folder, provenance) — a product of the same run — has that run's provenance."""
    found: dict[Path, Provenance] = {}
    derived: list[Provenance] = []
    unknown = False
    base = within[0].resolve() if within is not None else None
    for p in paths:
        p = Path(p)
        if base is not None and (p.resolve() == base or base in p.resolve().parents):
            derived.append(within[1])
            continue
        m = manifest_above(p)
        if m is not None:
            m = m.resolve()
            if m not in found:
                found[m] = from_manifest(m)
            continue
        upstream = _stage_inputs(p) if depth > 0 else None
        if upstream:
            derived.append(of_paths(upstream, within, depth - 1))
        else:
            unknown = True
    return merge(list(found.values()) + derived + ([UNKNOWN] if unknown else []))


def dataset_provenance(folder: str | os.PathLike) -> Provenance:
    """Provenance of a dataset folder: its own manifest, else (a folder of parts) the merged
    manifests of its immediate sub-folders."""
    folder = Path(folder)
    own = folder / MANIFEST
    d = read_manifest(own)
    if d is not None:
        prov = from_manifest(own, d)
        if prov.origin != "unknown":
            parts = [from_manifest(p) for p in sorted(folder.glob(f"*/{MANIFEST}"))]
            return merge([prov, *[q for q in parts if q.origin != "unknown"]])
    parts = [from_manifest(p, d) for p in sorted(folder.glob(f"*/{MANIFEST}")) if (d := read_manifest(p)) is not None]
    return merge(parts) if parts else UNKNOWN
