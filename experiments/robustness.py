"""Paper section 5.3 (Figures 5 and 6): FTrRBM vs the sparse-coded mapping, IP/MC -> CP.

    python experiments/robustness.py [--source ip|mc] [--seeds N] [--json] [--out DIR] [--small]

Same as `rbmtransfer run robustness ...` (see `rbmtransfer.jobs.robustness`); without
`--source` both sources run one after the other. Results: experiments/results/robustness_<source>/.
"""
import sys

from rbmtransfer.cli import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--source" in argv or any(a.startswith("--source=") for a in argv):
        sys.exit(main(["run", "robustness", *argv]))
    for source in ("ip", "mc"):
        rc = main(["run", "robustness", "--source", source, *argv])
        if rc:
            sys.exit(rc)
