"""The hillshade raster: its shape, its light, what lies outside the mesh."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InvalidInput
from planner.terrain import hillshade, terrain_from_heightmap, terrain_from_mesh
from planner.terrain.shade import LEVELS, hillshade_indexed, raster_shape, shading


def test_slope_facing_the_light_is_brighter() -> None:
    # light from the north-west: a slope rising to the south-east faces it
    x = np.arange(10.0)
    facing = terrain_from_heightmap(0.3 * (x[None, :] - x[:, None]) + 5.0, 1.0)
    away = terrain_from_heightmap(-0.3 * (x[None, :] - x[:, None]) + 5.0, 1.0)
    flat = terrain_from_heightmap(np.zeros((10, 10)), 1.0)
    lum = [hillshade(t, 20)[..., :3].astype(float).mean() for t in (facing, flat, away)]
    assert lum[0] > lum[1] > lum[2]


def test_raster_keeps_the_aspect_ratio_and_is_transparent_off_the_mesh() -> None:
    # one triangle: the corner of its bounding box opposite the hypotenuse is empty
    tri = terrain_from_mesh(np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 2.0, 0.0]]),
                            np.array([[0, 1, 2]]))
    rgba = hillshade(tri, 40)
    assert rgba.shape == (20, 40, 4)
    assert rgba[0, -1, 3] == 0 and rgba[-1, 0, 3] == 255  # north-east empty, south-west land
    alpha = rgba[..., 3] > 0
    assert alpha.mean() == pytest.approx(0.5, abs=0.05)


def test_width_out_of_range_is_refused() -> None:
    flat = terrain_from_heightmap(np.zeros((3, 3)), 1.0)
    for width in (0, 5000):
        with pytest.raises(InvalidInput, match="width"):
            hillshade(flat, width)


def reference_index(terrain, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The palette index of each pixel worked out directly in numpy: the face under each
    pixel centre (the last one holding it), its cause's class, and the vertices' light
    (area-weighted normals against the north-west light at 45 degrees) blended by the
    centre's barycentric coordinates; and where a centre lies on an edge (either face's
    answer is right there)."""
    v, f = terrain.vertices, terrain.faces
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    cross *= np.where(cross[:, 2] < 0, -1.0, 1.0)[:, None]
    normals = np.zeros_like(v)
    for k in range(3):
        np.add.at(normals, f[:, k], cross)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    az, alt = np.radians(315.0), np.radians(45.0)
    light = np.array([np.sin(az) * np.cos(alt), np.cos(az) * np.cos(alt), np.sin(alt)])
    level = np.clip(normals @ light, 0.0, 1.0) * (LEVELS - 1)
    lo, hi = terrain.bounds()
    rows, cols = raster_shape(terrain, width)
    px = lo[0] + (np.arange(cols) + 0.5) * (hi[0] - lo[0]) / cols
    py = hi[1] - (np.arange(rows) + 0.5) * (hi[1] - lo[1]) / rows
    p = np.stack(np.meshgrid(px, py), axis=-1).reshape(-1, 2)
    out = np.zeros(len(p), dtype=np.int64)
    on_edge = np.zeros(len(p), dtype=bool)
    a, b, c = v[f[:, 0], :2], v[f[:, 1], :2], v[f[:, 2], :2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    for face in range(len(f)):
        d = p - a[face]
        u = (d[:, 0] * (c[face, 1] - a[face, 1]) - (c[face, 0] - a[face, 0]) * d[:, 1]) / det[face]
        w = ((b[face, 0] - a[face, 0]) * d[:, 1] - d[:, 0] * (b[face, 1] - a[face, 1])) / det[face]
        inside = (u >= -1e-9) & (w >= -1e-9) & (u + w <= 1 + 1e-9)
        on_edge[inside] |= np.minimum(np.minimum(u, w), 1 - u - w)[inside] < 1e-7
        u, w = np.clip(u[inside], 0, 1), np.clip(w[inside], 0, 1)
        s = np.clip(1 - u - w, 0, 1)
        blend = s * level[f[face, 0]] + u * level[f[face, 1]] + w * level[f[face, 2]]
        out[inside] = (1 + LEVELS * int(terrain.cause[face]) + 0.5 + blend).astype(np.int64)
    return out.reshape(rows, cols), on_edge.reshape(rows, cols)


def test_the_picture_is_the_direct_rendering() -> None:
    rng = np.random.default_rng(7)
    z = np.cumsum(rng.normal(0.0, 0.4, (23, 31)), axis=1)
    terrain = terrain_from_heightmap(z, [1.0, 1.5], max_slope_deg=25.0,
                                     obstacles=[[[5.0, 5.0], [12.0, 6.0], [8.0, 14.0]]])
    causes = set(np.unique(terrain.cause).tolist())
    assert {0, 1, 2} <= causes  # passable ground, a rock and slopes too steep
    for width in (97, 240):
        index, palette = hillshade_indexed(terrain, width)
        want, on_edge = reference_index(terrain, width)
        assert index.shape == want.shape and on_edge.mean() < 0.05
        got, want = index[~on_edge].astype(int), want[~on_edge]
        # a blend within rounding of a whole level may land on either side of it
        assert (got == want).mean() > 0.999 and np.abs(got - want).max() <= 1
        assert np.array_equal((got - 1) // LEVELS, (want - 1) // LEVELS)  # every class
        assert np.array_equal(hillshade(terrain, width), palette[index])
        kept = shading(terrain)  # what a caller keeps for the next width
        assert np.array_equal(hillshade_indexed(kept, width)[0], index)
        for threads in (2, 3):  # bands of rows drawn side by side: the same picture
            assert np.array_equal(hillshade_indexed(kept, width, threads=threads)[0], index)
