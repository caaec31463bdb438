"""Studies: many independent cells on a local process pool or a Ray cluster, resumable
(:mod:`uavarm.studies.runner`)."""

from uavarm.studies.runner import (
    BACKENDS,
    Cell,
    CellFailure,
    CellOutput,
    Study,
    StudyError,
    StudyInterrupted,
    StudyResult,
    check_address,
    check_backend,
    file_digest,
    run_study,
)

__all__ = ["BACKENDS", "Cell", "CellFailure", "CellOutput", "Study", "StudyError",
           "StudyInterrupted", "StudyResult", "check_address", "check_backend", "file_digest",
           "run_study"]
