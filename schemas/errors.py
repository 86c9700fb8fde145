"""The error body of every 4xx/5xx answer, and the one exception hierarchy behind it.

Domain code (workers/, tiles/, server/) raises a subclass of :class:`NavtilesError`;
``server/errors.py`` turns it into ``{"error": {"code", "message", "details"}}`` with the
status the class names. Codes are stable snake_case strings clients may switch on.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class ErrorInfo(BaseModel):
    code: str = Field(description="stable snake_case error code")
    message: str = Field(description="what went wrong and what to do about it")
    details: Any = None


class ErrorBody(BaseModel):
    error: ErrorInfo


class NavtilesError(Exception):
    """Base of all domain errors. ``status`` is the HTTP status the server answers with."""

    status: int = 500
    code: str = "internal_error"

    def __init_subclass__(cls, *, status: int | None = None, code: str | None = None, **kwargs: Any) -> None:
        """``class NotFoundError(NavtilesError, status=404, code="not_found")``: a subclass names its status
        and default code in its header (or inherits them)."""
        super().__init_subclass__(**kwargs)
        if status is not None:
            cls.status = status
        if code is not None:
            cls.code = code

    def __init__(self, message: str, *, code: str | None = None, details: Any = None):
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        self.details = details

    def body(self) -> ErrorBody:
        return ErrorBody(error=ErrorInfo(code=self.code, message=self.message, details=self.details))


class InputError(NavtilesError, status=400, code="invalid_input"):
    """The client sent something unusable (a bad file, a bad parameter): 400."""


class UnprocessableError(NavtilesError, status=422, code="validation_error"):
    """Well-formed JSON with invalid entries or fields: 422, ``details`` lists each problem."""


class TooLargeError(InputError, status=413, code="too_large"):
    """An upload beyond a configured size or point limit: 413."""


class NotFoundError(NavtilesError, status=404, code="not_found"):
    """What the request names does not exist: 404."""


class ConflictError(NavtilesError, status=409, code="conflict"):
    """The request does not fit the current state of what it names (e.g. a map still being built): 409."""


class AuthError(NavtilesError, status=401, code="unauthorized"):
    """No key, or a key the server does not know: 401."""


class ForbiddenError(NavtilesError, status=403, code="forbidden"):
    """A valid key whose role may not do this: 403."""
