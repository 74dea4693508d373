"""The hillshade raster: its shape, its light, what lies outside the mesh."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InvalidInput
from planner.terrain import hillshade, terrain_from_heightmap, terrain_from_mesh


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
