"""Small shared wire types."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3, description="[x, y, z] in metres")]


class WireModel(BaseModel):
    """Base of every wire model: snake_case fields, unknown fields rejected on input."""

    model_config = ConfigDict(extra="forbid", json_schema_serialization_defaults_required=True)


class Bounds(WireModel):
    min: Vec3
    max: Vec3
