"""Wall time of one seed's mapping fit at the paper's IP->CP sizes, compile included.

    python experiments/align_fit_time.py [search|master|refined|paired] [repeats]

The paired FTrRBM has the preset's sizes and epoch cap and includes its own search. Run it
in a fresh process per learner (the first call then pays the compile, as it would for
a user running one experiment). The random source (3000) and target (2000) triplets that
`offline.random_data` draws from key 5; each call uses a new key. Prints the first call and the
later ones, in seconds, and the 1-minute load average before and after.
"""
import os
import sys
import time

import jax

from rbmtransfer import align
from rbmtransfer.experiments import offline
from rbmtransfer.experiments.preset import cached_setup, preset
from rbmtransfer.rbm import TrainConfig, ftrrbm


def main(argv):
    learner = argv[1] if len(argv) > 1 else "search"
    repeats = int(argv[2]) if len(argv) > 2 else 3
    setup = cached_setup(preset("ip_cp"))
    tasks = (setup.source, setup.source_params, setup.target, setup.target_params)
    src, tgt = jax.block_until_ready(offline.random_data(jax.random.key(5), setup))
    if learner == "search":
        mapping = align.search_mapping(*tasks)
    elif learner == "master":
        mapping = align.master_mapping(*tasks)
    elif learner == "refined":
        mapping = align.refined_mapping(*tasks)
    elif learner == "paired":
        p = setup.preset
        mapping = align.paired_rbm_mapping(ftrrbm, p.n_hidden, p.n_factors,
                                           align.search_mapping(*tasks),
                                           TrainConfig(max_epochs=p.rbm_max_epochs))
    else:
        raise SystemExit(f"unknown learner {learner!r}; expected search, master, refined or "
                         "paired")
    load0 = os.getloadavg()[0]
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(mapping.fit(jax.random.key(i), src, tgt))
        times.append(round(time.perf_counter() - t, 2))
    print(f"{learner}: first call {times[0]} s, then {times[1:]} s; load average "
          f"{load0:.2f} -> {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main(sys.argv)
