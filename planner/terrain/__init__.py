"""Terrain meshes: meshing, the validation gate, point location, mesh topology and the
surfaces of robot profiles.

Conventions (written once, in :mod:`planner.terrain.mesh`): vertices are ``(N, 3)
float64``, faces ``(M, 3)`` integer indices, ``np.inf`` is unreachable and ``-1`` is
"none".
"""

from planner.terrain.locate import FaceLocator, Located
from planner.terrain.mesh import (
    TerrainMesh,
    face_slopes_deg,
    grid_faces,
    terrain_from_heightmap,
    terrain_from_mesh,
    terrain_from_points,
)
from planner.terrain.profile import Profile, profile_surface
from planner.terrain.shade import hillshade
from planner.terrain.tin import GridMesh, TINTooBig, fill_nodata, grid_mesh
from planner.terrain.topology import MeshTopology, build_topology
from planner.terrain.validation import (
    check_grid,
    check_mesh,
    check_points,
    check_polygons,
    check_query_points,
)

__all__ = [
    "FaceLocator",
    "GridMesh",
    "Located",
    "MeshTopology",
    "Profile",
    "TINTooBig",
    "TerrainMesh",
    "build_topology",
    "check_grid",
    "check_mesh",
    "check_points",
    "check_polygons",
    "check_query_points",
    "face_slopes_deg",
    "fill_nodata",
    "grid_faces",
    "grid_mesh",
    "hillshade",
    "profile_surface",
    "terrain_from_heightmap",
    "terrain_from_mesh",
    "terrain_from_points",
]
