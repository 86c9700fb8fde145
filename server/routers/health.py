from __future__ import annotations

from fastapi import APIRouter, Depends

from schemas.auth import Identity
from schemas.errors import ErrorBody
from schemas.health import Health
from server.dependencies import get_identity
from server.version import VERSION

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=Health)
def health() -> Health:
    return Health(status="ok", version=VERSION)


@router.get("/me", response_model=Identity, responses={401: {"model": ErrorBody}})
def me(identity: Identity = Depends(get_identity)) -> Identity:
    """Who the key in the Authorization header belongs to."""
    return identity
