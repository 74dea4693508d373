"""The viewer explains the terrain, in Debian's Chromium against a real ``surfplan serve``:
it picks the only map, reads out the point under the pointer, warns on a click in closed
ground and shows where it moves, draws each route's elevation profile and the leg table
of the plan the API answered, and downloads the plan as GeoJSON.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from server_process import Server

TIMEOUT_MS = 60_000
IN_ROCK = (8.4, 9.7)  # the e2e terrain's rock spans x, y in [8, 11]: 0.4 from its west side


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1200, "height": 800}, accept_downloads=True)
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    requests: list[str] = []
    page.on("request", lambda request: requests.append(request.url))
    page.requests = requests
    yield page
    context.close()


def to_screen(page: Any, x: float, y: float) -> tuple[float, float]:
    """Page coordinates of the map point ``(x, y)`` (the stage draws y as -y)."""
    point = page.evaluate("""([x, y]) => {
        const svg = document.getElementById("stage");
        const p = svg.createSVGPoint(); p.x = x; p.y = -y;
        const s = p.matrixTransform(svg.getScreenCTM());
        return [s.x, s.y];
    }""", [x, y])
    return float(point[0]), float(point[1])


def fmt_distance(m: float) -> str:
    return f"{m:.1f} m" if abs(m) < 1000 else f"{m / 1000:.2f} km"


def profile_of(route: dict) -> tuple[list[list[float]], list[float]]:
    """Distance along the route against height, and each step's grade (degrees)."""
    out: list[list[float]] = []
    grades: list[float] = []
    total, last = 0.0, None
    for leg in route["legs"]:
        for c in leg["geometry"]["coordinates"]:
            if last is not None:
                run = math.hypot(c[0] - last[0], c[1] - last[1])
                step = math.hypot(run, c[2] - last[2])
                if step == 0:
                    continue
                total += step
                grades.append(math.degrees(math.atan2(abs(c[2] - last[2]), run)) if run else 0.0)
            out.append([total, c[2]])
            last = c
    return out, grades


def test_the_viewer_explains_the_ground_and_the_plan(page: Any, server: Server,
                                                     terrain: dict) -> None:
    with server.client() as c:
        map_id = c.post("/v1/maps", json=terrain).json()["map_id"]
        expected_z = c.get(f"/v1/maps/{map_id}/point", params={"x": 3.3, "y": 4.6}).json()
    page.goto(f"{server.url}/viewer")  # no map named: the only one is picked
    page.wait_for_selector("body[data-state=ready]")
    assert page.input_value("#map-select") == map_id
    bar = page.locator("#scale-bar")
    assert bar.count() == 1 and float(bar.get_attribute("data-length")) in (1, 2, 5)
    length = float(bar.get_attribute("data-length"))
    assert bar.locator("text").text_content() == f"{length:g} m"

    # the readout of the point under the pointer
    page.mouse.move(*to_screen(page, 3.3, 4.6))
    page.wait_for_function("document.getElementById('readout').dataset.point !== undefined")
    shown = json.loads(page.get_attribute("#readout", "data-point"))
    assert shown[2] == pytest.approx(
        httpx.get(f"{server.url}/v1/maps/{map_id}/point",
                  params={"x": shown[0], "y": shown[1]}).json()["point"][2], abs=1e-9)
    assert abs(shown[0] - 3.3) < 0.1 and abs(shown[1] - 4.6) < 0.1
    assert "slope" in page.inner_text("#readout-text") and expected_z["status"] == "ok"

    # a robot clicked in the rock: a warning, and the point it moves to
    page.mouse.click(*to_screen(page, *IN_ROCK))
    warning = page.locator("#warnings li[data-id=r1]")
    warning.wait_for()
    assert warning.get_attribute("data-cause") == "obstacle"
    assert "inside an obstacle" in warning.inner_text()
    clicked = json.loads(page.input_value("#request"))["robots"][0]["start"]
    to = json.loads(warning.get_attribute("data-snapped"))
    assert to[0] == pytest.approx(8.0, abs=1e-9) and to[1] == pytest.approx(clicked[1], abs=1e-9)
    assert page.locator("#layer-snaps g.snap[data-id=r1]").count() == 1
    page.mouse.click(*to_screen(page, 18.0, 18.0))
    page.check("input[name=mode][value=target]")
    for xy in ((3.0, 16.0), (16.0, 3.0), (10.8, 8.5), (5.0, 5.0)):
        page.mouse.click(*to_screen(page, *xy))
    request = json.loads(page.input_value("#request"))
    assert request["snap_radius"] > 0.4
    page.click("#run")
    page.wait_for_selector("body[data-state=done]")
    job_id = page.get_attribute("body", "data-job-id")
    with httpx.Client(base_url=server.url) as c:
        answer = c.get(f"/v1/jobs/{job_id}").json()["result"]
    moved = {s["id"]: s for s in answer["summary"]["snapped"]}
    assert "r1" in moved and "t3" in moved  # the robot and the target in the rock
    assert page.locator("#summary dd[data-snapped=r1]").count() == 1

    # an elevation profile per busy route, read against the API's geometry
    busy = [r for r in answer["routes"] if r["targets"]]
    assert len(busy) >= 1
    for route in busy:
        chart = page.locator(f"svg.profile-chart[data-robot='{route['robot']}']")
        assert chart.count() == 1
        drawn = json.loads(chart.locator("polyline.profile-line").get_attribute("data-profile"))
        expected, grades = profile_of(route)
        assert len(drawn) == len(expected)
        for got, want in zip(drawn, expected, strict=True):
            assert got == pytest.approx(want, abs=1e-9)
        assert drawn[-1][0] == pytest.approx(route["distance"], rel=1e-9)
        limit = float(chart.get_attribute("data-steep-deg"))
        steep = sum(g >= limit for g in grades)
        assert int(chart.get_attribute("data-steep")) == steep
        assert chart.locator("line.profile-steep").count() == steep
    # the leg table, cell by cell
    rows = page.locator("#legs tbody tr")
    legs = [(route["robot"], leg) for route in answer["routes"] for leg in route["legs"]]
    assert rows.count() == len(legs)
    for k, (robot, leg) in enumerate(legs):
        row = rows.nth(k)

        def cell(field: str, row: Any = row) -> Any:
            return row.locator(f"td[data-field={field}]")

        assert json.loads(cell("robot").get_attribute("data-value")) == robot
        for field in ("distance", "climb", "descent", "max_slope_deg", "arrival"):
            assert json.loads(cell(field).get_attribute("data-value")) == leg[field], field
        assert cell("distance").inner_text() == fmt_distance(leg["distance"])
        assert cell("climb").inner_text() == f"{leg['climb']:.1f} m"
        assert cell("max_slope_deg").inner_text() == f"{leg['max_slope_deg']:.1f}°"
    total = page.locator("#summary dd[data-field=total_distance]")
    assert total.inner_text() == fmt_distance(answer["summary"]["total_distance"])

    # the plan as GeoJSON
    with page.expect_download() as download:
        page.click("#download")
    collection = json.loads(Path(download.value.path()).read_text())
    assert collection["type"] == "FeatureCollection"
    lines = [f for f in collection["features"] if f["geometry"]["type"] == "LineString"]
    assert len(lines) == len(legs)
    for feature, (robot, leg) in zip(lines, legs, strict=True):
        assert feature["properties"]["robot"] == robot
        assert feature["geometry"]["coordinates"] == leg["geometry"]["coordinates"]
        assert feature["properties"]["climb"] == leg["climb"]
    points = {f["properties"]["id"]: f for f in collection["features"]
              if f["geometry"]["type"] == "Point"}
    assert set(points) == {"r1", "r2", "t1", "t2", "t3", "t4"}
    assert points["r1"]["geometry"]["coordinates"] == moved["r1"]["to"]
    assert points["r1"]["properties"]["snapped_from"] == moved["r1"]["from"]
    strays = [url for url in page.requests if not (url.startswith(server.url + "/") or
                                                   url.startswith("blob:") or
                                                   url.startswith("data:"))]
    assert strays == []
