"""Coverage section: angular coverage of the field of view against integration time, ranges.

Artefacts: JSON files whose name starts with ``coverage`` and the figures beside them.
"""

from __future__ import annotations

from reports import html as H
from reports.paper import CLAIMS
from reports.sections import Context, Section
from reports.sections.generic import json_sections


def build(ctx: Context) -> Section | None:
    paths = [p for p in ctx.find(suffix=".json") if p.name.startswith("coverage")]
    sec = json_sections(ctx, "coverage", paths, caption="Coverage and range statistics (this run)")
    if sec is not None:
        sec.html += H.reference(CLAIMS["fov"])
    return sec
