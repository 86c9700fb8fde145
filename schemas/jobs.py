from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.common import WireModel
from schemas.errors import ErrorInfo

JobState = Literal["queued", "running", "succeeded", "failed"]
JobKind = Literal["build_map", "build_nav", "analyze_audio", "update_map"]


class JobPublic(WireModel):
    id: str
    map_id: str | None
    clip_id: str | None = Field(None, description="the audio clip an analyze_audio job reads")
    kind: JobKind
    state: JobState
    stage: str = Field(description="the pipeline stage running or last run, e.g. 'tiles'")
    progress: float = Field(ge=0.0, le=1.0)
    error: ErrorInfo | None = None
    attempts: int = Field(ge=0, description="how many times a worker has claimed this job")
    created_at: str
    started_at: str | None = None
    finished_at: str | None = None
    nav_job_id: str | None = Field(
        None, description="of a build_map job on a server that builds navigation cells: the build_nav job "
                          "it queued for its map, whose state, stage, progress and error this job's include "
                          "(it succeeds once the map's cells, PVS, LOD and cell tiles are built too)")
