"""Report building: the paper's tables and figures as HTML and PDF, from a run's artefacts.

A report is built from a RUN_DIR of artefacts written by the stages (JSON/CSV/Parquet/PNG/PLY);
nothing a stage computed is recomputed here. Each stage contributes one section
(:mod:`reports.sections`): a small function that finds its artefacts, reads them and returns
HTML plus the figures it references; a section whose artefacts are missing is omitted and
listed as "not run" in the manifest.

- :func:`reports.build.build_report` — RUN_DIR → ``report.html`` + ``report.pdf`` + ``report_manifest.json``
- :mod:`reports.figures` — matplotlib (Agg) figures saved atomically as PNG, blank-figure check
- :mod:`reports.render3d` — PyVista off-screen renders of clouds (coloured by height or distance)
- :mod:`reports.manifest` — versions, configuration, input hashes, timings
- :mod:`reports.paper` — the paper's printed values, used only as labelled references
"""
