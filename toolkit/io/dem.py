"""Digital elevation models: GeoTIFF and Esri ASCII grid read/write through rasterio.

A :class:`DEM` holds heights as float64 with NaN where the file has nodata, the affine
transform of the raster (GeoTIFF pixel-is-area: the transform maps the corner of a cell, cell
centres are at +0.5), and the CRS (a :class:`pyproj.CRS`, or None when the file has none).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)

DEM_EXTENSIONS = (".tif", ".tiff", ".asc")


@dataclass
class DEM:
    """Heights `z` (rows, cols) float64, NaN = nodata; `transform` an ``affine.Affine``.

    A window of a larger raster (`read_dem_window`) keeps the full raster's `transform` and
    `full_shape`, and `offset` (row, col) of its first cell in it; a whole DEM has offset (0, 0).
    """

    z: np.ndarray
    transform: object
    crs: object | None = None  # pyproj.CRS
    offset: tuple[int, int] = (0, 0)
    full_shape: tuple[int, int] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.z.shape

    @property
    def cell_size(self) -> tuple[float, float]:
        """Cell size (x, y) in CRS units (absolute values)."""
        t = self.transform
        return float(np.hypot(t.a, t.d)), float(np.hypot(t.b, t.e))

    def fractional_index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (row, col) of points relative to cell *centres* (centre of cell (0,0) is (0,0))."""
        inv = ~self.transform
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        col = inv.a * x + inv.b * y + inv.c
        row = inv.d * x + inv.e * y + inv.f
        return row - 0.5, col - 0.5

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """World x, y of every cell centre (of this window, for a window), each (rows, cols)."""
        r, c = np.mgrid[0 : self.z.shape[0], 0 : self.z.shape[1]]
        t = self.transform
        cc, rr = c + 0.5 + self.offset[1], r + 0.5 + self.offset[0]
        return t.a * cc + t.b * rr + t.c, t.d * cc + t.e * rr + t.f

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the raster's (or window's) outer cell edges."""
        return self._edge_bounds(self.offset, self.z.shape)

    def full_bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the whole raster's outer cell edges, also for a window or
        a header (`read_dem_header`, no cells read)."""
        return self._edge_bounds((0, 0), self.full_shape or self.z.shape)

    def _edge_bounds(self, first: tuple[int, int], shape: tuple[int, int]) -> tuple[float, float, float, float]:
        t = self.transform
        (r0, c0), (h, w) = first, shape
        cs = np.array([c0, c0 + w, c0, c0 + w])
        rs = np.array([r0, r0, r0 + h, r0 + h])
        xs = cs * t.a + rs * t.b + t.c
        ys = cs * t.d + rs * t.e + t.f
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())


def _dem_path(path: str | os.PathLike) -> Path:
    """`path` as a Path, or InputError when it is not an existing file of a DEM extension."""
    p = Path(path)
    if p.suffix.lower() not in DEM_EXTENSIONS:
        raise InputError(f"{p}: unknown DEM extension {p.suffix!r} (known: {' '.join(DEM_EXTENSIONS)})")
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    return p


def _crs(ds):
    """The raster's CRS as a :class:`pyproj.CRS`, None when the file has none."""
    from pyproj import CRS

    return CRS.from_wkt(ds.crs.to_wkt()) if ds.crs is not None else None


def _heights(raw: np.ma.MaskedArray) -> np.ndarray:
    """A band read with ``masked=True`` as float64 heights, NaN for nodata and non-finite cells."""
    z = np.asarray(raw.filled(np.nan) if np.ma.is_masked(raw) else raw.data, dtype=np.float64)
    z[~np.isfinite(z)] = np.nan
    return z


def read_dem(path: str | os.PathLike, band: int = 1) -> DEM:
    """Read one band of a GeoTIFF or ASC grid; nodata (and non-finite) cells become NaN."""
    import rasterio

    p = _dem_path(path)
    try:
        # AAIGRID_DATATYPE: read text grids as float64, not GDAL's default float32.
        with rasterio.Env(AAIGRID_DATATYPE="Float64"), rasterio.open(p) as ds:
            if band < 1 or band > ds.count:
                raise InputError(f"{p}: band {band} requested, file has {ds.count}")
            raw = ds.read(band, masked=True)
            transform = ds.transform
            crs = _crs(ds)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(f"{p}: not a readable raster ({str(exc).splitlines()[0]})") from None
    z = _heights(raw)
    check_grid(p, transform, z.shape)
    if not np.isfinite(z).any():
        raise InputError(f"{p}: every one of the {z.size} DEM cells is nodata")
    return DEM(z=z, transform=transform, crs=crs)


def check_grid(path: Path, transform, shape: tuple[int, int]) -> None:
    """A usable raster grid: at least 2 x 2 cells and an invertible, finite affine transform
    (a zero cell size makes every point's cell index infinite)."""
    if transform.is_identity:
        log.warning("%s: no georeferencing (identity transform); using pixel coordinates", path)
    if shape[0] < 2 or shape[1] < 2:
        raise InputError(f"{path}: DEM must have at least 2 x 2 cells, has {shape[0]} x {shape[1]}")
    coeffs = np.array(transform[:6], dtype=float)
    det = transform.a * transform.e - transform.b * transform.d
    if not np.all(np.isfinite(coeffs)) or not (np.isfinite(det) and abs(det) > 0):
        raise InputError(f"{path}: DEM cell size is zero or not finite (geotransform {tuple(coeffs.tolist())})")


def read_dem_header(path: str | os.PathLike) -> DEM:
    """A DEM's grid and CRS without its cells (``z`` empty, ``full_shape`` the raster's)."""
    import rasterio

    p = _dem_path(path)
    try:
        with rasterio.open(p) as ds:
            t, shape = ds.transform, (ds.height, ds.width)
            crs = _crs(ds)
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(f"{p}: not a readable raster ({str(exc).splitlines()[0]})") from None
    check_grid(p, t, shape)
    return DEM(z=np.empty((0, 0)), transform=t, crs=crs, full_shape=shape)


def read_dem_window(path: str | os.PathLike, bounds: tuple[float, float, float, float], band: int = 1) -> DEM:
    """The cells of a GeoTIFF/ASC grid that cover `bounds` (xmin, ymin, xmax, ymax in the
    DEM's CRS) plus one cell all round, read with a rasterio window so a large DEM is never
    loaded whole. The result keeps the *full* raster's transform and shape and records the
    window's offset, so bilinear interpolation on it is bit-identical to the whole DEM's."""
    import rasterio
    from rasterio.windows import Window

    p = Path(path)
    with rasterio.Env(AAIGRID_DATATYPE="Float64"), rasterio.open(p) as ds:
        t = ds.transform
        inv = ~t
        xs = np.array([bounds[0], bounds[2], bounds[0], bounds[2]], dtype=float)
        ys = np.array([bounds[1], bounds[1], bounds[3], bounds[3]], dtype=float)
        cols = inv.a * xs + inv.b * ys + inv.c
        rows = inv.d * xs + inv.e * ys + inv.f
        r0 = int(np.clip(np.floor(rows.min()) - 1, 0, ds.height))
        r1 = int(np.clip(np.ceil(rows.max()) + 1, 0, ds.height))
        c0 = int(np.clip(np.floor(cols.min()) - 1, 0, ds.width))
        c1 = int(np.clip(np.ceil(cols.max()) + 1, 0, ds.width))
        raw = ds.read(band, window=Window(c0, r0, max(c1 - c0, 0), max(r1 - r0, 0)), masked=True)
        crs = _crs(ds)
        full = (ds.height, ds.width)
    z = _heights(raw)
    return DEM(z=z, transform=t, crs=crs, offset=(r0, c0), full_shape=full)


def write_dem(path: str | os.PathLike, dem: DEM, nodata: float = -9999.0, dtype: str = "float32") -> Path:
    """Write a DEM atomically as GeoTIFF (.tif, deflate) or Esri ASCII grid (.asc); NaN -> `nodata`."""
    import rasterio
    from rasterio.crs import CRS as RioCRS

    p = Path(path)
    ext = p.suffix.lower()
    if ext not in DEM_EXTENSIONS:
        raise InputError(f"{p}: unknown DEM extension {p.suffix!r} (known: {' '.join(DEM_EXTENSIONS)})")
    z = np.where(np.isfinite(dem.z), dem.z, nodata).astype(dtype)
    profile = {"driver": "AAIGrid" if ext == ".asc" else "GTiff", "width": z.shape[1], "height": z.shape[0],
               "count": 1, "dtype": dtype, "nodata": nodata, "transform": dem.transform}
    if dem.crs is not None:
        profile["crs"] = RioCRS.from_wkt(dem.crs.to_wkt())
    if ext != ".asc":
        profile["compress"] = "deflate"
    else:  # keep the full precision of the dtype in the text grid
        profile["significant_digits"] = 17 if np.dtype(dtype).itemsize == 8 else 9
    with atomic_path(p) as tmp:
        with rasterio.open(tmp, "w", **profile) as ds:
            ds.write(z, 1)
        if ext == ".asc":  # GDAL writes a .prj (and .aux.xml) beside the temporary name
            for side in tmp.parent.glob(tmp.stem + ".*"):
                if side != tmp:
                    side.replace(p.parent / (p.stem + side.name[len(tmp.stem):]))
    return p
