"""The trajectory type now lives in `toolkit.geometry.trajectory` (one type for the toolkit).

Kept so ``from toolkit.unwarp.trajectory import Trajectory`` keeps working; new code imports
``toolkit.geometry.Trajectory`` (or ``toolkit.geometry.trajectory``).
"""

from toolkit.geometry.trajectory import Trajectory

__all__ = ["Trajectory"]
