"""The rig's design constants, defined once (issue 15 item 5).

The encoder resolution and the nominal mirror of the Livox Mid-40 + spinning-mirror rig. Every
module, test and benchmark imports them from here; a rig that differs passes its own values
through the configs (`counts_per_rev`, the calibration's mirror plane).
"""

from __future__ import annotations

COUNTS_PER_REV = 15200
"""Encoder counts per mirror revolution (the rig's incremental encoder after quadrature)."""

NOMINAL_TILT_DEG = 52.5
"""Design tilt of the mirror plane against the rotation axis, degrees (paper, Sec. 2)."""

NOMINAL_DISTANCE_M = 0.15
"""Design distance from the Livox origin to the mirror plane along the axis, metres."""

__all__ = ["COUNTS_PER_REV", "NOMINAL_DISTANCE_M", "NOMINAL_TILT_DEG"]
