"""The `rbmtransfer run` and `validate` jobs: the paper's experiments and the transfer matrix.

Each `run` job is a `job.JobSpec` run by `job.run_job` (planning, chunks, resume, progress,
records, summary, plots, writing): `ip_cp_job`, `mc_cp_job` (`figures`: paper Figures 3
and 4), `robustness_job` (`robustness`: Figures 5 and 6), `matrix_job` (`matrix`: the guarded
search on every built-in pair). `validate` holds the solvers' external checks.
"""
from rbmtransfer.jobs.figures import ip_cp_job, mc_cp_job
from rbmtransfer.jobs.matrix import matrix_job
from rbmtransfer.jobs.robustness import robustness_job

__all__ = ["ip_cp_job", "mc_cp_job", "matrix_job", "robustness_job"]
