"""HTTP routes: thin translation steps between the contract's schemas and the service."""

from service.api.routes.jobs import router as jobs_router
from service.api.routes.maps import router as maps_router
from service.api.routes.ops import router as ops_router
from service.api.routes.paths import router as paths_router
from service.api.routes.pictures import router as pictures_router
from service.api.routes.pictures import viewer_router
from service.api.routes.plan import router as plan_router

__all__ = ["jobs_router", "maps_router", "ops_router", "paths_router", "pictures_router",
           "plan_router", "viewer_router"]
