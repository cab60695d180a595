"""Small HTML builders for sections: tables, figures, notes (escaped; numbers formatted)."""

from __future__ import annotations

import html
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from toolkit.evaluation.stats import fixed


def esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def fmt(value: object, digits: int = 4) -> str:
    """A number for humans: fixed significant digits, NaN/None as an en dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:d}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "–"
        if value != 0 and (abs(value) >= 1e6 or abs(value) < 1e-4):
            return f"{value:.{digits - 1}e}"
        text = f"{value:.{digits}g}"
        return text[1:] if text.startswith("-") and float(text) == 0 else text
    return str(value)


def mm(value: float | None, digits: int = 1) -> str:
    """Metres shown in millimetres."""
    if value is None or not isinstance(value, int | float) or not math.isfinite(value):
        return "–"
    return f"{fixed(value * 1000, digits)} mm"


def cm(value: float | None, digits: int = 1) -> str:
    if value is None or not isinstance(value, int | float) or not math.isfinite(value):
        return "–"
    return f"{fixed(value * 100, digits)} cm"


def pct(share: float | None, digits: int = 1) -> str:
    """A share (0–1) as a percentage."""
    if share is None or not isinstance(share, int | float) or not math.isfinite(share):
        return "–"
    return f"{fixed(share * 100, digits)} %"


def table(header: Sequence[str], rows: Iterable[Sequence[object]], caption: str = "",
          cls: str = "data") -> str:
    """An HTML table; cells that are already strings are escaped, numbers formatted."""
    out = [f'<table class="{esc(cls)}">']
    if caption:
        out.append(f"<caption>{esc(caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr></thead><tbody>")
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{esc(c) if isinstance(c, str) else esc(fmt(c))}</td>"
                                    for c in row) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def kv_table(items: Iterable[tuple[str, object]], caption: str = "") -> str:
    return table(("quantity", "value"), items, caption=caption, cls="kv")


def flatten(obj: object, prefix: str = "", max_list: int = 8) -> list[tuple[str, object]]:
    """Nested dict/list → (dotted key, scalar) rows; long lists are summarised."""
    rows: list[tuple[str, object]] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            rows += flatten(v, f"{prefix}.{k}" if prefix else str(k), max_list)
    elif isinstance(obj, list | tuple):
        if len(obj) <= max_list and all(not isinstance(v, dict | list) for v in obj):
            rows.append((prefix, ", ".join(fmt(v) for v in obj)))
        elif len(obj) <= max_list:
            for i, v in enumerate(obj):
                rows += flatten(v, f"{prefix}[{i}]", max_list)
        else:
            rows.append((prefix, f"[{len(obj)} entries]"))
    else:
        rows.append((prefix, obj))
    return rows


def figure(path: str | os.PathLike, base: str | os.PathLike, caption: str, cls: str = "") -> str:
    """<figure> referencing `path` relative to the report's folder `base`."""
    rel = Path(os.path.relpath(Path(path).resolve(), Path(base).resolve())).as_posix()
    return (f'<figure class="{esc(cls)}"><img src="{esc(rel)}" alt="{esc(caption)}">'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


def note(text: str, cls: str = "note") -> str:
    return f'<p class="{esc(cls)}">{esc(text)}</p>'


PAPER_LABEL = "paper (real data)"


def reference(text: str, this_run: str | None = None, run_label: str = "this run") -> str:
    """A labelled reference to the paper's printed values (measured there on real data),
    optionally with what this run measured for the same quantity beside it, under `run_label`
    (e.g. ``this run (simulated)``)."""
    out = f'<p class="reference"><span class="label">{PAPER_LABEL}</span> {esc(text)}'
    if this_run:
        out += f'<br><span class="label run">{esc(run_label)}</span> {esc(this_run)}'
    return out + "</p>"


def warning(text: str) -> str:
    return f'<p class="warning">{esc(text)}</p>'
