"""``create_app(settings)``: the only FastAPI application of navtiles."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from server.bodylimit import BodyLimit
from server.db import open_database
from server.dependencies import AppState
from server.errors import install_error_handlers
from server.jobs import WorkerPool
from server.methods import AllowedMethods
from server.middleware import TileFastPath
from server.routers import (
    audio,
    cells,
    events,
    exports,
    health,
    jobs,
    localize,
    maps,
    reports,
    routes,
    sensors,
    stream,
    tak,
    tiles,
    tiletokens,
    tours,
    updates,
)
from server.scratch import sweep
from server.settings import Settings
from server.updates import sync_links
from server.version import VERSION

log = logging.getLogger("navtiles")

REPO_WEB_DIST = Path(__file__).resolve().parent.parent / "web" / "dist"


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    db = open_database(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        settings.tmp_dir.mkdir(parents=True, exist_ok=True)
        db.migrate()
        with db.connect() as conn:
            sweep(settings, conn)
            sync_links(conn, settings.maps_dir)
        pool = WorkerPool(settings, db, settings.workers)
        pool.start()
        app.state.pool = pool
        pusher = tak.start_tak_pusher(app)
        try:
            yield
        finally:
            if pusher is not None:
                pusher.stop()
            pool.stop()

    app = FastAPI(
        title="navtiles",
        version=VERSION,
        summary="Planar city maps as OGC 3D Tiles, streamed cell by cell to drones where GPS fails.",
        lifespan=lifespan,
        telemetry=None if settings.otel else {"tracing": False, "metrics": False, "logs": False},
    )
    app.state.navtiles = AppState(settings=settings, db=db)
    install_error_handlers(app)
    for module in (health, maps, exports, cells, stream, jobs, tiles, tiletokens, sensors, reports, events, tak, audio,
                   tours, localize, routes, updates):
        app.include_router(module.router)
    # 405s with every method of the path in Allow (innermost: never on the tile fast path's way)
    app.add_middleware(AllowedMethods, routes=app.router.routes)
    # the cell and delta tiles' successful answers, before routing (inside CORS, added after it)
    app.add_middleware(TileFastPath, state=app.state.navtiles)
    # body limits before any route reads a body (inside CORS, so a 413 carries its headers)
    app.add_middleware(BodyLimit, settings=settings)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["GET", "HEAD", "POST", "DELETE"],
            allow_headers=["Authorization", "Content-Type", "If-None-Match"],
            expose_headers=["ETag", "Content-Encoding", "Content-Length", "Cache-Control"], max_age=600)

    base_openapi = app.openapi
    app.openapi = lambda: _openapi(app, base_openapi)  # type: ignore[method-assign]

    dist = settings.web_dist or REPO_WEB_DIST
    if (dist / "index.html").is_file():
        app.mount("/", StaticFiles(directory=dist, html=True), name="web")
    else:
        @app.get("/", include_in_schema=False)
        def viewer_missing() -> JSONResponse:
            return JSONResponse(status_code=503, content={"error": {
                "code": "viewer_not_built",
                "message": f"the viewer is not built ({dist} has no index.html); run `make web` or `make run`",
                "details": None}})
    return app


_BODY_ERRORS = {
    "400": "the body could not be parsed (not JSON, or not the multipart form described)",
    "413": "the body is over the server's limit for this route (refused while it streams in)",
}


def _openapi(app: FastAPI, base) -> dict:
    """FastAPI's document, plus what every route with a body may answer (server/bodylimit.py, the parser)."""
    if app.openapi_schema is None:
        doc = base()
        for item in doc.get("paths", {}).values():
            for op in item.values():
                if isinstance(op, dict) and "requestBody" in op:
                    responses = op.setdefault("responses", {})
                    for status, text in _BODY_ERRORS.items():
                        responses.setdefault(status, {"description": text, "content": {"application/json": {
                            "schema": {"$ref": "#/components/schemas/ErrorBody"}}}})
        app.openapi_schema = doc
    return app.openapi_schema
