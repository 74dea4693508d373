"""Time ``GET /v1/maps/{id}/hillshade.png`` at 4096 pixels on three maps.

Run ``python bench/hillshade.py`` from the repository root (the ``bench`` extra:
matplotlib ships the DEM).  It starts ``surfplan serve`` on a free 127.0.0.1 port with a
temporary data directory, uploads a 41 x 41 and a 1025 x 1025 seeded heightmap (an
obstacle and a slope limit each, so every colour class is drawn) and the Jacksboro
fault DEM of matplotlib's sample data (344 x 403, cells 74.4 m by 92.6 m, 30 degree
limit), then asks each for its picture at widths 4096, 4095 and 4094: every one is a
first request (the service keeps the PNGs it made by map and width), so each time
includes loading the map, rendering and encoding.  It prints one line per map: the
vertices, the picture's size and bytes, and the three times.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from io import BytesIO
from pathlib import Path

import httpx
import numpy as np
from matplotlib import cbook
from PIL import Image

WIDTHS = (4096, 4095, 4094)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def seeded(size: int, spacing: float) -> dict:
    """A ``size x size`` heightmap of hills, a rock and a 20 degree limit."""
    rng = np.random.default_rng(size)
    ax = np.arange(size) * spacing
    span = ax[-1]
    z = 0.08 * span * np.sin(6.0 * ax[None, :] / span) * np.cos(5.0 * ax[:, None] / span) + \
        rng.normal(0.0, 0.002 * span, (size, size))
    rock = [[0.3 * span, 0.3 * span], [0.45 * span, 0.32 * span], [0.4 * span, 0.5 * span]]
    return {"name": f"seeded-{size}", "max_slope_deg": 20.0,
            "heightmap": {"z": np.round(z, 4).tolist(), "spacing": spacing},
            "obstacles": [{"id": "rock", "polygon": rock}]}


def jacksboro() -> dict:
    z = np.asarray(cbook.get_sample_data("jacksboro_fault_dem.npz")["elevation"], dtype=float)
    return {"name": "jacksboro-fault", "max_slope_deg": 30.0,
            "heightmap": {"z": z.tolist(), "spacing": [74.4, 92.6]},
            "obstacles": [{"id": "quarry", "polygon": [[23000, 14000], [25500, 14000],
                                                       [25500, 16000], [23000, 16000]]}]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args()
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    script = Path(sys.executable).parent / "surfplan"
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
        server = subprocess.Popen([str(script), "serve", "--port", str(port), "--data-dir", tmp],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                  start_new_session=True)
        try:
            with httpx.Client(base_url=url, timeout=600.0) as c:
                deadline = time.monotonic() + 120.0
                while time.monotonic() < deadline:
                    try:
                        if c.get("/readyz").status_code == 200:
                            break
                    except httpx.TransportError:
                        pass
                    time.sleep(0.2)
                # compile and cache the kernels on a tiny map first
                tiny = c.post("/v1/maps", json=seeded(5, 1.0)).json()["map_id"]
                c.get(f"/v1/maps/{tiny}/hillshade.png", params={"width": 64})
                print("map                 vertices  picture      PNG bytes   first request "
                      "at 4096 / 4095 / 4094 px (s)")
                for body in (seeded(41, 1.0), seeded(1025, 1.0), jacksboro()):
                    meta = c.post("/v1/maps", json=body).json()
                    times, size, nbytes = [], "", 0
                    for width in WIDTHS:
                        t0 = time.perf_counter()
                        r = c.get(f"/v1/maps/{meta['map_id']}/hillshade.png",
                                  params={"width": width})
                        times.append(time.perf_counter() - t0)
                        r.raise_for_status()
                        if width == WIDTHS[0]:
                            w, h = Image.open(BytesIO(r.content)).size
                            size, nbytes = f"{w} x {h}", len(r.content)
                    print(f"{body['name']:<18} {meta['vertices']:>9,}  {size:<11} "
                          f"{nbytes:>10,}   " + " / ".join(f"{t:.2f}" for t in times))
        finally:
            server.send_signal(signal.SIGTERM)
            server.wait(timeout=30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
