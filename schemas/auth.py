from __future__ import annotations

from typing import Literal

from schemas.common import WireModel

Role = Literal["admin", "operator", "ingest"]
ROLES: tuple[Role, ...] = ("admin", "operator", "ingest")


class Identity(WireModel):
    """Who a key belongs to: answered by ``GET /api/me``."""

    key_id: str
    role: Role
    sensor_ids: list[str]
