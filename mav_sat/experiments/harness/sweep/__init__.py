"""Sweeps: many independent training runs (and P1 solves) over local cores or a Ray cluster.

* :mod:`.engine`: tasks, atomic result files, resume, retries, progress (backend-agnostic);
* :mod:`.backends`: the local process pool and the Ray backend;
* :mod:`.grid`: the agents x rewards x runs grid, its seeds, ``--set`` overrides and the task
  functions (train a run, solve P1).

Used by ``mav-sat sweep`` and ``mav-sat reproduce``. Never imports MAVLink code.
"""

from mav_sat.experiments.harness.sweep.backends import BACKENDS, LocalBackend, RayBackend, default_workers, make_backend
from mav_sat.experiments.harness.sweep.engine import (
    SweepMismatchError,
    SweepReport,
    Task,
    TaskOutput,
    file_path,
    read_result,
    result_path,
    run_tasks,
)
from mav_sat.experiments.harness.sweep.grid import EVAL_SEED_OFFSET, Grid, Overrides, parse_overrides

__all__ = ["BACKENDS", "EVAL_SEED_OFFSET", "Grid", "LocalBackend", "Overrides", "RayBackend",
           "SweepMismatchError", "SweepReport", "Task", "TaskOutput", "default_workers", "file_path",
           "make_backend", "parse_overrides", "read_result", "result_path", "run_tasks"]
