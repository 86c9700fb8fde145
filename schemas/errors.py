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

    def __init__(self, message: str, *, code: str | None = None, details: Any = None):
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        self.details = details

    def body(self) -> ErrorBody:
        return ErrorBody(error=ErrorInfo(code=self.code, message=self.message, details=self.details))


class InputError(NavtilesError):
    """The client sent something unusable (a bad file, a bad parameter): 400."""

    status = 400
    code = "invalid_input"


class UnprocessableError(NavtilesError):
    """Well-formed JSON with invalid entries or fields: 422, ``details`` lists each problem."""

    status = 422
    code = "validation_error"


class TooLargeError(InputError):
    """An upload beyond a configured size or point limit: 413."""

    status = 413
    code = "too_large"


class NotFoundError(NavtilesError):
    status = 404
    code = "not_found"


class ConflictError(NavtilesError):
    status = 409
    code = "conflict"


class AuthError(NavtilesError):
    status = 401
    code = "unauthorized"


class ForbiddenError(NavtilesError):
    status = 403
    code = "forbidden"
