"""Does the guard's choice rule (`guard.choice.choose`) keep every stored decision?

    python experiments/guard_rule_check.py [FOLDER ...]

For every seed of every per-pair file `matrix_<pair>.json` in the folders (default: the
committed matrices `experiments/results/matrix*`), the choice is recomputed from the stored
model returns, `teaches`, `holds_actions` (all held where a file predates it) and
`model_return_noise` by the rule `choose` applies: the admissible candidates
(`choice.admissible`), those tied with the best (`choice.tied`, with the stored noise),
then the first that teaches, else the first. A transfer the mapping refused (rule 2) leaves
the source-informed candidates out. `teaches` is recomputed for the constant-reward clause
(`choice.coverage`: a constant reward other than 0 teaches): a set stored without a terminal
row or a reward spread that holds every action holds one constant reward, which on the goal
targets (`TargetSpec.lower_is_better`: -1 a step) is negative, so it teaches; elsewhere that
constant is 0 (L&P) and the stored value stands. Files of pairs the matrix no longer has keep
their stored `teaches`. The stored noise is the noise of each difference from
the best admissible return; where the best differs the check is approximate, so it reports
the seeds that disagree rather than asserting. Then the guard arm of
`experiments/results/mc3d_transfer.json` (`mc3d_transfer_check`): whether the clause could
change any of its decisions.
"""
import glob
import json
import pathlib
import sys

import jax.numpy as jnp
import numpy as np

from rbmtransfer.guard.choice import SPREAD_RTOL, admissible, first_teaching, tied
from rbmtransfer.guard.settings import (
    CANDIDATES,
    REFUSED_BY_MAPPING,
    RULES,
    SOURCE_INFORMED,
    GuardConfig,
)
from rbmtransfer.jobs.matrix_pairs import PAIRS, TARGETS

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
MIN_GAIN = GuardConfig().min_gain  # the guard's default, which the matrix runs


def recomputed(seed: dict, goal: bool = False) -> int:
    """The choice the rule makes from one seed's stored guard fields (`goal`: the target
    pays -1 a step)."""
    g = lambda k: np.asarray(seed[".guard." + k], dtype=float)
    ret = g("model_returns")
    teaches = g("teaches").astype(bool)
    holds = (g("holds_actions").astype(bool) if ".guard.holds_actions" in seed
             else np.ones(len(CANDIDATES), bool))
    if goal:
        # coverage's spread test at a mean reward of -1: SPREAD_RTOL * (1 + |-1|).
        constant = (np.nan_to_num(g("terminal_fraction")) == 0) & (
            np.nan_to_num(g("reward_std")) <= 2 * SPREAD_RTOL)
        teaches = teaches | (holds & constant)
    if int(seed[".guard.rule"]) == REFUSED_BY_MAPPING:
        ret = _without_source(ret)
    return _choice(ret, teaches, holds, np.nan_to_num(g("model_return_noise")))


def _without_source(ret: np.ndarray) -> np.ndarray:
    """The returns with the source-informed candidates left out, as where the mapping
    refused the transfer."""
    return np.where([c in SOURCE_INFORMED for c in CANDIDATES], np.nan, ret)


def _choice(ret, teaches, holds, noise=None) -> int:
    """The guard's choice (`guard.choose`'s steps) from stored returns [c] (NaN: not
    compared), `teaches` and `holds` [c] and the stored noise [c] (None: `min_gain` alone)."""
    pool = admissible(jnp.asarray(~np.isnan(ret)), jnp.asarray(teaches), jnp.asarray(holds))
    close = tied(jnp.asarray(ret), pool, MIN_GAIN, None if noise is None else jnp.asarray(noise))
    return int(first_teaching(close, jnp.asarray(teaches)))


def main(folders) -> int:
    total = differ = 0
    for folder in folders:
        for f in sorted(glob.glob(str(pathlib.Path(folder) / "matrix_*.json"))):
            pair = pathlib.Path(f).stem[len("matrix_"):]
            goal = pair in PAIRS and TARGETS[PAIRS[pair][1]].lower_is_better
            for s, seed in json.loads(pathlib.Path(f).read_text())["per_seed"].items():
                total += 1
                choice = recomputed(seed, goal)
                if choice != int(seed[".guard.choice"]):
                    differ += 1
                    print(f"{f} seed {s}: stored {CANDIDATES[int(seed['.guard.choice'])]}, "
                          f"the rule gives {CANDIDATES[choice]}")
    print(f"{total} stored decisions, {differ} differ from the rule")
    return differ + mc3d_transfer_check()


def mc3d_transfer_check(path=RESULTS / "mc3d_transfer.json") -> int:
    """The guard arm of `experiments/mc3d_transfer.py`, which stores each seed's model
    returns, `teaches` and `holds_actions` but neither the sets' reward spread nor the
    returns' noise. The constant-reward clause can only make a set that holds every action
    teach, so the choice is recomputed at both ends (`teaches` as stored; every set that
    holds every action teaching), ties by `min_gain` alone (the stored noise is missing, so
    a tie within the noise can make the stored choice differ from both ends alike). A
    decision whose two ends agree does not depend on the clause. Returns the number of
    decisions whose ends differ."""
    if not pathlib.Path(path).exists():
        return 0
    total = depends = unlike_stored = 0
    for row in json.loads(pathlib.Path(path).read_text())["rows"]:
        g = row["guard"]
        field = lambda k: np.asarray([g[k][c] for c in CANDIDATES], dtype=float)
        ret, holds = field("model_returns"), field("holds_actions").astype(bool)
        if g["rule"] == RULES[REFUSED_BY_MAPPING]:
            ret = _without_source(ret)
        stored = field("teaches").astype(bool)
        ends = [_choice(ret, teaches, holds) for teaches in (stored, stored | holds)]
        total += 1
        unlike_stored += ends[0] != CANDIDATES.index(g["choice"])
        if ends[0] != ends[1]:
            depends += 1
            print(f"{path} seed {row['seed']} budget {row['budget']}: the clause moves the "
                  f"choice from {CANDIDATES[ends[0]]} to {CANDIDATES[ends[1]]}")
    print(f"{path}: {total} stored decisions, {depends} that the constant-reward clause "
          f"could change ({unlike_stored} differ from the stored choice without the stored "
          f"noise)")
    return depends


if __name__ == "__main__":
    main(sys.argv[1:] or sorted(glob.glob(str(RESULTS / "matrix*"))))
