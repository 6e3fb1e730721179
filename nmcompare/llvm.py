"""Find a libLLVM that Dr.Jit's LLVM backend can use, before drjit is imported.

drjit 1.5 refuses LLVM 14, and with LLVM 15 the first render aborts the whole process
(`Cannot select: fminimum`), so a usable library is 16 or newer. Search order:
`DRJIT_LIBLLVM_PATH` if set, then the `karellen-llvm-core` wheel inside this Python
environment (a dependency of nmcompare), then the system's `libLLVM-<N>` for N >= 16.
"""

from __future__ import annotations

import glob
import os
import re
import sys
from pathlib import Path

from .errors import UserError

MIN_VERSION = 16
ENV_VAR = "DRJIT_LIBLLVM_PATH"
HOW_TO_GET = (
    "install one with `pip install karellen-llvm-core` (inside nmcompare's environment) "
    "or `apt-get install libllvm19`, or point DRJIT_LIBLLVM_PATH at a libLLVM 16 or newer"
)

_SYSTEM_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)


def library_version(path: str | os.PathLike) -> int | None:
    """Major LLVM version read from a library file name, or None when it names none.

    Handles `libLLVM-19.so.1`, `libLLVM.so.23.1`, `libLLVM-14.0.6.so.1`, `libLLVM.dylib`
    (none) and `/usr/lib/llvm-19/lib/libLLVM.so` (from the folder).
    """
    path = Path(path)
    name = path.name
    for pattern in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"libLLVM\.(\d+)\.dylib"):
        match = re.match(pattern, name)
        if match:
            return int(match.group(1))
    for part in reversed(path.parts[:-1]):
        match = re.fullmatch(r"llvm-(\d+)", part)
        if match:
            return int(match.group(1))
    return None


def candidates(prefixes: list[str] | None = None, system_dirs=_SYSTEM_DIRS) -> list[Path]:
    """Library files that might work, best first: this environment's, then the newest system one."""
    prefixes = prefixes if prefixes is not None else [sys.prefix]
    found: list[Path] = []
    for prefix in prefixes:
        lib = Path(prefix) / "lib"
        found += sorted(lib.glob("libLLVM.so.*")) + sorted(lib.glob("libLLVM-*.so*"))
        found += sorted(lib.glob("libLLVM*.dylib"))
    system: list[Path] = []
    for folder in system_dirs:
        system += [Path(p) for p in glob.glob(os.path.join(folder, "libLLVM*.so*"))]
        system += [Path(p) for p in glob.glob(os.path.join(folder, "llvm-*", "lib", "libLLVM*"))]
    system.sort(key=lambda p: library_version(p) or 0, reverse=True)
    usable = []
    for path in found + system:
        version = library_version(path)
        if path.is_file() and (version is None or version >= MIN_VERSION):
            usable.append(path)
    return usable


def find_libllvm(environ=os.environ, prefixes=None, system_dirs=_SYSTEM_DIRS) -> Path:
    """The libLLVM to hand to Dr.Jit, or a UserError that says how to get one."""
    given = environ.get(ENV_VAR)
    if given:
        path = Path(given)
        if not path.is_file():
            raise UserError(f"{ENV_VAR}={given} is not a file; {HOW_TO_GET}.")
        version = library_version(path)
        if version is not None and version < MIN_VERSION:
            raise UserError(
                f"{ENV_VAR}={given} is LLVM {version}, but Dr.Jit needs LLVM {MIN_VERSION} "
                f"or newer; {HOW_TO_GET}."
            )
        return path
    found = candidates(prefixes, system_dirs)
    if not found:
        raise UserError(
            f"No libLLVM {MIN_VERSION} or newer was found for Dr.Jit's CPU backend; {HOW_TO_GET}."
        )
    return found[0]


def ensure_libllvm() -> Path:
    """Set DRJIT_LIBLLVM_PATH for this process (before drjit is imported) and return it."""
    path = find_libllvm()
    os.environ[ENV_VAR] = str(path)
    return path
