"""The old name of `rbmtransfer.jobs`: its modules, the very same objects, under the old names."""
import importlib
import sys

from rbmtransfer.jobs import ip_cp_job, matrix_job, mc_cp_job, robustness_job

# The modules the package held under this name.
_MODULES = ("aligned", "checkpoint", "figures", "matrix", "offline", "online", "preset",
            "progress", "report", "robustness", "validate")

for _name in _MODULES:
    _module = importlib.import_module(f"rbmtransfer.jobs.{_name}")
    sys.modules[f"{__name__}.{_name}"] = _module
    globals()[_name] = _module
del _name, _module

__all__ = ["ip_cp_job", "mc_cp_job", "matrix_job", "robustness_job", *_MODULES]
