"""Upload benchmark: ``POST /v1/maps`` with a big JSON heightmap through the real app.

Run ``python bench/upload.py [--size 1025] [--runs 3] [--plain]`` from the repository
root.  Each run builds a fresh app (``service.app.create_app``) on a temporary data
directory and posts one ``size x size`` heightmap (spacing 0.5) as JSON, by default
with one square obstacle and a 30 degree slope limit (``--plain``: neither); it
prints the wall time of each POST (parse, content id, meshing, obstacle cut, store).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1025)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--plain", action="store_true", help="no obstacle, no slope limit")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.core.settings import Settings

    x = np.arange(args.size) * 0.5
    z = (np.sin(x[None, :] / 7) * np.cos(x[:, None] / 9) * 5 + 0.01 * x[:, None]).round(4)
    times = []
    for run in range(args.runs):
        doc: dict[str, object] = {"name": f"big-{run}",
                                  "heightmap": {"z": (z + run).tolist(), "spacing": 0.5}}
        if not args.plain:
            doc["obstacles"] = [{"polygon": [[100, 100], [180, 100], [180, 170], [100, 170]]}]
            doc["max_slope_deg"] = 30.0
        body = json.dumps(doc).encode()
        with tempfile.TemporaryDirectory() as data, \
                TestClient(create_app(Settings(data_dir=data, workers=2))) as client:
            began = time.perf_counter()
            answer = client.post("/v1/maps", content=body,
                                 headers={"content-type": "application/json"})
            times.append(time.perf_counter() - began)
            assert answer.status_code == 201, answer.text
    print(f"{args.size}x{args.size} heightmap ({len(body) / 1e6:.1f} MB JSON, "
          f"{answer.json()['vertices']} vertices, {'plain' if args.plain else 'obstacle + slope'}):"
          f" POST seconds {[round(t, 2) for t in times]}")


if __name__ == "__main__":
    main()
