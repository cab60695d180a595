"""The paper's evaluation (Table 1, Fig. 4, 12, 16–22) as result objects that save themselves.

Each evaluation is a plain function over arrays returning a dataclass that carries its table,
statistics and arrays, with ``result.save(outdir)`` writing CSV/JSON/Parquet and PNG + SVG
figures, so reports and the CLI never recompute:

- :mod:`planes` — planar features against a reference (Table 1, Fig. 4)
- :mod:`c2c` — cloud-to-cloud distances, CloudCompare-style (Fig. 12, 16, 18)
- :mod:`dem` — cloud-to-DEM vertical differences, cross sections, gap filling (Fig. 19–22)
- :mod:`trajectory` — APE/RPE through evo
- :mod:`coverage` — angular coverage of the field of view against integration time
"""
