"""Benchmarks against peers measured in the same run (`rbmtransfer bench tasks|rbm|lspi`)."""
import json
import os


def write_json(args, name: str, result: dict) -> dict:
    """Writes `result` to `<args.out>/bench_<name>.json` when `--out` is given; returns it."""
    out = getattr(args, "out", None)
    if out:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, f"bench_{name}.json"), "w") as f:
            json.dump(result, f, indent=2)
    return result
