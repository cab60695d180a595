"""Assemble benchmarks/RESULTS.md from the per-stage files in benchmarks/results/.

RESULTS.md opens with three parts derived from those files, never typed in here:
1. a summary of every issue target, met or not met, as the results files state it;
2. "Where we are behind a peer, and why": each file's ``### Behind a peer, and why`` list, every
   target not met, and what files without such a list say about their peers;
3. the conditions of each measurement (when, load average, speed probe),
followed by every results file in full. ``--committed`` reads each results file as committed at git
HEAD instead of the working tree.

How a results file states its targets (benchmarks/_common.py writes this form):
a ``### Targets`` table ``| issue | target | measured | status |`` with status met / **not met** /
measured, and optionally a ``### Behind a peer, and why`` bullet list. Files written another way
(their owners' own format) are read leniently: every sentence, bullet or table cell that states a
target with "met" / "not met" becomes a row, quoted as written. Targets only asserted by the test
suite are listed with the test that asserts them (`make test`, not re-run by `make bench`).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

HERE = Path(__file__).parent
ROOT = HERE.parent
ORDER = ["sim", "sync", "sync_memory", "project", "calibration", "c2c", "scale", "registration", "mapping",
         "mapping_recovery", "imm_graph", "report"]
# Issue of the targets in files that do not say so themselves.
STAGE_ISSUE = {"sim": 3, "sync": 4, "sync_memory": 10, "project": 2, "calibration": 5, "c2c": 7, "mapping": 6,
               "report": 8, "mapping_recovery": 16, "imm_graph": 16, "scale": 20}
# Targets of issues 2–7 that the test suite asserts (graded against truth) and no benchmark re-measures.
IN_TESTS = [
    (2, "`mirrorlidar project` on a ray-traced log returns the true points, RMS < 0.1 mm",
     "tests/cli/test_project.py::test_project_returns_true_points_in_order"),
    (2, "physical model against an independent ray tracer to 1e-9 m",
     "tests/geometry/test_mirror.py::test_physical_model_inverts_ray_tracer"),
    (3, "Livox pattern KS ≤ 0.08 and maximum within 0.7° of the real Mid-40",
     "tests/sim/test_livox.py::test_pattern_matches_real_mid40"),
    (4, "0 whole-second errors, time RMS < 10 µs, angle RMS ≤ 0.01°, p99 ≤ 0.03°, no duplicates, ≥ 99.5 % kept "
        "(200 RPM, ripple, drift, overtaking, 0.3 % drops, 0.1 % duplicates)",
     "tests/sync/test_pipeline.py::test_done_when_criteria_on_synthetic_capture"),
    (5, "validation RMS ≤ 2 mm / p95 ≤ 4 mm, station positions within 3 mm",
     "tests/calibration/test_sim_experiment.py::test_validation_logs_project_within_2mm_of_truth"),
    (6, "APE and map-to-truth on a shortened NPP run",
     "tests/mapping/test_pipeline.py::test_trajectory_accuracy_against_truth"),
    (7, "C2C mean and std equal CloudCompare's to 1e-5 m",
     "tests/evaluation/test_c2c.py::test_equals_cloudcompare_cli"),
    (7, "plane statistics equal an independent PCA to 1e-6 m",
     "tests/evaluation/test_planes.py::test_equals_independent_pca_and_truth"),
]

HEADER = """# Benchmark results

Each section below is written by `benchmarks/bench_<stage>.py` (run them all with `make bench`) on
the machine it names, with the peer measured in the same run. Figures are medians of ≥ 5 runs
with their min–max unless a section says otherwise. The machine has 2 cores and is shared with
other jobs: every section records the load average (and, where written by `benchmarks/_common.py`,
a fixed NumPy speed probe) while it ran. This page's first three parts are assembled by
`benchmarks/collect.py` from the sections themselves.
"""

VERDICT_WORD = re.compile(r"\bmet\b", re.IGNORECASE)


def status_of(text: str) -> str:
    """'met', '**not met**', 'met / **not met** (see text)' or 'measured' from a sentence or a cell."""
    plain = text.replace("*", "")
    has_not = bool(re.search(r"\bnot met\b", plain, re.IGNORECASE))
    has_met = bool(re.search(r"(?<!not )\bmet\b", plain, re.IGNORECASE))
    if has_not and has_met:
        return "met / **not met** (see text)"
    if has_not:
        return "**not met**"
    if has_met:
        return "met"
    return "measured"


def sections(text: str) -> dict[str, list[str]]:
    """Lines under each ``###`` heading ('' for the part before the first)."""
    out: dict[str, list[str]] = {"": []}
    key = ""
    for line in text.splitlines():
        if line.startswith("### "):
            key = line[4:].strip()
            out[key] = []
        else:
            out[key].append(line)
    return out


def table_rows(lines: list[str]) -> list[list[str]]:
    rows = []
    for line in lines:
        if line.startswith("|") and not re.match(r"^\|[\s\-|:]+\|$", line):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def units(lines: list[str], bullets: bool = False) -> list:
    """Logical text units: a bullet with its continuation lines, or a paragraph (tables and headings
    skipped); with `bullets`, (is_bullet, text) pairs."""
    out: list = []
    cur: list[str] = []
    kind = [False]

    def flush():
        if cur:
            out.append((kind[0], " ".join(x.strip() for x in cur)))
            cur.clear()

    for line in lines:
        if not line.strip() or line.startswith(("|", "#")):
            flush()
        elif line.lstrip().startswith("- ") and not line.startswith("  "):
            flush()
            kind[0] = True
            cur.append(line.strip()[2:])
        else:
            if not cur:
                kind[0] = False
            cur.append(line)
    flush()
    return out if bullets else [t for _, t in out]


def sentences(unit: str) -> list[str]:
    return [s.strip() for s in re.split(r"(?<=[.;])\s+(?=[A-Z])", unit) if s.strip()]


def read(path: Path, committed: bool) -> str:
    """The file's text, or with `committed` its text at git HEAD (so a commit of RESULTS.md does not
    carry another engineer's uncommitted results)."""
    if committed:
        import subprocess

        rel = path.resolve().relative_to(ROOT.resolve()).as_posix()
        r = subprocess.run(["git", "show", f"HEAD:{rel}"], cwd=ROOT, capture_output=True, text=True)
        if r.returncode == 0:
            return r.stdout
    return path.read_text(encoding="utf-8")


def parse(path: Path, committed: bool = False) -> dict:
    text = read(path, committed)
    secs = sections(text)
    info = {"stage": path.stem, "title": next((ln[3:] for ln in text.splitlines() if ln.startswith("## ")),
                                              next((ln[2:] for ln in text.splitlines() if ln.startswith("# ")),
                                                   path.stem)),
            "text": text, "targets": [], "behind": [], "peers": [], "lenient": False}
    m = re.search(r"^Measured: (.+?)\s*$", text, re.MULTILINE)
    stamps = list(dict.fromkeys(re.findall(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2} UTC", text)))
    info["measured"] = m.group(1) if m else ", ".join(stamps)
    if m and len(stamps) > 1:
        info["measured"] += " (sections added: " + ", ".join(x for x in stamps if x != m.group(1)) + ")"
    m = re.search(r"^(Load average \(1/5/15 min\).*?)(?:\. \*\*|\.?$)", text, re.MULTILINE)
    info["load"] = m.group(1).strip() if m else lenient_load(text)
    m = re.search(r"at start ([\d.]+)/[\d.]+/[\d.]+, at end ([\d.]+)/", info["load"])
    info["load_short"] = f"{m.group(1)} → {m.group(2)}" if m else "in the file's text"
    if "Targets" in secs:
        for row in table_rows(secs["Targets"])[1:]:
            if len(row) >= 4 and row[0].startswith("#"):
                info["targets"].append((int(row[0][1:]), row[1], row[2], row[3]))
    else:
        info["lenient"] = True
        info["targets"] = lenient_targets(path.stem, secs)
    behind = next((v for k, v in secs.items() if k.lower().startswith("behind a peer")), None)
    if behind is not None:
        info["behind"] = [t for is_bullet, t in units(behind, bullets=True) if is_bullet]
    else:  # what the file says about its peers, quoted
        for lines in secs.values():
            for u in units(lines):
                if re.match(r"(peer|ratio)\b", u, re.IGNORECASE) or "peer:" in u.lower():
                    info["peers"].append(u)
    return info


def lenient_load(text: str) -> str:
    """Load averages a file mentions in its own words, or in a 'load' table column."""
    found = re.findall(r"\bload(?: average| avg)?(?: of)?\s*(?:≈|~)?\s*\d+(?:\.\d+)?(?:[–-]\d+(?:\.\d+)?)?(?!\d|\.\d|×)",
                       text, re.IGNORECASE)
    for lines in sections(text).values():
        rows = table_rows(lines)
        if rows:
            for j, h in enumerate(rows[0]):
                if h.lower().startswith("load"):
                    found.append(f"{h} column: " + ", ".join(r[j] for r in rows[1:] if j < len(r)))
    found = list(dict.fromkeys(f.strip() for f in found))
    return "; ".join(found) + " (as the file states it)" if found else "not recorded"


def lenient_targets(stage: str, secs: dict[str, list[str]]) -> list[tuple[int, str, str, str]]:
    """Targets stated in prose, bullets or a 'target' table column, quoted as written."""
    issue = STAGE_ISSUE.get(stage, 0)
    found = []
    for lines in secs.values():
        under_targets, issue_here = False, issue
        for is_bullet, u in units(lines, bullets=True):
            m = re.match(r"targets?\s*\(issue (\d+)\)", u, re.IGNORECASE)
            if m:
                issue_here = int(m.group(1))
                under_targets = True
                continue
            under_targets = under_targets and is_bullet
            if under_targets or re.search(r"\btarget", u, re.IGNORECASE):
                for s in (sentences(u) if not under_targets else [u]):
                    if VERDICT_WORD.search(s.replace("*", "")):
                        found.append((issue_here if under_targets else issue, s, "(as stated)", status_of(s)))
        rows = table_rows(lines)
        if rows:
            head = rows[0]
            for j, h in enumerate(head):
                if "target" in h.lower():
                    for row in rows[1:]:
                        if j < len(row) and VERDICT_WORD.search(row[j].replace("*", "")):
                            measured = "; ".join(f"{head[i]} {row[i]}" for i in range(len(row)) if i != j)
                            found.append((issue, f"{h} ({head[0]} {row[0]})", measured, status_of(row[j])))
    return found


def summary(infos: list[dict]) -> str:
    rows = []
    for info in infos:
        for issue, target, measured, st in info["targets"]:
            rows.append((issue, target, measured, st, info["stage"], info["load_short"]))
    covered = {r[0] for r in rows}
    lines = ["## Issue targets at a glance", "",
             "Every target a results file states, as it states it (lenient rows, from files in their owners' "
             "format, quote the sentence), with the 1-minute load average at the start → end of the run that "
             "measured it (2 cores: above 2, wall times are inflated). Then the targets the test suite asserts.", "",
             "| issue | target | measured | status | load | results file |", "|---|---|---|---|---|---|"]
    for issue, target, measured, st, stage, load in sorted(rows, key=lambda r: (r[0], ORDER.index(r[4])
                                                                          if r[4] in ORDER else 99)):
        lines.append(f"| #{issue} | {target} | {measured} | {st} | {load} | [{stage}](results/{stage}.md) |")
    lines += ["", "Asserted by the test suite (`make test`; graded against truth, not re-run by `make bench`):", "",
              "| issue | target | test |", "|---|---|---|"]
    for issue, target, test in IN_TESTS:
        exists = (ROOT / test.split("::")[0]).exists()
        lines.append(f"| #{issue} | {target} | `{test}`" + ("" if exists else " (**test file missing**)") + " |")
    missing = sorted({2, 3, 4, 5, 6, 7} - covered)
    if missing:
        lines += ["", "No results file states a target of issue(s) " + ", ".join(f"#{i}" for i in missing) + "."]
    n_not = sum("not met" in r[3] for r in rows)
    lines += ["", f"{len(rows)} stated targets: {sum(r[3] == 'met' for r in rows)} met, {n_not} not met or "
              f"met only in part, {sum(r[3] == 'measured' for r in rows)} measured without a threshold."]
    return "\n".join(lines)


def behind(infos: list[dict]) -> str:
    lines = ["## Where we are behind a peer, and why", ""]
    for info in infos:
        for b in info["behind"]:
            stage = info["stage"]
            lines.append(f"- **{stage}**{b[len(stage):]}" if b.startswith(stage) else f"- **{stage}** — {b}")
    not_met = [(info["stage"], t) for info in infos for t in info["targets"] if "not met" in t[3]]
    if not_met:
        lines += ["", "Targets not met (from the summary above):", ""]
        for stage, (issue, target, measured, st) in not_met:
            if measured == "(as stated)":
                lines.append(f"- **{stage}** (#{issue}) — {target}")
            else:
                lines.append(f"- **{stage}** (#{issue}) — {target}: {measured} — {st}")
    quoted = [(info["stage"], p) for info in infos for p in info["peers"]]
    if quoted:
        lines += ["", "What the files without a 'behind' list say about their peers (quoted):", ""]
        lines += [f"- **{stage}** — {p}" for stage, p in quoted]
    return "\n".join(lines)


def conditions(infos: list[dict]) -> str:
    lines = ["## Measurement conditions", "",
             "| results file | measured | load average and speed probe |", "|---|---|---|"]
    for info in infos:
        load = info["load"]
        lines.append(f"| [{info['stage']}](results/{info['stage']}.md) | {info['measured'] or '—'} | {load} |")
    lines += ["", "Load above 2 (the core count) means other jobs competed for the cores; wall times then run "
              "long, and on this VM CPU seconds grow too (compare the speed probe, a fixed NumPy workload)."]
    return "\n".join(lines)


def main() -> None:
    files = sorted((HERE / "results").glob("*.md"),
                   key=lambda p: (ORDER.index(p.stem) if p.stem in ORDER else 99, p.stem))
    committed = "--committed" in sys.argv[1:]
    infos = [parse(p, committed) for p in files]
    parts = [HEADER, summary(infos), behind(infos), conditions(infos), "# Results by stage"]
    parts += [_demote(info["text"]).strip() for info in infos]
    (HERE / "RESULTS.md").write_text("\n\n".join(parts) + "\n", encoding="utf-8")
    print(f"RESULTS.md from {len(files)} result files")


def _demote(text: str) -> str:
    """A results file's top '#' heading becomes '##' so every stage sits under 'Results by stage'."""
    return re.sub(r"^# ", "## ", text, count=1, flags=re.MULTILINE)


if __name__ == "__main__":
    main()
