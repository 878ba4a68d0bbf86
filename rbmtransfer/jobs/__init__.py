"""The paper's experiments as CLI jobs (`rbmtransfer run ...`).

- `ip_cp_job`, `mc_cp_job` (`rbmtransfer.jobs.figures`): paper Figures 3 and 4,
  Inverted Pendulum -> Cart-Pole and Mountain Car -> Cart-Pole, with their controls; their
  sizes in `preset`, the per-seed code in `offline` and `online`.
- `robustness_job` (`rbmtransfer.jobs.robustness`): Figures 5 and 6.
- `matrix_job` (`rbmtransfer.jobs.matrix`): the guarded search on every built-in pair.
- `report`: the summary statistics and JSON writing the jobs share.
- `checkpoint`: the jobs' per-seed partial results after every chunk and `--resume`.
"""
from rbmtransfer.jobs.figures import ip_cp_job, mc_cp_job
from rbmtransfer.jobs.matrix import matrix_job
from rbmtransfer.jobs.robustness import robustness_job

__all__ = ["ip_cp_job", "mc_cp_job", "matrix_job", "robustness_job"]
