"""Shared body for sections whose artefacts are JSON summaries plus the stage's own figures."""

from __future__ import annotations

from pathlib import Path

from reports import html as H
from reports.sections import Context, Section, read_json, stage_figures


def json_summary(ctx: Context, sec: Section, path: Path, caption: str = "", max_rows: int = 60) -> str:
    d = read_json(path)
    sec.artefacts.append(path)
    rows = H.flatten(d)
    extra = ""
    if len(rows) > max_rows:
        extra = H.note(f"{len(rows) - max_rows} more entries in {ctx.rel(path)}")
        rows = rows[:max_rows]
    return (f"<h3>{H.esc(ctx.rel(path))}</h3>" + H.kv_table(rows, caption=caption) + extra)


def json_sections(ctx: Context, sec_id: str, paths: list[Path], caption: str = "") -> Section | None:
    if not paths:
        return None
    sec = Section(sec_id, "", "")
    parts = []
    done_dirs: set[Path] = set()
    for p in paths:
        parts.append(json_summary(ctx, sec, p, caption))
        if p.parent not in done_dirs:
            parts.append(stage_figures(ctx, p.parent, sec))
            done_dirs.add(p.parent)
    sec.html = "".join(parts)
    return sec
