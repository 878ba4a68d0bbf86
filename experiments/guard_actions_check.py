"""Does the guard's missing-action rule (issue 48) move the committed matrix? For each pair
and seed, the four candidate sets `run matrix`'s guard compares (built exactly as
`matrix_seed.seed_result` builds them: the same key splits, source policy, fit and
`target_samples`), with, per set, whether it holds every target action, its least reward,
and whether it teaches with and without the action test (`guard.coverage`). A decision can
move only where some compared set lacks an action and its teaching changes.

    python experiments/guard_actions_check.py [--pairs ip-cp,...] [--seeds 0-19]
        [--out experiments/results/guard_actions_check.json]

No LSPI solve and no model rollout: only the sets and their coverage.
"""
from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import environment_info, guard, tasks, transfer
from rbmtransfer.jobs.matrix_pairs import PAIRS, make_pair_setup
from rbmtransfer.jobs.matrix_seed import seed_data

OUT = pathlib.Path(__file__).resolve().parent / "results" / "guard_actions_check.json"


def sets_coverage(key, setup):
    """Per candidate [4]: (holds every action, least reward, teaches, teaches without the
    action test) for one seed of `setup`'s pair."""
    d = seed_data(key, setup)
    _, _, T, tp = setup.pair
    state = setup.guarded.fit(d.k_fit, d.src, d.tgt)
    cands = setup.guarded.candidates(d.k_apply, state, d.greedy_tr,
                                     tasks.to_triplets(d.random, tp))
    na = int(tp.action_values.shape[0])
    labelled = jax.vmap(lambda x: transfer.label(x, T, tp))(cands)
    _, _, teaches, holds = jax.vmap(lambda x: guard.coverage(x, na))(labelled)
    old = jax.vmap(lambda x: guard.coverage(x)[2])(labelled)
    return holds, jnp.min(labelled.r_t, axis=1), teaches, old, state.inner.informative


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", default=",".join(PAIRS))
    ap.add_argument("--seeds", default="0-19", type=_seeds)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    out = {"what": __doc__.splitlines()[0], "seeds": args.seeds, "pairs": {},
           "candidates": list(guard.CANDIDATES)}
    for pair in args.pairs.split(","):
        setup = make_pair_setup(pair)
        fn = jax.jit(jax.vmap(lambda k: sets_coverage(k, setup)))
        res = [jax.tree.map(np.asarray, fn(jax.vmap(jax.random.key)(jnp.asarray(c))))
               for c in np.array_split(np.asarray(args.seeds), max(1, len(args.seeds) // 5))]
        holds, rmin, teach, old, informative = (np.concatenate(x) for x in zip(*res))
        out["pairs"][pair] = {
            "holds_actions": holds.tolist(), "least_reward": np.round(rmin, 4).tolist(),
            "teaches": teach.tolist(), "teaches_without_action_test": old.tolist(),
            "informative": informative.tolist(),
            "seeds_where_a_set_lacks_an_action": [
                s for s, h in zip(args.seeds, holds) if not h.all()],
            "seeds_where_teaching_changes": [
                s for s, a, b in zip(args.seeds, teach, old) if (a != b).any()]}
        print(pair, {k: v for k, v in out["pairs"][pair].items() if k.startswith("seeds")},
              flush=True)
        out["environment"] = environment_info()
        pathlib.Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
