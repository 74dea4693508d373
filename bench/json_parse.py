"""JSON parsing of request bodies: the standard library against orjson.

Run ``python bench/json_parse.py`` from the repository root.  It builds the bodies the
service parses off the event loop -- a plan at the limits (100 robots, 2,000 targets,
about 0.1 MB), a 14 MB plan of 250,000 targets (refused by its count once parsed) and
a 16 MiB matrix-shaped body of numbers -- and prints the best of ``--repeat`` parses
of each with ``json.loads`` and ``orjson.loads`` (the parser the service uses).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson


def plan(targets: int, robots: int = 100, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 500, (robots + targets, 2)).round(3).tolist()
    body = {"map_id": "m_0123456789ab",
            "robots": [{"id": f"r{k}", "start": pts[k]} for k in range(robots)],
            "targets": [{"id": f"t{k}", "location": pts[robots + k]} for k in range(targets)]}
    return json.dumps(body).encode()


def numbers(size: int) -> bytes:
    rng = np.random.default_rng(1)
    out = json.dumps({"sources": rng.uniform(0, 500, (size // 20, 2)).round(6).tolist()})
    return out.encode()


def best(fn: Callable[[bytes], Any], data: bytes, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(data)
        times.append(time.perf_counter() - t0)
    return min(times) * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    bodies = {"plan 100 x 2,000": plan(2_000), "plan 1 x 250,000": plan(250_000, robots=1),
              "matrix-shaped 16 MiB": numbers(16 * 1024 * 1024)}
    print(f"{'body':<24} {'size':>9} {'json.loads':>11} {'orjson.loads':>13} {'ratio':>6}")
    for name, data in bodies.items():
        std = best(json.loads, data, args.repeat)
        fast = best(orjson.loads, data, args.repeat)
        print(f"{name:<24} {len(data) / 1e6:>7.2f}MB {std:>9.1f}ms {fast:>11.1f}ms "
              f"{std / fast:>5.1f}x")


if __name__ == "__main__":
    main()
