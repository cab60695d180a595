"""Build ``report.html``, ``report.pdf`` and ``report_manifest.json`` from a RUN_DIR.

    result = build_report("reports_out")       # every section whose artefacts are present

The HTML references figures by paths relative to its own folder (the stages' PNGs where they
are, the report's own figures in ``report_figures/``), so the run folder can be moved or
archived whole. The PDF is rendered by WeasyPrint from the same HTML.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from reports import html as H
from reports.manifest import build_manifest
from reports.provenance import (
    Provenance,
    dataset_provenance,
    from_manifest,
    merge,
    of_paths,
    read_manifest,
    recorded_inputs,
)
from reports.sections import FIGURE_DIR, STAGE_JSON, ArtefactError, Context, Section, read_json, registry
from reports.view3d import plotly_script
from toolkit.io.atomic import atomic_path, write_json_atomic, write_text_atomic

log = logging.getLogger(__name__)

RUN_LOG = "run.json"
MANIFEST = "report_manifest.json"


@dataclass
class ReportResult:
    html: Path
    pdf: Path | None
    manifest: Path
    sections: list[Section] = field(default_factory=list)
    not_run: list[dict] = field(default_factory=list)
    seconds: float = 0.0


def _env():
    import jinja2

    return jinja2.Environment(loader=jinja2.PackageLoader("reports", "templates"),
                              autoescape=jinja2.select_autoescape(["html"]), trim_blocks=True,
                              lstrip_blocks=True)


def _manifest_html(m: dict) -> str:
    parts = [H.table(["package", "version"], list(m["versions"].items()), caption="Versions")]
    if m.get("source_revision"):
        parts.append(H.note(f"Source revision: {m['source_revision']}"))
    if m.get("command"):
        parts.append(H.note(f"Command: {m['command']}"))
    if m.get("configuration"):
        parts.append(H.kv_table(H.flatten(m["configuration"]), caption="Configuration"))
    if m.get("stages"):
        parts.append(H.table(["stage", "status", "seconds", "message"],
                             [[s.get("name"), s.get("status"), s.get("seconds"), s.get("message") or ""]
                              for s in m["stages"]], caption="Stages and timings"))
    parts.append(H.note(f"Report built in {m['timings_s']['report']:.2f} s."))
    if m["not_run"]:
        parts.append(H.table(["section", "reason"], [[n["title"], n["reason"]] for n in m["not_run"]],
                             caption="Sections not run (no artefacts in this run)"))
    for key, cap in (("inputs", "Inputs"), ("artefacts", "Artefacts read by the report")):
        if m.get(key):
            parts.append(H.table(["file", "bytes", "sha256"],
                                 [[e["path"], e["bytes"], e.get("sha256", "(too large to hash)")[:16]]
                                  for e in m[key]], caption=cap + " (sha256, first 16 hex digits)",
                                 cls="data files"))
    return "".join(parts)


def run_provenance(run_dir: Path, run_log: dict, ctx: Context) -> Provenance:
    """Origin of a run's data: the manifests of its dataset (run.json ``configuration.data`` and
    supplements), else of its recorded inputs (run.json ``inputs``, the stages' ``stage.json``),
    plus simulator manifests copied into the run."""
    conf = run_log.get("configuration") or {}
    parts: list[Provenance] = []

    def here(p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else run_dir / q

    for d in [conf.get("data"), *(conf.get("simulated_supplements") or [])]:
        if isinstance(d, str) and here(d).is_dir():
            parts.append(dataset_provenance(here(d)))
    inputs = list(ctx.run_inputs)
    for rec in ctx.find(name=STAGE_JSON) + ctx.find(suffix="." + STAGE_JSON):
        try:
            inputs += recorded_inputs(read_json(rec)).values()
        except (ArtefactError, ValueError, OSError):
            continue
    if inputs and not parts:
        parts.append(of_paths(inputs))
    for m in ctx.find(suffix="manifest.json"):
        d = read_manifest(m) if m.name != MANIFEST else None
        if d is not None:
            parts.append(from_manifest(m, d))
    return merge(parts)


def _label_section(sec: Section) -> None:
    """Say on the section's figures what data they show (every caption, the alt text too)."""
    tag = sec.provenance.short()  # set by build_report before; "data of unrecorded origin" when unknown
    sec.html = sec.html.replace("<figcaption>", f'<figcaption><span class="prov">[{H.esc(tag)}]</span> ')


def _reasons_from_log(run_log: dict, sec_id: str) -> str | None:
    msgs = [f"{s['name']}: {s.get('status')}{' — ' + s['message'] if s.get('message') else ''}"
            for s in run_log.get("stages", []) if sec_id in (s.get("sections") or [])
            and s.get("status") != "ok"]
    return "; ".join(msgs) or None


def build_report(run_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None, pdf: bool = True,
                 title: str = "mirrorlidar report", max_render_points: int = 400_000) -> ReportResult:
    """Build the report of the artefacts under `run_dir` into `out_dir` (default: `run_dir`)."""
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: not a folder")
    out_dir = Path(out_dir) if out_dir is not None else run_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    fig_dir = out_dir / FIGURE_DIR
    run_log = read_json(run_dir / RUN_LOG) if (run_dir / RUN_LOG).is_file() else {}
    ctx = Context(run_dir=run_dir, out_dir=out_dir, fig_dir=fig_dir, max_render_points=max_render_points)
    ctx.run_inputs = [Path(p) if Path(p).is_absolute() else run_dir / p
                      for p in run_log.get("inputs") or [] if isinstance(p, str)]
    ctx.provenance = run_provenance(run_dir, run_log, ctx)
    sections: list[Section] = []
    not_run: list[dict] = []
    for sec_id, sec_title, fn in registry():
        ts = time.perf_counter()
        try:
            sec = fn(ctx)
        except Exception as exc:  # a malformed artefact: say so, do not invent the section
            log.exception("section %s failed", sec_id)
            not_run.append({"id": sec_id, "title": sec_title, "reason": f"failed: {type(exc).__name__}: {exc}"})
            continue
        if sec is None:
            reason = _reasons_from_log(run_log, sec_id) or "no artefacts found"
            not_run.append({"id": sec_id, "title": sec_title, "reason": reason})
            continue
        sec.id, sec.title = sec_id, sec.title or sec_title
        if sec.provenance is None:
            folders = sorted({Path(a).parent for a in sec.artefacts})
            sec.provenance = ctx.provenance_of(folders, sec.inputs)
        _label_section(sec)
        sec.notes.append(f"built in {time.perf_counter() - ts:.2f} s")
        sections.append(sec)
    artefacts = [a for s in sections for a in s.artefacts]
    sec_summary = [{"id": s.id, "title": s.title, "figures": [ctx.rel(f) for f in s.figures],
                    "artefacts": [ctx.rel(a) for a in s.artefacts], "notes": s.notes,
                    "provenance": s.provenance.to_dict() if s.provenance else None} for s in sections]
    html_path = out_dir / "report.html"
    pdf_path = out_dir / "report.pdf" if pdf else None
    manifest_path = out_dir / MANIFEST
    # The manifest's timing covers everything up to the PDF; the PDF time is added afterwards.
    manifest = build_manifest(run_dir, sec_summary, not_run, artefacts, run_log, time.perf_counter() - t0)
    manifest["provenance"] = ctx.provenance.to_dict()
    if ctx.skipped:
        manifest["skipped_files"] = ctx.skipped
    conf = run_log.get("configuration") or {}
    data_note = f"Dataset: {conf['data']}." if conf.get("data") else ""
    if conf.get("simulated_supplements"):
        data_note += " Simulated for this run because the dataset lacks them: " + ", ".join(
            conf["simulated_supplements"]) + "."
    views = "".join(v for s in sections for v in s.views3d)
    page = _env().get_template("report.html").render(
        head_script=plotly_script() if views else "", views3d=views,
        title=title, created=manifest["created_utc"], run_dir=str(run_dir), sections=sections, data_note=data_note,
        provenance=ctx.provenance, not_run=not_run, manifest_html=_manifest_html(manifest), css=_css())
    write_text_atomic(html_path, page)
    if pdf_path is not None:
        tp = time.perf_counter()
        render_pdf(html_path, pdf_path)
        manifest["timings_s"]["pdf"] = round(time.perf_counter() - tp, 3)
    manifest["timings_s"]["report_total"] = round(time.perf_counter() - t0, 3)
    write_json_atomic(manifest_path, manifest)
    return ReportResult(html_path, pdf_path, manifest_path, sections, not_run, time.perf_counter() - t0)


def _css() -> str:
    from importlib import resources

    return resources.files("reports").joinpath("templates/report.css").read_text(encoding="utf-8")


def render_pdf(html_path: str | os.PathLike, pdf_path: str | os.PathLike) -> Path:
    """Render the HTML file to PDF with WeasyPrint (images resolved relative to the HTML)."""
    import weasyprint

    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    logging.getLogger("fontTools").setLevel(logging.ERROR)
    html_path = Path(html_path)
    with atomic_path(pdf_path) as tmp:
        weasyprint.HTML(filename=str(html_path), base_url=str(html_path.parent.resolve()) + "/").write_pdf(str(tmp))
    return Path(pdf_path)
