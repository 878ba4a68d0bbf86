"""`rbmtransfer bench tasks`: random-action Cart-Pole throughput against gymnasium and gymnax.

All three run 1024 environments x 1000 steps of CartPole-v1 physics with uniform random
actions and auto-reset, in the same process. One call takes tens of milliseconds, too short
to time alone on a shared machine, so `rbmtransfer.bench.time_interleaved` repeats each
runner for at least `MIN_SECONDS` per repetition (a new seed per call) and interleaves the
runners over `REPEATS` repetitions. Steps per second are reported from the fastest
repetition (`*_steps_per_s`: other load only adds time) and from the median
(`median_steps_per_s`), with the ratios of both, the process CPU time (`cpu_ratio_*`, median)
and the load average before and after. Compile time (first call minus a steady call) is
reported apart.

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

import functools
import itertools
import os
import time

import jax
import numpy as np

from rbmtransfer.bench.timing import job_output, load_average, time_interleaved, write_json
from rbmtransfer.tasks import make, random_transitions

NUM_ENVS = 1024
NUM_STEPS = 1000
REPEATS = 5
MIN_SECONDS = 1.0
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
            min_seconds: float = MIN_SECONDS, log=None) -> dict:
    """Times the three samplers (see the module docstring); returns the JSON-able figures.

    No doctest: it compiles two samplers (seconds); `rbmtransfer bench tasks` runs it.
    """
    log = log or (lambda msg: None)
    load_before = load_average()
    made = {"project": _project_runner(num_envs, num_steps),
            "gymnasium": _gymnasium_runner(num_envs, num_steps),
            "gymnax": _gymnax_runner(num_envs, num_steps)}
    made = {name: run for name, run in made.items() if run is not None}
    first = {}
    for name, run in made.items():
        t0 = time.perf_counter()
        run(0)
        first[name] = time.perf_counter() - t0
    seeds = itertools.count(1)
    runners = {name: functools.partial(lambda run: run(next(seeds)), run)
               for name, run in made.items()}
    timed = time_interleaved(runners, repeats, min_seconds=min_seconds, log=log)
    times, cpu = timed["seconds"], timed["cpu_seconds"]
    steps = num_envs * num_steps
    rate = {name: steps / float(np.min(t)) for name, t in times.items()}
    median_rate = {name: steps / float(np.median(t)) for name, t in times.items()}
    # CPU seconds of this process (all its threads): on a shared machine they are less
    # disturbed by other jobs than wall-clock time, so their ratios are reported too.
    cpu_rate = {name: steps / float(np.median(t)) for name, t in cpu.items()}
    compile_s = {name: max(0.0, first[name] - float(np.median(times[name])))
                 for name in ("project", "gymnax") if name in times}

    def ratios(r):
        return {"gymnasium": r["project"] / r["gymnasium"],
                "gymnax": r["project"] / r["gymnax"] if "gymnax" in r else None}

    best, median, by_cpu = ratios(rate), ratios(median_rate), ratios(cpu_rate)
    return {
        "statistic": f"fastest of {repeats} interleaved repetitions of >= {min_seconds} s",
        "project_steps_per_s": rate["project"],
        "gymnasium_vector_steps_per_s": rate["gymnasium"],
        "gymnax_steps_per_s": rate.get("gymnax"),
        "ratio_vs_gymnasium": best["gymnasium"],
        "ratio_vs_gymnax": best["gymnax"],
        "median_steps_per_s": median_rate,
        "median_ratio_vs_gymnasium": median["gymnasium"],
        "median_ratio_vs_gymnax": median["gymnax"],
        "compile_s": compile_s["project"],
        "gymnax_compile_s": compile_s.get("gymnax"),
        "cpu_ratio_vs_gymnasium": by_cpu["gymnasium"],
        "cpu_ratio_vs_gymnax": by_cpu["gymnax"],
        "num_envs": num_envs,
        "num_steps": num_steps,
        "repeats": repeats,
        "calls_per_repetition": timed["calls"],
        "seconds_per_call": times,
        "cpu_seconds_per_call": cpu,
        "goals": GOALS,
        "device": str(jax.devices()[0].device_kind),
        "cpu_count": os.cpu_count(),
        "load_average_1_5_15min": {"before": load_before, "after": load_average()},
        "jax_version": jax.__version__,
    }


def job(args) -> dict:
    """The CLI job: measures, prints a short report (unless --json/--quiet), writes --out."""
    quiet, log = job_output(args)
    result = measure(log=log)
    if not quiet:
        print(f"random-action CartPole, {result['num_envs']} envs x {result['num_steps']} steps, "
              f"{result['statistic']} ({result['device']}):")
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
        med_gx = result["median_ratio_vs_gymnax"]
        print(f"  medians: {result['median_ratio_vs_gymnasium']:.1f}x gymnasium"
              + ("" if med_gx is None else f", {med_gx:.1f}x gymnax")
              + f"; load average before/after {result['load_average_1_5_15min']}")
    return write_json(args, "tasks", result)
