"""Where a figure came from: the package versions and the machine, for EXR headers, bench
JSON and the report page (no host or user names)."""

from __future__ import annotations

import importlib.metadata
import os
import platform

PACKAGES = ("nmcompare", "mitsuba", "drjit", "numpy", "OpenEXR", "trimesh", "flip-evaluator")


def package_versions(names=PACKAGES) -> dict[str, str]:
    """Installed version of each package, "unknown" where it is not installed."""
    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


def machine() -> dict:
    """What the timings came from: system, processor, cores, Dr.Jit's threads, Python."""
    import drjit as dr  # deferred: importing Dr.Jit loads libLLVM (nmcompare.core.llvm)

    return {
        "system": f"{platform.system()} {platform.release()}",
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "drjit_threads": dr.thread_count(),
        "python": platform.python_version(),
    }
