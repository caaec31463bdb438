"""Studies: many independent cells on a local process pool or a Ray cluster, resumable
(:mod:`uavarm.studies.runner`)."""

from uavarm.studies.runner import (
    BACKENDS,
    Cell,
    CellFailure,
    CellOutput,
    Study,
    StudyError,
    StudyIncomplete,
    StudyInterrupted,
    StudyResult,
    check_address,
    check_backend,
    run_study,
)

__all__ = ["BACKENDS", "Cell", "CellFailure", "CellOutput", "Study", "StudyError",
           "StudyIncomplete", "StudyInterrupted", "StudyResult", "check_address", "check_backend",
           "run_study"]
