"""A screenshot of the viewer with a plan on a real DEM: ``bench/results/viewer.png``.

Run ``python bench/viewer_screenshot.py`` from the repository root (the ``bench`` and
``test`` extras: matplotlib for the DEM, Playwright for the browser) with Debian's
``chromium`` installed.  It starts ``surfplan serve`` on a free 127.0.0.1 port with a
temporary data directory, uploads the Jacksboro fault DEM that matplotlib ships in its
sample data (344 x 403 heights, cells 74.4 m east by 92.6 m north) with one obstacle and
a 30 degree slope limit, opens ``/viewer`` in headless Chromium, pastes a plan request
of 3 robots and 7 targets (spread over gentle ground), clicks one more target into the
quarry (the viewer warns and shows where it moves), runs the plan, points at the map
(the readout) and saves the page with each route's elevation profile and the leg table.
It prints the plan's summary and the time each step took.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from matplotlib import cbook
from playwright.sync_api import sync_playwright

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run"]
SPACING = [74.4, 92.6]
OBSTACLE = [[23000, 14000], [25500, 14000], [25500, 16000], [23000, 16000]]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def to_screen(page: Any, x: float, y: float) -> tuple[float, float]:
    """Page coordinates of the map point ``(x, y)`` (the stage draws y as -y)."""
    point = page.evaluate("""([x, y]) => {
        const svg = document.getElementById("stage");
        const p = svg.createSVGPoint(); p.x = x; p.y = -y;
        const s = p.matrixTransform(svg.getScreenCTM());
        return [s.x, s.y];
    }""", [x, y])
    return float(point[0]), float(point[1])


def flat_spots(z: np.ndarray, n: int, *, max_slope_deg: float, seed: int = 0
               ) -> list[list[float]]:
    """``n`` map points spread over the DEM where the ground within two cells is gentler
    than ``max_slope_deg`` (farthest-point sampling from a seeded start)."""
    gy, gx = np.gradient(z, SPACING[1], SPACING[0])
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    rows, cols = z.shape
    worst = np.full_like(slope, np.inf)
    for dr in range(-2, 3):
        for dc in range(-2, 3):
            shifted = np.full_like(slope, np.inf)
            shifted[max(dr, 0):rows + min(dr, 0), max(dc, 0):cols + min(dc, 0)] = \
                slope[max(-dr, 0):rows + min(-dr, 0), max(-dc, 0):cols + min(-dc, 0)]
            worst = np.where(np.isfinite(worst), np.maximum(worst, shifted), shifted)
    r, c = np.nonzero(worst < max_slope_deg)
    xy = np.column_stack([c * SPACING[0], r * SPACING[1]])
    inside = ~((xy[:, 0] >= OBSTACLE[0][0] - 500) & (xy[:, 0] <= OBSTACLE[1][0] + 500)
               & (xy[:, 1] >= OBSTACLE[0][1] - 500) & (xy[:, 1] <= OBSTACLE[2][1] + 500))
    margin = 1500.0  # off the rim
    inside &= ((xy[:, 0] > margin) & (xy[:, 0] < (cols - 1) * SPACING[0] - margin)
               & (xy[:, 1] > margin) & (xy[:, 1] < (rows - 1) * SPACING[1] - margin))
    xy = xy[inside]
    chosen = [int(np.random.default_rng(seed).integers(len(xy)))]
    gap = np.linalg.norm(xy - xy[chosen[0]], axis=1)
    while len(chosen) < n:
        chosen.append(int(np.argmax(gap)))
        gap = np.minimum(gap, np.linalg.norm(xy - xy[chosen[-1]], axis=1))
    return [[round(float(x), 1), round(float(y), 1)] for x, y in xy[chosen]]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench/results/viewer.png"))
    parser.add_argument("--time-limit-ms", type=int, default=60000)
    parser.add_argument("--data-dir", type=Path, help="keep the store here (default: a "
                        "temporary directory)")
    args = parser.parse_args()

    z = np.asarray(cbook.get_sample_data("jacksboro_fault_dem.npz")["elevation"], dtype=float)
    body = {"name": "jacksboro-fault", "heightmap": {"z": z.tolist(), "spacing": SPACING},
            "obstacles": [{"id": "quarry", "polygon": OBSTACLE}], "max_slope_deg": 30.0}
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    script = Path(sys.executable).parent / "surfplan"
    with tempfile.TemporaryDirectory() as tmp:
        data = str(args.data_dir or tmp)
        env = {k: v for k, v in os.environ.items() if not k.startswith("SURFPLAN_")}
        server = subprocess.Popen([str(script), "serve", "--port", str(port), "--data-dir", data],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                  start_new_session=True)
        try:
            with httpx.Client(base_url=url, timeout=600.0) as c:
                for _ in range(600):
                    try:
                        if c.get("/healthz").status_code == 200:
                            break
                    except httpx.TransportError:
                        time.sleep(0.2)
                t0 = time.perf_counter()
                meta = c.post("/v1/maps", json=body).json()
                print(f"upload and mesh: {time.perf_counter() - t0:.1f} s, {meta['vertices']} "
                      f"vertices, {meta['faces'] - meta['passable_faces']} of {meta['faces']} "
                      "faces impassable")
            spots = flat_spots(z, 10, max_slope_deg=10.0)
            request = {"map_id": meta["map_id"],
                       "robots": [{"id": f"r{k + 1}", "start": p} for k, p in enumerate(spots[:3])],
                       "targets": [{"id": f"t{k + 1}", "location": p}
                                   for k, p in enumerate(spots[3:])],
                       "objective": "total_distance", "time_limit_ms": args.time_limit_ms}
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 1000})
                page.set_default_timeout(600_000)
                t0 = time.perf_counter()
                page.goto(f"{url}/viewer?map={meta['map_id']}")
                page.wait_for_selector("body[data-state=ready]")
                print(f"viewer and hillshade: {time.perf_counter() - t0:.1f} s")
                page.fill("#request", json.dumps(request, indent=1))
                page.click("#apply")
                page.check("input[name=mode][value=target]")
                page.mouse.click(*to_screen(page, 23150.0, 15000.0))  # in the quarry
                page.wait_for_selector("#warnings li")
                print("warning:", page.inner_text("#warnings li"))
                t0 = time.perf_counter()
                page.click("#run")
                page.wait_for_selector("body[data-state=done], body[data-state=failed]")
                print(f"plan job: {time.perf_counter() - t0:.1f} s: {page.inner_text('#message')}")
                summary = {dd.get_attribute("data-field"):
                           json.loads(dd.get_attribute("data-value"))
                           for dd in page.locator("#summary dd[data-field]").all()}
                print("summary:", json.dumps(summary))
                page.mouse.move(*to_screen(page, *spots[0]))
                page.wait_for_function(
                    "document.getElementById('readout').dataset.point !== undefined")
                print("readout:", page.inner_text("#readout-text"))
                args.out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.out), full_page=True)
                print(f"saved {args.out}")
                browser.close()
        finally:
            server.send_signal(signal.SIGTERM)
            server.wait(timeout=30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
