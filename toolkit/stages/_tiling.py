"""Options every tiled evaluation stage shares (c2c, dem): tile size and the Dask scheduler.

One definition of the two fields, of their command-line form and of the rule that decides
whether a run goes tile by tile (`toolkit.evaluation.tiles.wants_tiles`).
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, Field

from toolkit.stages._base import PositiveFinite, fmt_number


class TilingOptions(BaseModel):
    """``tile_m`` and ``scheduler`` (mixed into a stage config)."""

    tile_m: PositiveFinite | None = Field(
        None, description="Evaluate tile by tile with tiles of this side (m): same numbers, bounded memory "
                          "(default: tiles only for clouds over 30 M points, or with a scheduler).")
    scheduler: str | None = Field(None, description="Dask scheduler address for the tiles (tcp://host:8786; default "
                                                    "$DASK_SCHEDULER_ADDRESS, else this machine's cores).")

    def tiling_args(self) -> list[str]:
        """The two options as command-line arguments (only those that are set)."""
        args: list[str] = []
        if self.tile_m is not None:
            args += ["--tile-m", fmt_number(self.tile_m)]
        if self.scheduler is not None:
            args += ["--scheduler", self.scheduler]
        return args

    def tiles_for(self, *clouds: Path) -> bool:
        """Tile by tile: asked for, or a cloud too big for memory."""
        from toolkit.evaluation.tiles import wants_tiles  # heavy (Dask, SciPy): only when a run asks

        return wants_tiles(self.tile_m, self.scheduler, *clouds)
