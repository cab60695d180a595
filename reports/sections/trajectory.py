"""Trajectory-error section: APE/RPE (evo) statistics and plots saved by the evaluation.

Artefacts: JSON files named ``ape*.json``, ``rpe*.json`` or ``trajectory*.json`` (not the
mapping's ``graph.json``) and the figures beside them.
"""

from __future__ import annotations

from reports.sections import Context, Section
from reports.sections.generic import json_sections


def build(ctx: Context) -> Section | None:
    paths = [p for p in ctx.find(suffix=".json")
             if p.name.startswith(("ape", "rpe", "trajectory")) and p.name != "graph.json"]
    return json_sections(ctx, "trajectory", paths, caption="Trajectory errors against the reference (evo)")
