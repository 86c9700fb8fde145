from __future__ import annotations

from fastapi import APIRouter

from schemas.errors import ErrorBody, NotFoundError
from schemas.jobs import JobPublic
from server.dependencies import DbDep, Reader
from server.views import job_public

router = APIRouter(prefix="/api/jobs", tags=["jobs"])


@router.get("/{job_id}", response_model=JobPublic, responses={404: {"model": ErrorBody}})
def get_job(job_id: str, db: DbDep, _who: Reader) -> JobPublic:
    row = db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
    if row is None:
        raise NotFoundError(f"there is no job {job_id!r}", code="job_not_found")
    return job_public(row)
