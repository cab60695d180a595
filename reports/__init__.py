"""Report building: the paper's tables and figures as HTML and PDF, from a run's artefacts.

A report is built from a RUN_DIR of artefacts written by the stages (JSON/CSV/Parquet/PNG/PLY);
nothing a stage computed is recomputed here. Each stage contributes one section
(:mod:`reports.sections`): a small function that finds its artefacts, reads them and returns
HTML plus the figures it references; a section whose artefacts are missing is omitted and
listed as "not run" in the manifest.

- :func:`reports.build.build_report` — RUN_DIR → ``report.html`` + ``report.pdf`` + ``report_manifest.json``
- :mod:`reports.provenance` — where the data came from (simulated with seed/config, or real), from
  the datasets' manifests; every page, section header and caption of the report says it
- :mod:`reports.figures` — matplotlib figures (own Agg canvas, no pyplot) saved atomically as PNG
- :mod:`reports.render3d` — PyVista off-screen renders of clouds (coloured by height or distance)
- :mod:`reports.view3d` — interactive, offline 3-D views in the HTML (plotly.js inline)
- :mod:`reports.manifest` — versions, configuration, input hashes, timings
- :mod:`reports.paper` — the paper's printed values, used only as labelled references
"""
