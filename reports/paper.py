"""Values printed in the paper (Będkowski & Pełka, Sensors 2023). References only.

Nothing here is ever shown as a result of a run: the report prints these beside the run's
own numbers, labelled "paper".
"""

from __future__ import annotations

PAPER = "Będkowski & Pełka, Sensors 2023"

# Table 1: feature -> (mu_tls, sigma_tls, mu_livox, sigma_livox, distance to observation), metres.
TABLE1: dict[str, tuple[float, float, float, float, float | None]] = {
    "A": (0.0, 0.0028, 0.023, 0.028, 55.0),
    "B": (0.0, 0.0019, 0.007, 0.021, 6.0),
    "C": (0.0, 0.0030, 0.026, 0.009, 4.0),
    "D": (0.0, 0.0052, 0.026, 0.009, 4.0),
    "E": (0.0, 0.0015, 0.009, 0.024, 16.0),
    "F": (0.0, 0.0030, 0.004, 0.027, 35.0),
    "cumulative": (0.0, 0.0034, 0.009, 0.016, None),
}

# Statements of the text, quoted as references beside the run's own measurements.
CLAIMS = {
    "c2c": "majority of distances to the VLP-16 below 10 cm (Figs. 12 and 18)",
    "dem": "major discrepancies to the DEM around 30 cm; effective range more than 100 m (Figs. 19-21)",
    "fov": "38.4° × 360° field of view (Livox Mid-40 38.4° circular, swept by the mirror)",
}
