"""Shared helpers of the reliability tests: terrains and a real ``surfplan serve`` process."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

SIZE = 12
ROCK = [[4.0, 4.0], [7.0, 4.0], [7.0, 7.0], [4.0, 7.0]]


def heights(size: int = SIZE, seed: int = 0) -> list[list[float]]:
    x = np.arange(size, dtype=float)
    z = 0.6 * np.sin(x[None, :] / 3.0 + 0.1 * seed) * np.cos(x[:, None] / 4.0)
    return [[round(float(v), 6) for v in row] for row in z]


def terrain(name: str = "rel", size: int = SIZE, seed: int = 0,
            obstacles: bool = True) -> dict[str, Any]:
    body: dict[str, Any] = {"name": name,
                            "heightmap": {"z": heights(size, seed), "spacing": 1.0,
                                          "origin": [0.0, 0.0]}}
    if obstacles:
        body["obstacles"] = [{"id": "rock", "polygon": ROCK}]
    return body


GOOD_ROUTE = {"from": [1.0, 1.0], "to": [10.0, 10.0]}


def tree(root: Path) -> list[tuple[str, int]]:
    """Recursive listing of ``root``: (relative path, size) of every file.

    The prepared-solver folder (``prepared/``) is left out: the service writes it in the
    background after an upload, whenever it is done, as a cache of the map (its own
    tests check that its writes are atomic and leave nothing behind).
    """
    out = []
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            name = str(p.relative_to(root))
            if name.startswith("prepared/"):
                continue
            out.append((name, p.stat().st_size))
    return sorted(out)


