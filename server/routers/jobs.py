from __future__ import annotations

from fastapi import APIRouter

from schemas.errors import ErrorBody, NotFoundError
from schemas.jobs import JobPublic
from server.dependencies import DbDep, Reader, StateDep
from server.views import upload_job_public

router = APIRouter(prefix="/api/jobs", tags=["jobs"])


@router.get("/{job_id}", response_model=JobPublic, responses={404: {"model": ErrorBody}})
def get_job(job_id: str, db: DbDep, state: StateDep, _who: Reader) -> JobPublic:
    """The job; a map upload's ``build_map`` job includes the navigation job it queues (``nav_job_id``)."""
    row = db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
    if row is None:
        raise NotFoundError(f"there is no job {job_id!r}", code="job_not_found")
    return upload_job_public(db, row, state.settings.nav)
