"""GDAL (through rasterio) and MineLoop agree on GeoTIFF elevation models.

  check_geotiff.py survey SHIPPED EXPORTED OUT
      SHIPPED is a map with a PNG DEM (sim-server/maps/haul-road-short),
      EXPORTED the same mine written by `mineloop scene export --dem-format
      geotiff`. Checks that GDAL places EXPORTED/dem.tif where SHIPPED's
      manifest places its PNG, with the same heights; then writes OUT, the
      same mine as a survey would arrive: heights in Int32 centimetres,
      tiled, Deflate with a horizontal predictor, pixel-is-point, a no-data
      value and a hole of no data in the north-west corner, and a manifest
      that leaves the placement to the GeoTIFF.

  check_geotiff.py utm SHIPPED OUT
      Writes OUT, SHIPPED as a survey in UTM zone 50 S (EPSG:32750), 500 km
      east and 7000 km north of SHIPPED's origin: a float32 GeoTIFF with
      GDAL's CRS keys and the regions saved with their "crs", as ogr2ogr
      writes them.

  check_geotiff.py compare SHIPPED REEXPORTED
      REEXPORTED is OUT's scenario exported again by MineLoop (as a PNG map).
      Checks that MineLoop read the survey's heights where they lie, and
      filled the hole with the lowest height of the rest.
"""

import json
import shutil
import sys
import tomllib
import warnings
from pathlib import Path

import numpy as np
import rasterio
from rasterio.errors import NotGeoreferencedWarning
from rasterio.transform import Affine

HOLE = 4  # pixels a side of the block of no data
EAST, NORTH = 500_000.0, 7_000_000.0  # where the UTM survey's origin lies
NODATA = -999999


def png_map(map_dir: Path):
    """The manifest's [dem] table and the heights of a PNG map (row 0 north)."""
    dem = tomllib.loads((map_dir / "map.toml").read_text())["dem"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(map_dir / dem["file"]) as src:
            v = src.read(1).astype(np.float64)
    return dem, dem["height_offset_m"] + v * dem["height_scale_m"]


def edges(dem, rows: int):
    """The affine transform of a PNG map's grid, as GDAL states it."""
    res = dem["resolution_m"]
    west = dem["west_m"] - res / 2
    north = dem["south_m"] + (rows - 1) * res + res / 2
    return Affine(res, 0.0, west, 0.0, -res, north)


def survey_map(shipped: Path, out: Path, what: str, suffix: str, dem_lines: str) -> str:
    """Writes OUT's manifest (SHIPPED's, its DEM `survey.tif` with `dem_lines`
    added, its name with `-suffix`) and copies SHIPPED's scenario; returns the
    regions file's name, for the caller to write."""
    manifest = tomllib.loads((shipped / "map.toml").read_text())
    regions = manifest["regions"]["file"]
    (out / "map.toml").write_text(
        f"# The haul-road-short map as a survey arrives: {what}.\n"
        'format = "mineloop-map/1"\n'
        f'name = "{manifest["name"]}-{suffix}"\n'
        f'traffic_side = "{manifest["traffic_side"]}"\n'
        f"berm_height_m = {manifest['berm_height_m']}\n"
        '\n[dem]\nfile = "survey.tif"\n'
        f"{dem_lines}"
        f'\n[regions]\nfile = "{regions}"\n'
    )
    shutil.copy(shipped / "scenario.toml", out / "scenario.toml")
    return regions


def survey(shipped: Path, exported: Path, out: Path) -> None:
    dem, h = png_map(shipped)
    rows, cols = h.shape
    want = edges(dem, rows)
    with rasterio.open(exported / "dem.tif") as src:
        assert src.count == 1 and src.dtypes[0] == "float32", (src.count, src.dtypes)
        assert (src.width, src.height) == (cols, rows), (src.width, src.height)
        assert src.transform.almost_equals(want, 1e-9), (src.transform, want)
        t = src.read(1).astype(np.float64)
    err = np.abs(t - h).max()
    assert err <= 0.0051, f"heights differ by up to {err} m"
    print(
        f"GDAL reads dem.tif: {cols} x {rows} pixels of {want.a} m, "
        f"west edge {want.c}, north edge {want.f}, heights within {err * 100:.2f} cm of the PNG"
    )

    cm = np.round(h * 100).astype(np.int32)
    cm[:HOLE, :HOLE] = NODATA
    out.mkdir(parents=True, exist_ok=True)
    profile = dict(
        driver="GTiff",
        width=cols,
        height=rows,
        count=1,
        dtype="int32",
        transform=want,
        nodata=NODATA,
        tiled=True,
        blockxsize=256,
        blockysize=256,
        compress="deflate",
        predictor=2,
    )
    with rasterio.open(out / "survey.tif", "w", **profile) as dst:
        dst.update_tags(AREA_OR_POINT="Point")
        dst.write(cm, 1)
    with rasterio.open(out / "survey.tif") as src:
        assert src.tags().get("AREA_OR_POINT") == "Point", src.tags()
        assert src.transform.almost_equals(want, 1e-9), (src.transform, want)
        assert src.profile.get("tiled") and src.nodata == NODATA, src.profile
    regions = survey_map(
        shipped,
        out,
        "a GDAL GeoTIFF in centimetres",
        "survey",
        "height_scale_m = 0.01\n",
    )
    shutil.copy(shipped / regions, out / regions)
    print(f"wrote the survey: {out / 'survey.tif'}, {HOLE * HOLE} pixels without data")


def shifted(c, dx: float, dy: float):
    """GeoJSON coordinates (a position or nested lists of them) moved by (dx, dy)."""
    if c and isinstance(c[0], (int, float)):
        return [c[0] + dx, c[1] + dy, *c[2:]]
    return [shifted(p, dx, dy) for p in c]


def utm(shipped: Path, out: Path) -> None:
    dem, h = png_map(shipped)
    rows, cols = h.shape
    t = edges(dem, rows)
    far = Affine(t.a, 0.0, t.c + EAST, 0.0, t.e, t.f + NORTH)
    out.mkdir(parents=True, exist_ok=True)
    profile = dict(
        driver="GTiff",
        width=cols,
        height=rows,
        count=1,
        dtype="float32",
        transform=far,
        crs="EPSG:32750",
        compress="deflate",
    )
    with rasterio.open(out / "survey.tif", "w", **profile) as dst:
        dst.write(h.astype(np.float32), 1)
    with rasterio.open(out / "survey.tif") as src:
        assert src.crs.to_epsg() == 32750, src.crs
    regions = survey_map(shipped, out, "in UTM zone 50 S", "utm", "")
    geo = json.loads((shipped / regions).read_text())
    for f in geo["features"]:
        f["geometry"]["coordinates"] = shifted(f["geometry"]["coordinates"], EAST, NORTH)
    geo["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32750"}}
    (out / regions).write_text(json.dumps(geo))
    print(f"wrote the survey in EPSG:32750 at {far.c:.1f} E, {far.f:.1f} N: {out / 'survey.tif'}")


def compare(shipped: Path, again: Path) -> None:
    dem, h = png_map(shipped)
    dem2, h2 = png_map(again)
    assert h.shape == h2.shape, (h.shape, h2.shape)
    for k in ("west_m", "south_m", "resolution_m"):
        assert abs(dem[k] - dem2[k]) < 1e-6, (k, dem[k], dem2[k])
    hole = np.zeros(h.shape, bool)
    hole[:HOLE, :HOLE] = True
    err = np.abs(h2 - h)[~hole].max()
    assert err <= 0.0051, f"heights differ by up to {err} m"
    lowest = h[~hole].min()
    fill = np.abs(h2[hole] - lowest).max()
    assert fill <= 0.0051, f"the hole is {h2[hole]}, not the lowest height {lowest}"
    print(
        f"MineLoop read the survey where it lies: heights within {err * 100:.2f} cm, "
        f"the hole filled with the lowest height ({lowest:.2f} m)"
    )


if __name__ == "__main__":
    cmd, *args = sys.argv[1:]
    if cmd == "survey":
        survey(*map(Path, args))
    elif cmd == "utm":
        utm(*map(Path, args))
    elif cmd == "compare":
        compare(*map(Path, args))
    else:
        sys.exit(f"unknown command {cmd!r}: survey, utm or compare")
