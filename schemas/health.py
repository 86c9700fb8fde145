from __future__ import annotations

from typing import Literal

from schemas.common import WireModel


class Health(WireModel):
    status: Literal["ok"]
    version: str
