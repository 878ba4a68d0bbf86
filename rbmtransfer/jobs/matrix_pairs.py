"""The transfer matrix's pairs of tasks: sources, targets, sizes (`MatrixPreset`) and each
pair's static objects (`make_pair_setup`)."""
from __future__ import annotations

import importlib.util
from typing import Any, Callable, NamedTuple

from rbmtransfer import guard as _guard
from rbmtransfer import tasks
from rbmtransfer.align.search.search import search_mapping
from rbmtransfer.align.search.settings import SearchConfig
from rbmtransfer.baselines.hand_coded import hand_coded_mapping
from rbmtransfer.jobs import validate_acrobot, validate_mc, validate_mc3d
from rbmtransfer.jobs.validate import LP_CONFIG
from rbmtransfer.rl.basis import (
    acrobot_basis,
    cartpole_basis,
    lp_pendulum_basis,
    mountain_car_3d_basis,
    mountain_car_basis,
)
from rbmtransfer.rl.lspi import LSPIConfig
from rbmtransfer.tasks import acrobot

__all__ = ["DEVELOPMENT", "PAIRS", "ROWS", "SKIPPED", "SMALL", "SOURCES", "TARGETS",
           "MatrixPreset", "PairSetup", "SourceSpec", "TargetSpec", "check_pairs", "learner",
           "make_pair_setup", "missing_package", "scaled"]

ROWS = ("random", "guarded", "unguarded", "search_plus_target", "hand_coded")


class SourceSpec(NamedTuple):
    """A source task and how its near-optimal policy is learnt.

    Attributes:
        task: its name in reports; the `tasks.make` name (preset "paper") unless `make`.
        policy: "sarsa" (`rl.sarsa.source_policy`, validated by `rbmtransfer validate sarsa`),
          "lspi_random" (LSPI on `lspi_episodes` random episodes, the setting validated by
          `rbmtransfer validate lspi`: about 2850 balancing steps at 1000 episodes) or
          "pump" (the hand-written `pump(_, s)`, the reference its `validate_goal` learner
          is measured against).
        n_random: random source triplets the search learns from.
        pump: the "pump" policy (None for the others).
        num_envs: environments the random and the greedy source samples are drawn from
          (None: the samplers' defaults, 256 and 100). A goal task's episodes last 100-260
          steps, so its samples come from 8 environments, long enough to leave the start
          and reach the goal (as `experiments/mc3d_transfer.py` draws Mountain Car 2D's);
          100 environments of a few dozen steps each never leave the valley.
        make: `make() -> (task, params)` for a task `tasks.make` does not build (None:
          `tasks.make(task)`).
        needs: an optional package the source needs (None: none).
    """
    task: str
    policy: str
    n_random: int
    lspi_episodes: int = 1000
    pump: Callable | None = None
    num_envs: int | None = None
    make: Callable[[], tuple] | None = None
    needs: str | None = None


class TargetSpec(NamedTuple):
    """A target task and its validated learner.

    Attributes:
        label: the name in pair names and reports.
        make: `make() -> (task, params)` (host side, once).
        learner: "cartpole" (Cart-Pole's RBF basis, ridge 1e-3, Cholesky, as in `run ip-cp`),
          "lp" (`validate.LP_CONFIG`: the L&P basis, ridge 1e-8, QR; the default ridge
          leaves 1500 random samples near 50 steps), "mc3d" (`validate_mc3d.MC3D_CONFIG`
          on `mountain_car_3d_basis()`, validated by `rbmtransfer validate mc3d`), "mc"
          (`validate_mc.MC_CONFIG` on `mountain_car_basis()`, `rbmtransfer validate mc`) or
          "acrobot" (`validate_acrobot.ACROBOT_CONFIG` on `acrobot_basis()`, `rbmtransfer
          validate acrobot`).
        n_samples: samples per row (transferred or random).
        n_random: random target triplets the search and the guard learn from.
        num_envs: environments the random target samples are drawn from (L&P: 16, since
          256 environments of a few steps each stop before the pendulum falls).
        needs: an optional package the target needs (None: none).
        bimodal: its runs end at the cap or within a few steps (L&P), so a mean hides what
          matters: the reports give the success rate (seeds at the cap) beside it.
        lower_is_better: its steps are steps to a goal (the Mountain Cars), so fewer is
          better; the others count steps balanced. The reports and goals read a row as
          better or worse than random by it; the paired differences stay row minus random.
        guard_horizon: the guard's model-rollout horizon where the default cannot tell the
          candidates apart (None: `GuardConfig()`'s). Mountain Car 3D: 4000, its own
          horizon, since no policy reaches its goal within the default 200 steps and every
          candidate's model return would tie (seen on `experiments/mc3d_transfer.py`'s
          development seeds). Mountain Car: 1000, the cap it was validated at, since its
          validated policies reach the goal in 110-520 steps. Acrobot: 500, its own
          horizon (its validated policies reach the goal in 80-100 steps).
    """
    label: str
    make: Callable[[], tuple]
    learner: str
    n_samples: int
    n_random: int
    num_envs: int
    needs: str | None = None
    bimodal: bool = False
    lower_is_better: bool = False
    guard_horizon: int | None = None


def _gymnax_cartpole():
    try:
        import gymnax
    except ImportError as err:
        raise ValueError("the pair needs gymnax (pip install 'rbmtransfer[gymnax]'); "
                         "choose other pairs with --pairs") from err
    env, env_params = gymnax.make("CartPole-v1")
    return tasks.from_gymnax(env, env_params, action_values=[-10.0, 10.0])


SOURCES = {
    "ip": SourceSpec("pendulum", "sarsa", 3000),
    "mc": SourceSpec("mountain_car", "sarsa", 4000, num_envs=8),
    "lp": SourceSpec("lp_pendulum", "lspi_random", 3000),
    # RL-Library's Mountain Car 3D; its source policy pumps one axis, then the other (258
    # steps to the goal, `rbmtransfer validate mc3d`).
    "mc3d": SourceSpec("mountain_car_3d", "pump", 4000, pump=validate_mc3d.pump_policy,
                       num_envs=8),
    # gymnax's Acrobot; its source policy pumps the first joint (88 steps to the goal,
    # `rbmtransfer validate acrobot`). Drawn as the other goal sources are (8 environments).
    "acrobot": SourceSpec("acrobot", "pump", 4000, pump=validate_acrobot.pump_policy,
                          num_envs=8, make=acrobot.gymnax_acrobot, needs="gymnax"),
}
TARGETS = {
    "cp": TargetSpec("cp", lambda: tasks.make("cartpole"), "cartpole", 5000, 2000, 256),
    "cpgym": TargetSpec("cpgym", lambda: tasks.make("cartpole", "gymnasium"), "cartpole",
                        5000, 2000, 256),
    "gxcp": TargetSpec("gxcp", _gymnax_cartpole, "cartpole", 5000, 2000, 256, "gymnax"),
    "lp": TargetSpec("lp", lambda: tasks.make("lp_pendulum"), "lp", 1500, 1500, 16,
                     bimodal=True),
    # As experiments/mc3d_transfer.py sets it up on its development seeds 500-504: 2000
    # samples from 8 environments (random episodes solved 4 of those 5 seeds there, so the
    # budget is neither hopeless nor saturated), 3000 random rows for the search.
    "mc3d": TargetSpec("mc3d", lambda: tasks.make("mountain_car_3d"), "mc3d", 2000, 3000, 8,
                       lower_is_better=True, guard_horizon=4000),
    # gymnasium's three-action Mountain Car, its episodes ended at its 200-step horizon;
    # the sizes are Mountain Car 3D's (not chosen on this target).
    "mcgym": TargetSpec("mcgym", lambda: tasks.make("mountain_car", "gymnasium"), "mc", 2000,
                        3000, 8, lower_is_better=True, guard_horizon=1000),
    # gymnax's Acrobot with validate acrobot's learner and samples (random actions from its
    # starts in 256 environments); the sizes are Mountain Car 3D's (not chosen on this
    # target). Random samples alone solve it (about 90 steps at 2000).
    "acrobot": TargetSpec("acrobot", acrobot.gymnax_acrobot, "acrobot", 2000, 3000,
                          validate_acrobot.NUM_ENVS, "gymnax", lower_is_better=True,
                          guard_horizon=500),
}
# pair -> (source, target, hand-coded action sign or None). The hand-coded map copies the
# angle and angular velocity and sets the cart at rest; its sign maps an action to the one
# with the same effect on the pole (a pendulum torque raises theta_ddot, an L&P or Cart-Pole
# force lowers it; `baselines.hand_coded`).
PAIRS = {
    "ip-cp": ("ip", "cp", -1.0),
    "mc-cp": ("mc", "cp", None),
    "lp-cp": ("lp", "cp", 1.0),
    "ip-cpgym": ("ip", "cpgym", -1.0),
    "lp-cpgym": ("lp", "cpgym", 1.0),
    "ip-gxcp": ("ip", "gxcp", -1.0),
    "ip-lp": ("ip", "lp", None),
    "mc-lp": ("mc", "lp", None),
    "mc-mc3d": ("mc", "mc3d", None),
    "mc3d-mcgym": ("mc3d", "mcgym", None),
    "mc-mcgym": ("mc", "mcgym", None),
    "ip-mcgym": ("ip", "mcgym", None),
    "lp-mcgym": ("lp", "mcgym", None),
    "mc3d-cp": ("mc3d", "cp", None),
    "mc3d-lp": ("mc3d", "lp", None),
    "mc-cpgym": ("mc", "cpgym", None),
    "mc3d-cpgym": ("mc3d", "cpgym", None),
    "lp-gxcp": ("lp", "gxcp", 1.0),
    "mc-gxcp": ("mc", "gxcp", None),
    "mc3d-gxcp": ("mc3d", "gxcp", None),
    "ip-mc3d": ("ip", "mc3d", None),
    "lp-mc3d": ("lp", "mc3d", None),
    "acrobot-cp": ("acrobot", "cp", None),
    "acrobot-cpgym": ("acrobot", "cpgym", None),
    "acrobot-gxcp": ("acrobot", "gxcp", None),
    "acrobot-lp": ("acrobot", "lp", None),
    "acrobot-mc3d": ("acrobot", "mc3d", None),
    "acrobot-mcgym": ("acrobot", "mcgym", None),
    "ip-acrobot": ("ip", "acrobot", None),
    "mc-acrobot": ("mc", "acrobot", None),
    "lp-acrobot": ("lp", "acrobot", None),
    "mc3d-acrobot": ("mc3d", "acrobot", None),
}
# The cells of SOURCES x TARGETS that are not pairs, and why.
SKIPPED = {
    "lp-lp": "the source is the target task: nothing to transfer",
    "mc3d-mc3d": "the source is the target task: nothing to transfer",
    "acrobot-acrobot": "the source is the target task: nothing to transfer",
}
# The pairs and seeds the guard's rules and settings were chosen on
# (`experiments/dev_guard.py`; mc3d-mcgym's: the goal sources' 8 environments and the
# teaching rule's tie, seen on its seeds 500-502); the matrix's own seeds are never among
# them.
DEVELOPMENT = {"pairs": ("ip-cp", "lp-cp", "ip-lp", "ip-cpgym", "mc-cp", "mc-lp",
                         "mc3d-mcgym"),
               "seeds": {"ip-cp": (500, 501, 502), "lp-cp": (500, 501, 502),
                         "ip-lp": (500, 501, 502), "ip-cpgym": (500, 501, 502),
                         "mc-cp": (500, 501, 502, 503, 504),
                         "mc-lp": (500, 501, 502, 503, 504),
                         "mc3d-mcgym": (500, 501, 502)}}


class MatrixPreset(NamedTuple):
    """Sizes of the matrix (hashable, static under jit); `small` shrinks them for a smoke run.

    Attributes:
        n_eval_starts: real target starts each greedy policy is evaluated from.
        cap: evaluation step cap.
        lspi_max_iterations: the Cart-Pole learner's LSPI iteration cap (the `run ip-cp`
          experiments'); the L&P learner keeps its validated 20 (`validate.LP_CONFIG`)
          below it.
        scale: sample counts are multiplied by it (1 for the real run).
        sarsa_episodes: SARSA episodes (None: the validated default).
    """
    n_eval_starts: int = 10
    cap: int = 3000
    lspi_max_iterations: int = 40
    scale: float = 1.0
    sarsa_episodes: int | None = None


def scaled(n: int, p: MatrixPreset, least: int = 40) -> int:
    """A sample count at the preset's scale (at least `least`)."""
    return max(int(round(n * p.scale)), least)


SMALL = MatrixPreset(n_eval_starts=2, cap=100, lspi_max_iterations=4, scale=0.08, sarsa_episodes=3)


def missing_package(pair: str) -> str | None:
    """The package a pair needs (its source's or its target's) and this environment lacks
    (None: it can run)."""
    s_name, t_name, _ = PAIRS[pair]
    for needs in (SOURCES[s_name].needs, TARGETS[t_name].needs):
        if needs and importlib.util.find_spec(needs) is None:
            return needs
    return None


def check_pairs(pairs) -> tuple[str, ...]:
    """The asked pairs (None: every pair whose packages are installed), in `PAIRS` order; an
    unknown one names the valid ones."""
    if pairs is None:
        return tuple(p for p in PAIRS if missing_package(p) is None)
    asked = [p.strip() for p in (pairs.split(",") if isinstance(pairs, str) else pairs)]
    unknown = [p for p in asked if p not in PAIRS]
    if unknown or not asked:
        raise ValueError(f"--pairs: unknown pair(s) {unknown or asked}; valid pairs: "
                         f"{', '.join(PAIRS)}")
    return tuple(p for p in PAIRS if p in asked)


class PairSetup(NamedTuple):
    """The static objects of one pair (host side, once; keys the compile cache): `name` is
    the pair's name (a `PAIRS` key), `pair` its tasks."""
    name: str
    preset: MatrixPreset
    source_spec: SourceSpec
    target_spec: TargetSpec
    pair: tasks.TaskPair
    basis: Any
    lspi_config: LSPIConfig
    guarded: _guard.GuardedMapping
    unguarded: Any
    search: Any
    hand_coded: Any
    rows: tuple

    def size(self, n: int) -> int:
        return scaled(n, self.preset)


# learner -> (its basis factory, its validated LSPI setting); "cartpole" is `run ip-cp`'s.
_VALIDATED = {"lp": (lp_pendulum_basis, LP_CONFIG),
              "mc3d": (mountain_car_3d_basis, validate_mc3d.MC3D_CONFIG),
              "mc": (mountain_car_basis, validate_mc.MC_CONFIG),
              "acrobot": (acrobot_basis, validate_acrobot.ACROBOT_CONFIG)}


def learner(kind: str, p: MatrixPreset) -> tuple[Any, LSPIConfig]:
    """(basis, config) of a validated learner, its iterations capped by the preset."""
    if kind in _VALIDATED:
        basis, config = _VALIDATED[kind]
        cap = min(config.max_iterations, p.lspi_max_iterations)
        return basis(), config._replace(max_iterations=cap)
    return cartpole_basis(), LSPIConfig(gamma=0.95, max_iterations=p.lspi_max_iterations,
                                        solver="cholesky")


def make_pair_setup(pair: str, p: MatrixPreset = MatrixPreset()) -> PairSetup:
    """Builds a pair's tasks, learner and mappings (host side)."""
    s_name, t_name, sign = PAIRS[pair]
    sspec, tspec = SOURCES[s_name], TARGETS[t_name]
    source = tasks.make(sspec.task) if sspec.make is None else sspec.make()
    task_pair = tasks.TaskPair(*source, *tspec.make())
    basis, config = learner(tspec.learner, p)
    # A source wider than the target: the beam drops its extra variables ("auto" leaves
    # that to the user, who here is the matrix).
    wider = task_pair.source.state_dim > task_pair.target.state_dim
    settings = SearchConfig(search="beam") if wider else SearchConfig()
    search = search_mapping(task_pair, settings=settings)
    unguarded = search_mapping(task_pair, settings=settings._replace(fallback="off"),
                               name="unguarded")
    gconfig = (_guard.GuardConfig() if tspec.guard_horizon is None
               else _guard.GuardConfig(horizon=tspec.guard_horizon))
    guarded = _guard.guarded_mapping(search, task_pair.target, task_pair.target_params,
                                     _guard.GuardLearner(basis, config), gconfig)
    hand = None if sign is None else hand_coded_mapping(action_sign=sign)
    rows = tuple(r for r in ROWS if r != "hand_coded" or hand is not None)
    return PairSetup(pair, p, sspec, tspec, task_pair, basis, config, guarded, unguarded,
                     search, hand, rows)
