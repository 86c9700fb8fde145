"""One table from exceptions to HTTP answers; every error body is ``{"error": {code, message, details}}``."""

from __future__ import annotations

import errno
import logging
import sqlite3

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from schemas.errors import ErrorBody, ErrorInfo, NavtilesError
from server.dependencies import refusal_before_body

log = logging.getLogger("navtiles")

_HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    405: "method_not_allowed",
    406: "not_acceptable",
    413: "too_large",
    415: "unsupported_media_type",
}


def error_response(status: int, code: str, message: str, details=None, headers=None) -> JSONResponse:
    body = ErrorBody(error=ErrorInfo(code=code, message=message, details=details))
    return JSONResponse(body.model_dump(), status_code=status, headers=headers)


async def _navtiles_error(_request: Request, exc: NavtilesError) -> JSONResponse:
    headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else getattr(exc, "headers", None)
    return error_response(exc.status, exc.code, exc.message, exc.details, headers)


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    if any(e.get("type") == "json_invalid" for e in exc.errors()):  # seen before the key: check it first
        refusal = await run_in_threadpool(refusal_before_body, request)
        if refusal is not None:
            return await _navtiles_error(request, refusal)  # type: ignore[arg-type]
    details = [
        {"field": ".".join(str(p) for p in e.get("loc", ()) if p != "body"), "problem": e.get("msg"),
         "type": e.get("type")}
        for e in exc.errors()
    ]
    return error_response(422, "validation_error", "the request has invalid fields; see details", details)


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    if exc.status_code == 404:
        # a path that names no route: its own code, so clients can tell "no such route" from "no such
        # resource" (map_not_found, cell_not_found, ...) while the body keeps the one error shape
        return error_response(404, "route_not_found", f"there is no route {request.url.path[:200]!r}; "
                              "/docs and schemas/openapi.json list the API", {"path": request.url.path[:200]})
    if exc.status_code == 400 and exc.detail == "There was an error parsing the body":
        return error_response(400, "malformed_body", "the request body could not be parsed: send JSON "
                              "(Content-Type: application/json) as the route's schema describes")
    code = _HTTP_CODES.get(exc.status_code, "http_error")
    return error_response(exc.status_code, code, str(exc.detail), None, getattr(exc, "headers", None))


def storage_full(exc: BaseException) -> bool:
    """Whether ``exc`` (or what caused it) is the disk or the database running out of space."""
    cause: BaseException | None = exc
    while cause is not None:
        if isinstance(cause, OSError) and cause.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if isinstance(cause, sqlite3.Error) and (getattr(cause, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL
                                               or "disk is full" in str(cause)):
            return True
        if getattr(cause, "sqlstate", None) == "53100":  # PostgreSQL's disk_full (psycopg.errors.DiskFull)
            return True
        cause = cause.__cause__ or cause.__context__
    return False


STORAGE_FULL_MESSAGE = ("the server's data directory is full; nothing of this request was stored. Free space "
                        "(delete maps or clips) or grow the volume, then send it again")


async def _storage_error(_request: Request, exc: Exception) -> JSONResponse:
    """OSError and sqlite3.Error: 507 when the disk is full, else what any other failure gets (500)."""
    if storage_full(exc):
        log.error("storage full: %s", exc)
        return error_response(507, "storage_full", STORAGE_FULL_MESSAGE)
    raise exc


async def _unhandled(_request: Request, exc: Exception) -> JSONResponse:
    if storage_full(exc):
        log.error("storage full: %s", exc)
        return error_response(507, "storage_full", STORAGE_FULL_MESSAGE)
    if isinstance(exc, ClientDisconnect):  # the client left (or server/bodylimit.py cut its body short)
        log.info("client disconnected before its request was read")
        return error_response(400, "client_disconnected", "the request body ended early")
    log.exception("unhandled error", exc_info=exc)
    return error_response(500, "internal_error", "the server failed unexpectedly; the log has the details")


def _pg_errors() -> tuple[type[Exception], ...]:
    try:
        import psycopg
    except ImportError:
        return ()
    return (psycopg.Error,)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(NavtilesError, _navtiles_error)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http_error)  # type: ignore[arg-type]
    kinds: tuple[type[Exception], ...] = (OSError, sqlite3.Error, *_pg_errors())
    for kind in kinds:
        app.add_exception_handler(kind, _storage_error)
    app.add_exception_handler(Exception, _unhandled)
