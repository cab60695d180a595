"""mirrorlidar toolkit: the numerical core of the Livox Mid-40 + spinning-mirror rig.

Sub-packages follow the pipeline (DESIGN.md §1): `io` (formats), `sync` (PPS repair, encoder
angles), `geometry` (SE(3), Tait-Bryan, planes, the mirror model), `calibration`, `unwarp`,
`mapping`, `evaluation` and `sim` (the rig simulator). Nothing here prints or imports the CLI.
"""

__version__ = "0.1.0"
