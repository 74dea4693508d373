"""Maps as they come from the field, through a real ``surfplan serve``.

Run ``python bench/field.py > bench/results/field.txt`` from the repository root (it
needs the ``bench`` extra: matplotlib for the real DEM, potpourri3d for the heat
method).  One run prints:

- ``jacksboro``: the DEM matplotlib ships (``jacksboro_fault_dem.npz``, SRTM, 3
  arc-second cells, 344 x 403) written as an EPSG:4326 GeoTIFF, warped to UTM 16N (its
  own zone) and to UTM 14N (two zones off, 2 % off-scale there: the service reprojects
  it to 16N); each imported, routes asked in lon/lat, compared with the same routes on
  an independent metric build (every cell centre projected with pyproj, uploaded as
  scattered ``points`` in UTM 16N metres); the geometry checked to be lon/lat;
- ``survey``: a generated 5000 x 5000, 0.2 m UTM 33N GeoTIFF (smooth relief plus 3 cm
  noise), imported with ``max_error`` 0.1: import time, the server's peak resident
  memory, a 5 x 20 plan with a 10 s limit, routes against the same routes on a
  full-resolution 1001 x 1001 crop;
- ``sweep``: vertices, build time and distance change against the full grid for
  ``max_error`` in {0.02, 0.05, 0.1, 0.25} m on the survey crop and {1, 2, 5} m on the
  Jacksboro DEM, beside the heat method (potpourri3d) and the traditional Dijkstra
  (``method=dijkstra``) on the full grid.

The machine may be shared: the load average is printed before and after.
"""

from __future__ import annotations

import importlib.util
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import rasterio
from numpy.typing import NDArray
from pyproj import Transformer
from rasterio.transform import Affine
from rasterio.warp import Resampling, calculate_default_transform, reproject


def _server_class() -> Any:
    """The tests' real-server helper, loaded from its file (``tests/`` is no package)."""
    path = Path(__file__).resolve().parent.parent / "tests" / "server_process.py"
    spec = importlib.util.spec_from_file_location("server_process", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.Server


Server = _server_class()
TIMEOUT = httpx.Timeout(900.0)


def peak_mb(pid: int) -> float:
    """The peak resident memory (VmHWM) of a process, MiB."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def import_file(client: httpx.Client, path: Path, options: dict[str, Any]
                ) -> tuple[httpx.Response, float]:
    began = time.perf_counter()
    with open(path, "rb") as f:
        r = client.post("/v1/maps/import", files={"file": (path.name, f)},
                        data={"options": json.dumps(options)}, timeout=TIMEOUT)
    return r, time.perf_counter() - began


def route(client: httpx.Client, map_id: str, a: list[float], b: list[float],
          **extra: Any) -> dict[str, Any]:
    r = client.post(f"/v1/maps/{map_id}/route", json={"from": a, "to": b, **extra},
                    timeout=TIMEOUT)
    r.raise_for_status()
    answer: dict[str, Any] = r.json()
    return answer


# -- Jacksboro ----------------------------------------------------------------------------

def jacksboro() -> tuple[NDArray[np.int16], Affine]:
    """The DEM (row 0 north) and its EPSG:4326 geotransform (the file's bounds are cell
    edges; its ``ymin`` and ``ymax`` are swapped)."""
    from matplotlib import cbook

    dem = cbook.get_sample_data("jacksboro_fault_dem.npz")
    north = max(float(dem["ymin"]), float(dem["ymax"]))
    return (np.asarray(dem["elevation"], dtype=np.int16),
            Affine(float(dem["dx"]), 0.0, float(dem["xmin"]), 0.0, -float(dem["dy"]), north))


def write_tif(path: Path, z: NDArray[Any], transform: Affine, crs: str,
              nodata: float | None = None) -> None:
    with rasterio.open(path, "w", driver="GTiff", width=z.shape[1], height=z.shape[0],
                       count=1, dtype=z.dtype, crs=crs, transform=transform, nodata=nodata,
                       tiled=z.shape[0] > 512, compress="deflate") as ds:
        ds.write(z, 1)


def warped(z: NDArray[np.int16], transform: Affine, crs: str) -> tuple[NDArray[Any], Affine]:
    """The DEM warped (bilinear) from EPSG:4326 to ``crs`` at about its own cell size."""
    rows, cols = z.shape
    west, north = transform.c, transform.f
    east, south = west + cols * transform.a, north + rows * transform.e
    dst, width, height = calculate_default_transform("EPSG:4326", crs, cols, rows, west,
                                                     south, east, north)
    out = np.full((height, width), -32768.0, dtype=np.float32)
    reproject(z.astype(np.float32), out, src_transform=transform, src_crs="EPSG:4326",
              dst_transform=dst, dst_crs=crs, resampling=Resampling.bilinear,
              src_nodata=-32768.0, dst_nodata=-32768.0)
    return out, dst


def lonlat_pairs(transform: Affine, shape: tuple[int, int], count: int, seed: int
                 ) -> list[tuple[list[float], list[float]]]:
    """Seeded pairs of lon/lat points in the middle 80 % of the DEM, at least a third of
    its width apart."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    west, north = transform.c, transform.f
    width, height = cols * transform.a, rows * -transform.e
    out: list[tuple[list[float], list[float]]] = []
    while len(out) < count:
        a, b = rng.uniform(0.1, 0.9, 2), rng.uniform(0.1, 0.9, 2)
        if np.hypot(*(a - b)) < 0.33:
            continue
        out.append(([west + a[0] * width, north - a[1] * height],
                    [west + b[0] * width, north - b[1] * height]))
    return out


def run_jacksboro(client: httpx.Client, tmp: Path, pairs_count: int = 8) -> dict[str, Any]:
    z, transform = jacksboro()
    rows, cols = z.shape
    geo = tmp / "jacksboro-4326.tif"
    write_tif(geo, z, transform, "EPSG:4326")
    files = {"EPSG:4326": geo}
    for crs in ("EPSG:32616", "EPSG:32614"):
        grid, dst = warped(z, transform, crs)
        files[crs] = tmp / f"jacksboro-{crs[5:]}.tif"
        write_tif(files[crs], grid, dst, crs, nodata=-32768.0)
    # the independent metric build: every cell centre projected with pyproj
    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32616", always_xy=True)
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    lon, lat = transform.c + cc * transform.a, transform.f + rr * transform.e
    x, y = to_utm.transform(lon.ravel(), lat.ravel())
    points = np.column_stack([x, y, z.ravel().astype(float)]).tolist()
    began = time.perf_counter()
    r = client.post("/v1/maps", json={"name": "jacksboro-points", "points": points},
                    timeout=TIMEOUT)
    r.raise_for_status()
    independent = r.json()["map_id"]
    points_s = time.perf_counter() - began
    pairs = lonlat_pairs(transform, (rows, cols), pairs_count, seed=7)
    reference = []
    for a, b in pairs:
        ua, ub = [list(to_utm.transform(*a)), list(to_utm.transform(*b))]
        reference.append(route(client, independent, ua, ub)["distance"])
    print("\n## Jacksboro DEM in lon/lat and in UTM\n")
    print(f"{rows} x {cols} cells of 3 arc-seconds; {pairs_count} routes asked with "
          "`crs: EPSG:4326` against the same routes on an independent metric build (every "
          f"cell centre projected with pyproj to UTM 16N and uploaded as `points`, "
          f"{points_s:.1f} s).\n")
    print("| file | status | import s | vertices | frame | worst distance vs independent | "
          "mean | geometry in lon/lat |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    ids: dict[str, str] = {}
    for crs, path in files.items():
        r, took = import_file(client, path, {"name": path.stem})
        meta = r.json()
        if r.status_code not in (200, 201):
            print(f"| {crs} | {r.status_code} {meta.get('code')} | {took:.1f} | | | | | |")
            continue
        ids[crs] = meta["map_id"]
        diffs, inside = [], True
        for (a, b), ref in zip(pairs, reference, strict=True):
            answer = route(client, meta["map_id"], a, b, crs="EPSG:4326")
            diffs.append(answer["distance"] / ref - 1.0)
            coords = np.array(answer["geometry"]["coordinates"])
            inside &= bool((coords[:, 0] > transform.c).all()
                           and (coords[:, 0] < transform.c + cols * transform.a).all()
                           and (coords[:, 1] < transform.f).all()
                           and (coords[:, 1] > transform.f + rows * transform.e).all())
            inside &= bool(np.allclose(coords[0, :2], a, atol=1e-9)
                           and np.allclose(coords[-1, :2], b, atol=1e-9))
        worst = max(diffs, key=abs)
        print(f"| {crs} | {r.status_code} | {took:.1f} | {meta['vertices']:,} | "
              f"{meta['crs']['frame']} | {100 * worst:+.3f} % | "
              f"{100 * float(np.mean(diffs)):+.3f} % | {'yes' if inside else 'NO'} |")
    return {"map_id": ids.get("EPSG:4326"), "path": geo, "pairs": pairs}


# -- the survey DEM ------------------------------------------------------------------------

SURVEY_N = 5000
SURVEY_CELL = 0.2
SURVEY_WEST, SURVEY_SOUTH = 500_000.0, 5_000_000.0


def survey_rows(lo: int, hi: int, seed: int = 11) -> NDArray[np.float32]:
    """Rows ``lo:hi`` (row 0 south) of the survey surface: smooth relief (a few metres over
    the kilometre) plus 3 cm of noise, float32 metres."""
    rng = np.random.default_rng([seed, lo])
    r, c = np.meshgrid(np.arange(lo, hi) * SURVEY_CELL, np.arange(SURVEY_N) * SURVEY_CELL,
                       indexing="ij")
    z = 5.0 * np.sin(c / 40.0) * np.cos(r / 55.0) + 0.02 * c + 2.0 * np.sin((c + r) / 130.0)
    return (z + rng.normal(0.0, 0.03, z.shape)).astype(np.float32)


def write_survey(path: Path) -> None:
    """The survey GeoTIFF, written by row blocks (north row first)."""
    from rasterio.windows import Window

    top = SURVEY_SOUTH + SURVEY_N * SURVEY_CELL
    with rasterio.open(path, "w", driver="GTiff", width=SURVEY_N, height=SURVEY_N, count=1,
                       dtype="float32", crs="EPSG:32633", tiled=True,
                       transform=Affine(SURVEY_CELL, 0, SURVEY_WEST, 0, -SURVEY_CELL, top)
                       ) as ds:
        for lo in range(0, SURVEY_N, 500):
            block = survey_rows(lo, lo + 500)[::-1]
            ds.write(block, 1, window=Window(0, SURVEY_N - lo - 500, SURVEY_N, 500))


def write_crop(path: Path, big: Path, size: int = 1001) -> tuple[float, float]:
    """The south-west ``size`` x ``size`` corner of the survey at full resolution;
    returns its (west, south) cell-edge corner."""
    from rasterio.windows import Window

    with rasterio.open(big) as ds:
        window = Window(0, SURVEY_N - size, size, size)
        z = ds.read(1, window=window)
        write_tif(path, z, ds.window_transform(window), "EPSG:32633")
    return SURVEY_WEST, SURVEY_SOUTH


def crop_pairs(count: int, seed: int, size: int = 1001) -> list[tuple[list[float], list[float]]]:
    rng = np.random.default_rng(seed)
    span = size * SURVEY_CELL
    out = []
    while len(out) < count:
        a, b = rng.uniform(0.05, 0.95, 2) * span, rng.uniform(0.05, 0.95, 2) * span
        if np.hypot(*(a - b)) > 0.4 * span:
            out.append(([SURVEY_WEST + a[0], SURVEY_SOUTH + a[1]],
                        [SURVEY_WEST + b[0], SURVEY_SOUTH + b[1]]))
    return out


def plan_body(map_id: str, seed: int, robots: int = 5, targets: int = 20) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    span = SURVEY_N * SURVEY_CELL
    corner = np.array([SURVEY_WEST, SURVEY_SOUTH])
    pts = rng.uniform(0.05 * span, 0.95 * span, (robots + targets, 2)) + corner
    return {"map_id": map_id, "time_limit_ms": 10_000, "geometry": True,
            "robots": [{"id": f"r{i}", "start": pts[i].tolist()} for i in range(robots)],
            "targets": [{"id": f"t{i}", "location": p.tolist()}
                        for i, p in enumerate(pts[robots:])]}


def run_survey(srv: Any, client: httpx.Client, tmp: Path) -> dict[str, Any]:
    big, crop = tmp / "survey.tif", tmp / "survey-crop.tif"
    write_survey(big)
    write_crop(crop, big)
    idle = peak_mb(srv.proc.pid)
    r, took = import_file(client, big, {"name": "survey", "max_error": 0.1})
    peak = peak_mb(srv.proc.pid)
    meta = r.json()
    print("\n## Survey DEM: 5000 x 5000 cells of 0.2 m (25M cells), UTM 33N, max_error 0.1\n")
    print(f"File {big.stat().st_size / 2**20:.0f} MiB (float32, deflate).\n")
    print("| step | status | seconds | target | figure |")
    print("| --- | --- | --- | --- | --- |")
    if r.status_code not in (200, 201):
        print(f"| import | {r.status_code} {meta.get('code')} | {took:.1f} | 90 | "
              f"{meta.get('message')} |")
        return {}
    print(f"| import | {r.status_code} | {took:.1f} | 90 | {meta['vertices']:,} vertices "
          f"({100 * meta['vertices'] / SURVEY_N ** 2:.1f} % of the cells), max_error "
          f"{meta['max_error']} |")
    print(f"| server peak resident memory after the import | | | 6144 MiB | {peak:,.0f} MiB "
          f"(idle {idle:,.0f}) |")
    map_id = meta["map_id"]
    pairs = crop_pairs(1, seed=3)
    began = time.perf_counter()
    route(client, map_id, *pairs[0])
    print(f"| first route (solver preparation) | 200 | {time.perf_counter() - began:.1f} | | |")
    began = time.perf_counter()
    p = client.post("/v1/plan", json=plan_body(map_id, seed=5), timeout=TIMEOUT)
    wall = time.perf_counter() - began
    answer = p.json()
    figure = (f"{answer['summary']['assigned']} assigned, total "
              f"{answer['summary']['total_distance']:.1f} m") if p.status_code == 200 \
        else f"{answer.get('code')}: {answer.get('message')}"
    print(f"| 5 x 20 plan, time_limit_ms 10000 | {p.status_code} | {wall:.1f} | 11 | {figure} |")
    print(f"| server peak resident memory at the end | | | 6144 MiB | "
          f"{peak_mb(srv.proc.pid):,.0f} MiB |")
    return {"map_id": map_id, "crop": crop}


def full_reference(client: httpx.Client, path: Path, pairs: list[Any], name: str
                   ) -> tuple[str, list[float], list[float], list[float], float, int]:
    """The full-resolution map of ``path``: id, exact and Dijkstra distances of ``pairs``,
    heat-method distances, build time and vertices."""
    r, took = import_file(client, path, {"name": name})
    r.raise_for_status()
    meta = r.json()
    extra = {"crs": "EPSG:4326"} if meta["crs"] and meta["crs"]["source"] == "EPSG:4326" \
        else {}
    exact = [route(client, meta["map_id"], a, b, **extra)["distance"] for a, b in pairs]
    dijkstra = [route(client, meta["map_id"], a, b, method="dijkstra", **extra)["distance"]
                for a, b in pairs]
    heat = heat_distances(client, meta["map_id"], pairs, extra)
    return meta["map_id"], exact, dijkstra, heat, took, meta["vertices"]


def heat_distances(client: httpx.Client, map_id: str, pairs: list[Any],
                   extra: dict[str, str]) -> list[float]:
    """Heat-method distances (potpourri3d) on the stored full grid, vertex to vertex
    nearest to each snapped point (read from the service's own store)."""
    import potpourri3d as pp3d

    from service.store.maps import MapStore  # the bench reads the stored mesh, as a user can't

    store = MapStore(Path(os.environ["FIELD_DATA_DIR"]))
    store.open()
    _, arrays = store.load_arrays(map_id)
    vertices, faces = arrays["vertices"], arrays["faces"]
    # moved to the origin (geodesics do not change): UTM's millions of metres beside
    # 0.2 m edges cost the heat method's solve its precision
    heat = pp3d.MeshHeatMethodDistanceSolver(vertices - vertices.min(axis=0), faces)
    out = []
    for a, b in pairs:
        answer = route(client, map_id, a, b, **extra)
        ends = np.array(answer["geometry"]["coordinates"])[[0, -1]]
        if extra:
            ends[:, :2] = np.column_stack(Transformer.from_crs(
                "EPSG:4326", "EPSG:32616", always_xy=True).transform(ends[:, 0], ends[:, 1]))
        ia, ib = (int(np.argmin(np.linalg.norm(vertices[:, :2] - e[:2], axis=1)))
                  for e in ends)
        out.append(float(heat.compute_distance(ia)[ib]))
    return out


def run_sweep(client: httpx.Client, label: str, path: Path, pairs: list[Any],
              errors: list[float], others: dict[str, str] | None = None) -> None:
    map_id, exact, dijkstra, heat, took, vertices = full_reference(client, path, pairs,
                                                                   f"{label}-full")
    extra = {"crs": "EPSG:4326"} if label == "Jacksboro" else {}
    print(f"\n## {label}: max_error against the full grid ({len(pairs)} routes)\n")
    print("| mesh | vertices | build s | mean distance change | worst |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| full grid, exact | {vertices:,} | {took:.1f} | 0 | 0 |")

    def row(name: str, values: list[float], n: str, s: str) -> None:
        change = np.array(values) / np.array(exact) - 1.0
        print(f"| {name} | {n} | {s} | {100 * change.mean():+.3f} % | "
              f"{100 * change[np.argmax(np.abs(change))]:+.3f} % |")

    for name, other in (others or {}).items():
        values = [route(client, other, a, b, **extra)["distance"] for a, b in pairs]
        meta = client.get(f"/v1/maps/{other}").json()
        row(name, values, f"{meta['vertices']:,}", "")
    row("full grid, traditional Dijkstra", dijkstra, f"{vertices:,}", "")
    row("full grid, heat method (vertex to vertex)", heat, f"{vertices:,}", "")
    for max_error in errors:
        r, took = import_file(client, path, {"name": f"{label}-{max_error}",
                                             "max_error": max_error})
        meta = r.json()
        if r.status_code not in (200, 201):
            print(f"| max_error {max_error:g} | {r.status_code} {meta.get('code')} | "
                  f"{took:.1f} | | |")
            continue
        values = [route(client, meta["map_id"], a, b, **extra)["distance"] for a, b in pairs]
        row(f"TIN, max_error {max_error:g} m", values, f"{meta['vertices']:,}", f"{took:.1f}")
    del map_id


def main() -> None:
    print(f"# bench/field.py\n\n{load()} at the start.")
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        os.environ["FIELD_DATA_DIR"] = str(tmp / "data")
        srv = Server(tmp / "data", tmp, workers=2)
        srv.start(timeout_s=600.0)
        try:
            with httpx.Client(base_url=srv.url, timeout=TIMEOUT) as client:
                jack = run_jacksboro(client, tmp)
                survey = run_survey(srv, client, tmp)
                if survey:
                    run_sweep(client, "Survey crop 1001 x 1001, 0.2 m", survey["crop"],
                              crop_pairs(6, seed=9), [0.02, 0.05, 0.1, 0.25],
                              {"the whole 5000 x 5000 survey's TIN, max_error 0.1 (target "
                               "within 1 %)": survey["map_id"]})
                run_sweep(client, "Jacksboro", jack["path"], jack["pairs"], [1.0, 2.0, 5.0])
        finally:
            srv.stop()
    print(f"\n{load()} at the end.")


if __name__ == "__main__":
    main()
