"""``/v1/maps``: upload, list, read and delete maps."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Request, Response, UploadFile, status
from starlette.convertors import StringConvertor, register_url_convertor

from schemas.maps import MapList, MapMeta
from service.api.deps import PoolDep, SettingsDep, SolversDep, StoreDep
from service.api.docs import errors
from service.usecases import maps, terrain_files

__all__ = ["IMPORT_PATH", "MAP_CREATE_BODY", "MapIdConvertor", "router"]

router = APIRouter(prefix="/v1/maps", tags=["maps"])

IMPORT_PATH = "/v1/maps/import"
"""The one ``/v1`` write that takes ``multipart/form-data`` instead of JSON."""


class MapIdConvertor(StringConvertor):
    """A map id in a path: any segment but ``import`` (``/v1/maps/import`` takes only
    POST, so a GET or DELETE there is 405 with ``Allow: POST``, not a map lookup)."""

    regex = "(?!import$)[^/]+"


register_url_convertor("map_id", MapIdConvertor())

# The upload body is parsed and validated in a worker thread (a 256 MiB JSON body would
# otherwise block the event loop), so its schema is declared here for the docs page;
# service.api.app adds MapCreate to the OpenAPI components.
MAP_CREATE_BODY = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/MapCreate"}}},
    }
}


@router.post("", response_model=MapMeta, status_code=status.HTTP_201_CREATED,
             openapi_extra=MAP_CREATE_BODY,
             responses={200: {"model": MapMeta, "description": "The same content was already "
                              "stored; its metadata."}, **errors(401, 413, 422, 503)})
async def create_map(request: Request, response: Response, store: StoreDep,
                     settings: SettingsDep, pool: PoolDep, solvers: SolversDep) -> MapMeta:
    """Store a terrain (exactly one of heightmap, points, mesh), mesh it, return its metadata."""
    body = await request.body()
    # a new map's solver is prepared while it is written; a stored one's, after
    meta, created = await pool.run(settings.compute_timeout_s, maps.create_map, store, settings,
                                   body, pool=pool,
                                   solvers=solvers)
    solvers.prepare_soon(meta.map_id)  # the first route finds it ready, or nearly
    if not created:
        response.status_code = status.HTTP_200_OK
    return meta


@router.post("/import", response_model=MapMeta, status_code=status.HTTP_201_CREATED,
             responses={200: {"model": MapMeta, "description": "The same content was already "
                              "stored; its metadata."}, **errors(401, 413, 422, 503)})
async def import_map(
    response: Response, store: StoreDep, settings: SettingsDep, pool: PoolDep,
    solvers: SolversDep,
    file: Annotated[UploadFile, File(description="A GeoTIFF DEM (`.tif`, `.tiff`), a mesh "
                                     "(`.ply`, `.obj`, `.stl`) or a point cloud (`.las`, "
                                     "`.laz`); the name's extension tells which.")],
    options: Annotated[str | None, Form(description='JSON `{"name", "obstacles", '
                                        '"max_slope_deg", "crs", "frame", "max_error", '
                                        '"resolution"}`, as in `POST /v1/maps`.')] = None,
) -> MapMeta:
    """Store a terrain file (DEM, mesh or point cloud): same answer and ids as `POST /v1/maps`."""
    # the spooled upload itself: a DEM is read from it by windows, never whole
    await file.seek(0)
    meta, created = await pool.run(settings.compute_timeout_s, terrain_files.import_map, store,
                                   settings, file.filename, file.file, options)
    solvers.prepare_soon(meta.map_id)
    if not created:
        response.status_code = status.HTTP_200_OK
    return meta


@router.get("", response_model=MapList, responses=errors(401, 503))
async def list_maps(store: StoreDep, settings: SettingsDep, pool: PoolDep) -> MapList:
    """List the metadata of every stored map."""
    return MapList(maps=await pool.run(settings.compute_timeout_s, store.list))


@router.get("/{map_id:map_id}", response_model=MapMeta, responses=errors(401, 404, 503))
async def get_map(map_id: str, store: StoreDep, settings: SettingsDep, pool: PoolDep) -> MapMeta:
    """Metadata of one stored map."""
    return await pool.run(settings.compute_timeout_s, store.get, map_id)


@router.delete("/{map_id:map_id}", status_code=status.HTTP_204_NO_CONTENT,
               response_class=Response, responses=errors(401, 404, 503))
async def delete_map(map_id: str, store: StoreDep, solvers: SolversDep, settings: SettingsDep,
                     pool: PoolDep) -> Response:
    """Delete a stored map."""
    await pool.run(settings.compute_timeout_s, store.delete, map_id)
    solvers.evict(map_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
