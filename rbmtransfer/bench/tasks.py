"""`rbmtransfer bench tasks`: random-action Cart-Pole throughput against gymnasium and gymnax.

All three run 1024 environments x 1000 steps of CartPole-v1 physics with uniform random
actions and auto-reset, in the same process, round-robin over the repetitions (so the load
of a shared machine falls on all of them alike); the figure reported for each is the median
over the repetitions. Compile time (first call minus a steady call) is reported apart, and
so are ratios of process CPU time, which a busy shared machine disturbs less than wall time.

- project: `rbmtransfer.tasks.random_transitions` on the "gymnasium" cart-pole preset, which
  returns every transition (`s, a, r, s', terminated, truncated`) as arrays.
- gymnasium: `gymnasium.make_vec("CartPole-v1", vectorization_mode="vector_entry_point")`
  (its NumPy vector environment) stepped in a Python loop with `action_space.sample()`;
  it keeps nothing but the last step.
- gymnax (when installed): `gymnax.make("CartPole-v1")`, its `step` vmapped over the
  environments inside one jitted `lax.scan`, actions from `jax.random.randint` per step,
  returning the observations, rewards and flags of every step.
"""
from __future__ import annotations

import os
import sys
import time

import jax
import numpy as np

from rbmtransfer.bench import write_json
from rbmtransfer.tasks import make, random_transitions

NUM_ENVS = 1024
NUM_STEPS = 1000
REPEATS = 5
GOALS = {"ratio_vs_gymnasium": 3.0, "ratio_vs_gymnax": 5.0}


def _project_runner(num_envs: int, num_steps: int):
    task, params = make("cartpole", "gymnasium")
    n = num_envs * num_steps

    def run(seed: int):
        tr = random_transitions(jax.random.key(seed), task, params, n, num_envs=num_envs)
        jax.block_until_ready(tr)
        return tr

    return run


def _gymnasium_runner(num_envs: int, num_steps: int):
    import gymnasium as gym

    envs = gym.make_vec("CartPole-v1", num_envs=num_envs, vectorization_mode="vector_entry_point")

    def run(seed: int):
        envs.reset(seed=seed)
        envs.action_space.seed(seed)
        for _ in range(num_steps):
            envs.step(envs.action_space.sample())

    return run


def _gymnax_runner(num_envs: int, num_steps: int):
    try:
        import gymnax
    except Exception:  # noqa: BLE001 - absent or broken install: report null
        return None
    env, env_params = gymnax.make("CartPole-v1")

    @jax.jit
    def rollout(key):
        k0, key = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, num_envs),
                                                          env_params)

        def body(state, k):
            k_a, k_s = jax.random.split(k)
            a = jax.random.randint(k_a, (num_envs,), 0, 2)
            obs, state, r, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_s, num_envs), state, a, env_params)
            return state, (obs, a, r, term, trunc)

        return jax.lax.scan(body, state, jax.random.split(key, num_steps))[1]

    def run(seed: int):
        jax.block_until_ready(rollout(jax.random.key(seed)))

    return run


def measure(num_envs: int = NUM_ENVS, num_steps: int = NUM_STEPS, repeats: int = REPEATS,
            log=None) -> dict:
    """Times the three samplers (see the module docstring); returns the JSON-able figures.

    No doctest: it compiles two samplers (seconds); `rbmtransfer bench tasks` runs it.
    """
    log = log or (lambda msg: None)
    runners = {"project": _project_runner(num_envs, num_steps),
               "gymnasium": _gymnasium_runner(num_envs, num_steps),
               "gymnax": _gymnax_runner(num_envs, num_steps)}
    first = {}
    for name, run in runners.items():
        if run is None:
            continue
        t0 = time.perf_counter()
        run(0)
        first[name] = time.perf_counter() - t0
    times: dict[str, list[float]] = {name: [] for name, run in runners.items() if run}
    cpu: dict[str, list[float]] = {name: [] for name in times}
    for rep in range(repeats):
        for name in times:
            c0, t0 = time.process_time(), time.perf_counter()
            runners[name](rep + 1)
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
        log(f"repeat {rep + 1}/{repeats}: " + ", ".join(
            f"{name} {num_envs * num_steps / times[name][-1] / 1e6:.1f} M steps/s"
            for name in times))
    steps = num_envs * num_steps
    rate = {name: steps / float(np.median(t)) for name, t in times.items()}
    # CPU seconds of this process (all its threads): on a shared machine they are less
    # disturbed by other jobs than wall-clock time, so their ratios are reported too.
    cpu_rate = {name: steps / float(np.median(t)) for name, t in cpu.items()}
    gymnax_rate = rate.get("gymnax")
    compile_s = {name: max(0.0, first[name] - float(np.median(times[name])))
                 for name in ("project", "gymnax") if name in times}
    return {
        "project_steps_per_s": rate["project"],
        "gymnasium_vector_steps_per_s": rate["gymnasium"],
        "gymnax_steps_per_s": gymnax_rate,
        "ratio_vs_gymnasium": rate["project"] / rate["gymnasium"],
        "ratio_vs_gymnax": None if gymnax_rate is None else rate["project"] / gymnax_rate,
        "compile_s": compile_s["project"],
        "gymnax_compile_s": compile_s.get("gymnax"),
        "cpu_ratio_vs_gymnasium": cpu_rate["project"] / cpu_rate["gymnasium"],
        "cpu_ratio_vs_gymnax": (None if "gymnax" not in cpu_rate
                                else cpu_rate["project"] / cpu_rate["gymnax"]),
        "num_envs": num_envs,
        "num_steps": num_steps,
        "repeats": repeats,
        "seconds": times,
        "cpu_seconds": cpu,
        "goals": GOALS,
        "device": str(jax.devices()[0].device_kind),
        "cpu_count": os.cpu_count(),
        "jax_version": jax.__version__,
    }


def job(args) -> dict:
    """The CLI job: measures, prints a short report (unless --json/--quiet), writes --out."""
    quiet = bool(getattr(args, "quiet", False) or getattr(args, "json", False))
    log = (lambda msg: None) if getattr(args, "quiet", False) else (
        lambda msg: print(msg, file=sys.stderr))
    result = measure(log=log)
    if not quiet:
        print(f"random-action CartPole, {result['num_envs']} envs x {result['num_steps']} steps, "
              f"median of {result['repeats']} ({result['device']}):")
        print(f"  rbmtransfer  {result['project_steps_per_s'] / 1e6:8.1f} M steps/s "
              f"(compile {result['compile_s']:.2f} s)")
        print(f"  gymnasium    {result['gymnasium_vector_steps_per_s'] / 1e6:8.1f} M steps/s "
              f"-> ratio {result['ratio_vs_gymnasium']:.1f}x (goal {GOALS['ratio_vs_gymnasium']}x)")
        if result["gymnax_steps_per_s"] is None:
            print("  gymnax       not installed")
        else:
            print(f"  gymnax       {result['gymnax_steps_per_s'] / 1e6:8.1f} M steps/s "
                  f"-> ratio {result['ratio_vs_gymnax']:.1f}x (goal {GOALS['ratio_vs_gymnax']}x)")
        cpu_gx = result["cpu_ratio_vs_gymnax"]
        print(f"  by CPU time: {result['cpu_ratio_vs_gymnasium']:.1f}x gymnasium"
              + ("" if cpu_gx is None else f", {cpu_gx:.1f}x gymnax"))
    return write_json(args, "tasks", result)
