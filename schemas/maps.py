"""Models of ``/v1/maps``: uploading a terrain and its stored metadata."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from schemas.common import DATE_TIME, FiniteFloat, Index, Point, Point3, StrictModel

__all__ = ["QUICK_START_MAP", "QUICK_START_MAP_ID", "TERRAIN_FORMS", "Bounds", "GeoOptions",
           "Heightmap", "ImportOptions", "MapCRS", "MapCreate", "MapList", "MapMeta",
           "Obstacle", "TriangleMesh"]

PositiveFloat = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
VertexIndex = Index


CrsName = Annotated[str, Field(min_length=1, max_length=20_000)]
_CRS_DOC = ("The CRS of the coordinates given (`origin` and `spacing`, or `points` / "
            "`mesh.vertices`, and the obstacles), e.g. `EPSG:4326` (`[lon, lat]`) or "
            "`EPSG:32633`; a geographic CRS is converted to a metric frame. Omitted: a local "
            "metric frame.")
_FRAME_DOC = ("The metric CRS the map is stored in (a projected CRS in metres). Default: the "
              "given CRS when it is one, else the UTM zone of the map's centre.")
_MAX_ERROR_DOC = ("Mesh an error-bounded TIN of the grid instead of every cell: no cell's "
                  "height is further than this (metres) from the surface.")
_RESOLUTION_DOC = "Resample the grid to cells of this size (metres) first, averaging down."


class GeoOptions(StrictModel):
    """The geo-reference and mesh options a terrain takes (v1.2)."""

    crs: CrsName | None = Field(default=None, description=_CRS_DOC, examples=["EPSG:4326"])
    frame: CrsName | None = Field(default=None, description=_FRAME_DOC,
                                  examples=["EPSG:32633"])
    max_error: PositiveFloat | None = Field(default=None, description=_MAX_ERROR_DOC,
                                            examples=[0.1])
    resolution: PositiveFloat | None = Field(default=None, description=_RESOLUTION_DOC,
                                             examples=[0.5])


class Heightmap(StrictModel):
    """A regular grid of heights: `z[row][col]` is the height at
    `x = origin[0] + col*spacing_x`, `y = origin[1] + row*spacing_y`."""

    z: list[list[FiniteFloat]] = Field(
        min_length=2,
        description="Heights, one list per row (rows go north, columns go east); at least "
        "2x2 and rectangular.",
        examples=[[[0.1, 0.2], [0.3, 0.4]]],
    )
    spacing: PositiveFloat | Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)] = (
        Field(description="Grid step, one number or `[dx, dy]`.", examples=[0.25])
    )
    origin: Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)] = Field(
        default_factory=lambda: [0.0, 0.0],
        description="`[x, y]` of `z[0][0]`.",
        examples=[[0.0, 1.0]],
    )

    @field_validator("z")
    @classmethod
    def _rectangular(cls, z: list[list[float]]) -> list[list[float]]:
        cols = len(z[0])
        if cols < 2:
            raise ValueError("each row needs at least 2 heights")
        for row, values in enumerate(z):
            if len(values) != cols:
                raise ValueError(f"row {row} has {len(values)} heights, row 0 has {cols}")
        return z


class TriangleMesh(StrictModel):
    """An explicit triangle mesh."""

    vertices: list[Point3] = Field(
        min_length=3,
        description="`[x, y, z]` per vertex.",
        examples=[[[0, 0, 0], [1, 0, 0], [0, 1, 0]]],
    )
    faces: list[Annotated[list[VertexIndex], Field(min_length=3, max_length=3)]] = Field(
        min_length=1,
        description="Triangles as three 0-based vertex indices.",
        examples=[[[0, 1, 2]]],
    )


class Obstacle(StrictModel):
    """A simple polygon in the xy plane that robots may not enter."""

    id: str | None = Field(
        default=None, max_length=200, description="Optional label.", examples=["rock-1"]
    )
    polygon: list[Point] = Field(
        min_length=3,
        description="Ring of `[x, y]` vertices (z ignored), not repeated at the end.",
        examples=[[[2.0, 3.0], [3.0, 3.0], [3.0, 4.0]]],
    )


class MapCreate(GeoOptions):
    """A terrain to store: exactly one of `heightmap`, `points`, `mesh`."""

    name: str | None = Field(
        default=None, max_length=200, description="Human-readable label.", examples=["quarry-north"]
    )
    heightmap: Heightmap | None = Field(default=None, description="A regular height grid.")
    points: list[Point3] | None = Field(
        default=None,
        min_length=3,
        description="Scattered `[x, y, z]` samples, triangulated by Delaunay in the xy plane.",
        examples=[[[0.0, 1.0, 0.12], [0.5, 1.0, 0.2], [0.0, 1.5, 0.3]]],
    )
    mesh: TriangleMesh | None = Field(default=None, description="An explicit triangle mesh.")
    obstacles: list[Obstacle] = Field(
        default_factory=list, description="Polygons the robots may not enter."
    )
    max_slope_deg: Annotated[float, Field(strict=True, gt=0, le=90)] | None = Field(
        default=None,
        description="Faces steeper than this are impassable.",
        examples=[35.0],
    )

    model_config = ConfigDict(json_schema_extra=lambda schema: _one_terrain_form(schema))

    @model_validator(mode="after")
    def _exactly_one_source(self) -> Self:
        given = [k for k in ("heightmap", "points", "mesh") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of heightmap, points, mesh"
                + (f" (got {', '.join(given)})" if given else "")
            )
        ids = [o.id for o in self.obstacles if o.id is not None]
        if len(ids) != len(set(ids)):
            raise ValueError("obstacle ids must be unique")
        if self.heightmap is None and (self.max_error is not None or
                                       self.resolution is not None):
            raise ValueError("max_error and resolution apply to a heightmap")
        return self

    @property
    def source(self) -> Literal["heightmap", "points", "mesh"]:
        """Which of the three terrain forms this upload uses."""
        if self.heightmap is not None:
            return "heightmap"
        return "points" if self.points is not None else "mesh"


TERRAIN_FORMS = ("heightmap", "points", "mesh")
"""The three forms of a terrain in `POST /v1/maps`; a body gives exactly one."""

QUICK_START_MAP: dict[str, Any] = {
    "name": "quarry-north",
    "heightmap": {"z": [[0, 0, 0, 0], [0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 0]],
                  "spacing": 1.0, "origin": [0, 0]},
    "obstacles": [{"id": "rock-1", "polygon": [[1.2, 1.2], [1.8, 1.2], [1.8, 1.8]]}],
    "max_slope_deg": 60,
}
"""The README's quick-start map: a 4 x 4 grid with a hill and a rock (the examples of the
other requests are on it)."""

QUICK_START_MAP_ID = "m_34ed50520906"
"""The content-derived id of :data:`QUICK_START_MAP`, as the service stores it."""


def _one_terrain_form(schema: dict[str, Any]) -> None:
    """Say in :class:`MapCreate`'s JSON schema what its validator checks: the body is
    ``oneOf`` three objects, each with every other field, its own terrain form (required,
    not null) and the other two forms absent or null."""
    properties = schema.pop("properties")
    required = schema.pop("required", [])
    closed = schema.pop("additionalProperties", False)
    schema.pop("type", None)
    variants = []
    for form in TERRAIN_FORMS:
        given = {k: v for k, v in properties[form].items() if k not in ("anyOf", "default")}
        given.update(next(b for b in properties[form]["anyOf"] if b != {"type": "null"}))
        absent = {other: {"type": "null", "description": f"Not given with `{form}`."}
                  for other in TERRAIN_FORMS if other != form}
        variants.append({
            "title": f"MapFrom{form.capitalize()}",
            "description": f"A terrain given as `{form}`.",
            "type": "object",
            "properties": {**properties, form: given, **absent},
            "required": [*required, form],
            "additionalProperties": closed,
        })
    schema["oneOf"] = variants
    schema["examples"] = [QUICK_START_MAP]


class ImportOptions(GeoOptions):
    """The `options` part of `POST /v1/maps/import`: what a terrain file does not hold."""

    name: str | None = Field(
        default=None, max_length=200, description="Human-readable label.", examples=["quarry-north"]
    )
    obstacles: list[Obstacle] = Field(
        default_factory=list, description="Polygons the robots may not enter."
    )
    max_slope_deg: Annotated[float, Field(strict=True, gt=0, le=90)] | None = Field(
        default=None,
        description="Faces steeper than this are impassable.",
        examples=[35.0],
    )

    @model_validator(mode="after")
    def _unique_obstacle_ids(self) -> Self:
        ids = [o.id for o in self.obstacles if o.id is not None]
        if len(ids) != len(set(ids)):
            raise ValueError("obstacle ids must be unique")
        return self


class Bounds(BaseModel):
    """Axis-aligned bounding box of the surface."""

    min: list[float] = Field(description="`[x, y, z]` minimum.", examples=[[0, 1, -0.4]])
    max: list[float] = Field(description="`[x, y, z]` maximum.", examples=[[16, 17, 1.9]])


class MapCRS(BaseModel):
    """Where a map lies on Earth."""

    source: str = Field(description="The CRS the terrain came in.", examples=["EPSG:4326"])
    frame: str = Field(description="The metric CRS of the map's coordinates.",
                       examples=["EPSG:32614"])


class MapMeta(BaseModel):
    """Metadata of a stored map."""

    map_id: str = Field(
        description="Content-derived id, `m_` + 12 hex digits.",
        examples=[QUICK_START_MAP_ID],
        pattern=r"^m_[0-9a-f]{12}$",
    )
    name: str | None = Field(default=None, examples=["quarry-north"])
    vertices: int = Field(description="Mesh vertices.", examples=[4225])
    faces: int = Field(description="Mesh triangles.", examples=[8192])
    passable_faces: int = Field(description="Triangles a robot may cross.", examples=[8011])
    obstacles: int = Field(description="Number of obstacle polygons.", examples=[1])
    bounds: Bounds
    created_at: str = Field(
        description="UTC time of the first upload (RFC 3339).", examples=["2026-12-13T18:00:00Z"],
        json_schema_extra=DATE_TIME,
    )
    source: Literal["heightmap", "points", "mesh"] | None = Field(
        default=None, description="Which terrain form was uploaded.", examples=["heightmap"]
    )
    crs: MapCRS | None = Field(default=None, description="The map's CRS and metric frame "
                               "(null: a local metric frame).")
    max_error: float | None = Field(default=None, description="The TIN's error bound "
                                    "(metres; null: every cell is a vertex).", examples=[0.1])
    resolution: float | None = Field(default=None, description="The cell size the grid was "
                                     "resampled to (metres; null: its own).", examples=[0.5])


class MapList(BaseModel):
    """All stored maps."""

    maps: list[MapMeta]
