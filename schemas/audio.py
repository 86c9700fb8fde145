from __future__ import annotations

from pydantic import Field

from schemas.common import WireModel


class AudioAccepted(WireModel):
    """Answer of ``POST /api/sensors/{sensor_id}/audio``: the clip is stored and queued for analysis."""

    job_id: str
    clip_id: str


class ClipPublic(WireModel):
    id: str
    sensor_id: str
    filename: str
    media_type: str
    bytes: int
    duration_s: float
    sample_rate: int
    start_time: str = Field(description="RFC 3339 time of the clip's first sample; events get start_time + onset_s")
    created_at: str
    audio_url: str = Field(description="where the clip itself is served")
    job: str | None = Field(None, description="id of the analysis job")
