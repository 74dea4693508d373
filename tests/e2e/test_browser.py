"""The pages in a real browser (Debian's Chromium driven by Playwright) against a real
``surfplan serve``: the viewer runs a plan and draws it, and no request leaves the service.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from server_process import Server

TIMEOUT_MS = 60_000


@pytest.fixture(scope="module")
def server(module_server: Server) -> Server:
    return module_server


@pytest.fixture
def page(browser: Any, server: Server) -> Iterator[Any]:
    """A fresh page whose every request URL is logged in ``page.requests``."""
    context = browser.new_context(viewport={"width": 900, "height": 640})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    requests: list[str] = []
    blocked: list[str] = []  # refused by the page's own policy: never sent
    page.on("request", lambda request: requests.append(request.url))
    page.on("requestfailed", lambda request: blocked.append(request.url)
            if "csp" in (request.failure or "").lower() else None)
    page.requests = requests
    page.blocked = blocked
    yield page
    context.close()


def assert_stayed_home(page: Any, server: Server) -> None:
    """Every request the page made went to the service (nothing to a CDN or elsewhere)."""
    assert page.requests, "no request was logged"
    strays = [url for url in page.requests
              if not (url.startswith(server.url + "/") or url.startswith("blob:" + server.url)
                      or url.startswith("data:")) and url not in page.blocked]
    assert strays == [], strays


def _to_screen(page: Any, x: float, y: float) -> tuple[float, float]:
    """Page coordinates of the map point ``(x, y)`` (the stage draws y as -y)."""
    point = page.evaluate("""([x, y]) => {
        const svg = document.getElementById("stage");
        const p = svg.createSVGPoint(); p.x = x; p.y = -y;
        const s = p.matrixTransform(svg.getScreenCTM());
        return [s.x, s.y];
    }""", [x, y])
    return float(point[0]), float(point[1])


def test_viewer_runs_a_plan_and_draws_every_busy_route(page: Any, server: Server,
                                                        terrain: dict) -> None:
    with server.client() as c:
        map_id = c.post("/v1/maps", json=terrain).json()["map_id"]
    page.goto(f"{server.url}/viewer")
    page.select_option("#map-select", map_id)
    page.wait_for_selector("body[data-state=ready]")
    assert page.locator("#hillshade").count() == 1

    # two robots and one target placed by clicking, two more targets pasted as JSON
    for x, y in ((1.0, 1.0), (18.0, 18.0)):
        page.mouse.click(*_to_screen(page, x, y))
    page.check("input[name=mode][value=target]")
    page.mouse.click(*_to_screen(page, 3.0, 16.0))
    request = json.loads(page.input_value("#request"))
    assert [r["id"] for r in request["robots"]] == ["r1", "r2"]
    assert request["targets"][0]["location"] == pytest.approx([3.0, 16.0], abs=0.1)
    request["targets"] += [{"id": "east", "location": [16, 3]},
                           {"id": "in-rock", "location": [9.5, 9.5]}]
    request["snap_radius"] = 0  # the viewer's default would move "in-rock" out of the rock
    page.fill("#request", json.dumps(request))
    page.click("#apply")
    assert page.locator("#layer-points .target").count() == 3
    page.click("#run")
    page.wait_for_selector("body[data-state=done]")

    job_id = page.get_attribute("body", "data-job-id")
    with httpx.Client(base_url=server.url) as c:
        job = c.get(f"/v1/jobs/{job_id}").json()
    assert job["status"] == "done"
    answer = job["result"]
    busy = [r for r in answer["routes"] if r["targets"]]
    lines = page.locator("#layer-routes polyline.route")
    assert lines.count() == len(busy) >= 1  # one path per busy robot
    for k, route in enumerate(busy):
        line = lines.nth(k)
        assert line.get_attribute("data-robot") == route["robot"]
        drawn = line.get_attribute("points").split()
        coords = [c for leg in route["legs"] for c in leg["geometry"]["coordinates"]]
        assert len(drawn) == len(coords)
        x, y = map(float, drawn[-1].split(","))
        assert (x, -y) == pytest.approx(coords[-1][:2])
    colours = {lines.nth(k).get_attribute("stroke") for k in range(lines.count())}
    assert len(colours) == len(busy)  # each route in its own colour
    for field in ("total_distance", "makespan", "assigned", "unassigned"):
        cell = page.locator(f"#summary dd[data-field={field}]")
        assert json.loads(cell.get_attribute("data-value")) == answer["summary"][field]
        shown = cell.inner_text()
        value = answer["summary"][field]
        assert shown == {"total_distance": f"{value:.1f} m", "makespan": f"{value:.1f} s"}.get(
            field, str(value))
    reasons = [(li.get_attribute("data-target"), li.get_attribute("data-reason"))
               for li in page.locator("#unassigned li[data-target]").all()]
    assert reasons == [(u["target"], u["reason"]) for u in answer["unassigned"]]
    assert ("in-rock", "in_obstacle") in reasons
    assert any(url.endswith("/viewer/viewer.js") for url in page.requests)
    assert any("/hillshade.png" in url for url in page.requests)
    assert any(url.endswith("/v1/jobs") for url in page.requests)
    assert_stayed_home(page, server)


def _docs_assets_local(server: Server, path: str) -> bool:
    html = httpx.get(server.url + path).text
    sources = re.findall(r"""(?:src|href)=["']([^"']+)["']""", html)
    return not any(re.match(r"https?://", s) and not s.startswith(server.url) for s in sources)


# The /docs and /redoc pages load their assets from the service (a pinned package).
@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_docs_pages_load_offline_and_list_the_operations(page: Any, server: Server,
                                                         path: str) -> None:
    assert _docs_assets_local(server, path), f"{path} names an asset outside the service"
    page.goto(server.url + path)
    if path == "/docs":
        page.wait_for_selector(".opblock")
    else:
        page.wait_for_function("document.body.innerText.includes('/v1/plan')")
    text = page.inner_text("body")
    for operation in ("/v1/maps", "/v1/plan", "/v1/jobs"):
        assert operation in text, operation
    assert_stayed_home(page, server)
