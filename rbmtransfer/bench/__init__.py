"""Benchmarks against peers measured in the same run (`rbmtransfer bench tasks|rbm|lspi`).

`time_interleaved` is their shared timer: every runner is called often enough that one
repetition lasts at least `min_seconds` (a ~30 ms call timed alone is mostly scheduler noise
on a shared machine), and the runners take turns, one repetition each, rotating who goes
first, so a change of load falls on all of them alike. Results carry `os.getloadavg()`
before and after, since other users of the machine change the numbers, and (`write_json`)
the process's `environment` (`rbmtransfer.environment_info`).
"""
from rbmtransfer.bench.timing import job_output, load_average, time_interleaved, write_json

__all__ = ["job_output", "load_average", "time_interleaved", "write_json"]
