"""The paper's experiments as CLI jobs (`rbmtransfer run ...`).

- `ip_cp_job`, `mc_cp_job` (`rbmtransfer.experiments.figures`): paper Figures 3 and 4,
  Inverted Pendulum -> Cart-Pole and Mountain Car -> Cart-Pole, with their controls; their
  sizes in `preset`, the per-seed code in `offline` and `online`.
- `robustness_job` (`rbmtransfer.experiments.robustness`): Figures 5 and 6.
- `matrix_job` (`rbmtransfer.experiments.matrix`): the guarded search on every built-in pair.
- `report`: the summary statistics and JSON writing the jobs share.
- `checkpoint`: the jobs' per-seed partial results after every chunk and `--resume`.
"""
from rbmtransfer.experiments.figures import ip_cp_job, mc_cp_job
from rbmtransfer.experiments.matrix import matrix_job
from rbmtransfer.experiments.robustness import robustness_job

__all__ = ["ip_cp_job", "mc_cp_job", "matrix_job", "robustness_job"]
