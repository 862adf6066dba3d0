"""Sensitivity and calibration studies: the seed's Monte Carlo, Sobol indices, calibration.

Samples run serially, on a local process pool (default) or on a Dask cluster
(:mod:`.execution`); results go to an on-disk store as they finish, so a study resumes
where it stopped.
"""

from .execution import SCHEDULER_ENV, ExecutionPlan, Runner, SampleStore, StudyError, plan_execution
from .montecarlo import run_monte_carlo

__all__ = ["ExecutionPlan", "Runner", "SampleStore", "StudyError", "SCHEDULER_ENV", "plan_execution", "run_monte_carlo"]
