"""Pictures: ``/v1/maps/{map_id}/hillshade.png`` and the ``/viewer`` page."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from planner.terrain.shade import MAX_SIDE
from service.api.deps import HillshadesDep, PoolDep, SettingsDep
from service.api.docs import errors
from service.core.errors import ServiceError
from service.usecases import pictures

__all__ = ["router", "viewer_router"]

router = APIRouter(prefix="/v1/maps/{map_id}", tags=["pictures"])
viewer_router = APIRouter(tags=["pictures"])


@router.get("/hillshade.png", response_class=Response,
            responses={200: {"content": {"image/png": {}},
                             "description": "The shaded map, north up, covering its xy bounds; "
                             "transparent outside the surface."},
                       **errors(401, 404, 422, 503)})
async def hillshade(map_id: str, hillshades: HillshadesDep, settings: SettingsDep, pool: PoolDep,
                    width: Annotated[int, Query(ge=1, le=MAX_SIDE)] = 800) -> Response:
    """The map shaded (light from the north-west), impassable faces red, obstacles dark red."""
    png = await pool.run(settings.compute_timeout_s, hillshades.png, map_id, width)
    return Response(png, media_type="image/png",
                    headers={"Cache-Control": "private, max-age=3600"})


@viewer_router.get("/viewer", response_class=Response,
                   responses={200: {"content": {"text/html": {}}}})
async def viewer() -> Response:
    """A page to look at a stored map and run a plan on it (needs nothing but this service)."""
    return _static("viewer.html")


@viewer_router.get("/viewer/{name}", response_class=Response, include_in_schema=False)
async def viewer_asset(name: str) -> Response:
    """The viewer's script and style sheet."""
    if name not in pictures.STATIC_FILES or name == "viewer.html":
        raise _NotFound(f"no such file: /viewer/{name}", {"name": name})
    return _static(name)


class _NotFound(ServiceError):
    code = "NotFound"


def _static(name: str) -> Response:
    return Response(pictures.static_file(name), media_type=pictures.STATIC_FILES[name],
                    headers={"Cache-Control": "no-cache"})
