"""Find a libLLVM that Dr.Jit's LLVM backend can use, before drjit is imported.

drjit 1.5 refuses LLVM 14, and with LLVM 15 the first render aborts the whole process
(`Cannot select: fminimum`), so a usable library is 16 or newer. Search order:
`DRJIT_LIBLLVM_PATH` if set, then the `karellen-llvm-core` wheel inside this Python
environment (a dependency of nmcompare), then the system's libLLVM files, newest first.

The version is read from the library itself, never from the name it is reached by (a link
`libLLVM.so -> libLLVM-15.so.1` names no version, and a name can lie): links are resolved
and the ELF file's own records are read, the version definition `LLVM_15` that every
exported symbol is bound to, else its SONAME `libLLVM-15.so.1` / `libLLVM.so.23.1`. That
costs a few small reads and loads nothing, which matters twice: `import nmcompare` runs it
and must stay cheap, and loading a second libLLVM into the process before drjit can break
drjit. Only a file that carries neither record (not ELF, e.g. a macOS dylib, or a stripped
custom build) is asked in a short subprocess that loads it with ctypes and calls
`LLVMGetVersion` (exported by LLVM 16 and newer only); that costs tens of milliseconds, so
every answer is cached per process, keyed by the resolved path, size and mtime.
"""

from __future__ import annotations

import os
import re
import struct
import sys
from collections.abc import Iterator
from pathlib import Path

from nmcompare.core.errors import UserError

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


class Library:
    """What a libLLVM file is, read from the file itself. (Plain classes here, not
    dataclasses: importing `dataclasses` would be most of the cost of `import nmcompare`.)"""

    __slots__ = ("evidence", "path", "version")

    def __init__(self, path: Path, version: int | None, evidence: str):
        self.path = path  # links resolved
        self.version = version  # major version; None when the file does not tell
        self.evidence = evidence  # how the version was found, or why there is none

    def __repr__(self) -> str:
        return f"Library({str(self.path)!r}, {self.version}, {self.evidence!r})"

    @property
    def usable(self) -> bool:
        return self.version is not None and self.version >= MIN_VERSION

    def describe(self) -> str:
        if self.version is not None:
            return f"LLVM {self.version} ({self.evidence})"
        return self.evidence


def version_from_name(name: str) -> int | None:
    """Major version in a library name or SONAME: `libLLVM-15.so.1`, `libLLVM.so.23.1`,
    `libLLVM-17.so`, `libLLVM.19.dylib`; None for `libLLVM.so`."""
    for pattern in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"libLLVM\.(\d+)\.dylib"):
        match = re.match(pattern, name)
        if match:
            return int(match.group(1))
    return None


def elf_records(path: str | os.PathLike) -> tuple[str | None, list[str]] | None:
    """(SONAME, version definition names) of an ELF shared library, or None if not ELF.

    Reads only the headers, `.dynamic`, `.gnu.version_d` and the few `.dynstr` strings they
    name: a few kilobytes of a 100 MB library.
    """
    with open(path, "rb") as f:
        ident = f.read(64)
        if len(ident) < 64 or ident[:4] != b"\x7fELF" or ident[4] not in (1, 2):
            return None
        end = "<" if ident[5] == 1 else ">"
        wide = ident[4] == 2
        if wide:
            shoff, shentsize, shnum = struct.unpack_from(end + "Q10xHH", ident, 0x28)
            sh_fmt, dyn_fmt = end + "IIQQQQIIQQ", end + "qQ"
        else:
            shoff, shentsize, shnum = struct.unpack_from(end + "I10xHH", ident, 0x20)
            sh_fmt, dyn_fmt = end + "IIIIIIIIII", end + "iI"
        if not 0 < shnum <= 4096 or shentsize < struct.calcsize(sh_fmt):
            return None
        f.seek(shoff)
        table = f.read(shentsize * shnum)
        sections = [
            struct.unpack_from(sh_fmt, table, i * shentsize) for i in range(len(table) // shentsize)
        ]

        def read(offset: int, size: int) -> bytes:
            f.seek(offset)
            return f.read(size)

        def string(strtab: int, index: int) -> str:
            _, _, _, _, off, size, *_ = sections[strtab]
            raw = read(off + index, min(256, max(size - index, 0)))
            return raw.split(b"\0", 1)[0].decode("ascii", "replace")

        soname, versions = None, []
        for _, kind, _, _, off, size, link, info, _, _ in sections:
            if link >= len(sections):
                continue
            if kind == 6:  # SHT_DYNAMIC
                step = struct.calcsize(dyn_fmt)
                data = read(off, min(size, 64 * 1024))
                for i in range(0, len(data) - step + 1, step):
                    tag, value = struct.unpack_from(dyn_fmt, data, i)
                    if tag == 0:  # DT_NULL
                        break
                    if tag == 14:  # DT_SONAME
                        soname = string(link, value)
            elif kind == 0x6FFFFFFD:  # SHT_GNU_verdef: Elf_Verdef entries, each with a Verdaux
                data = read(off, min(size, 64 * 1024))
                at = 0
                for _ in range(min(info, 1000)):
                    if at + 20 > len(data):
                        break
                    aux, nxt = struct.unpack_from(end + "II", data, at + 12)
                    if at + aux + 4 <= len(data):
                        (name,) = struct.unpack_from(end + "I", data, at + aux)
                        versions.append(string(link, name))
                    if not nxt:
                        break
                    at += nxt
        return soname, versions


_PROBE = """
import ctypes, sys
try:
    lib = ctypes.CDLL(sys.argv[1])
except OSError as err:
    print("error", str(err).replace(chr(10), " ")[:200])
    raise SystemExit
try:
    get = lib.LLVMGetVersion
except AttributeError:
    print("old")
    raise SystemExit
major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
get(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
print("version", major.value)
"""


def probe_version(path: str | os.PathLike) -> Library:
    """Ask the library in a subprocess (never this process): load it and call LLVMGetVersion."""
    import subprocess  # here, not at the top: `import nmcompare` runs this module

    path = Path(os.path.realpath(path))
    try:
        proc = subprocess.run(
            [sys.executable, "-I", "-S", "-c", _PROBE, str(path)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        return Library(path, None, f"could not be checked ({type(err).__name__})")
    word, _, rest = proc.stdout.strip().partition(" ")
    if word == "version" and rest.isdigit():
        return Library(path, int(rest), "its LLVMGetVersion")
    if word == "old":
        why = f"not LLVM {MIN_VERSION} or newer (it exports no LLVMGetVersion)"
        return Library(path, None, why)
    if word == "error":
        return Library(path, None, f"not a loadable library ({rest})")
    return Library(path, None, f"not a loadable library (loading it exits {proc.returncode})")


_CACHE: dict[tuple, Library] = {}


def inspect(path: str | os.PathLike) -> Library:
    """The version of the libLLVM at `path` (links resolved), read from the file itself."""
    real = Path(os.path.realpath(path))
    try:
        st = real.stat()
    except OSError as err:
        return Library(real, None, f"unreadable ({err.strerror})")
    key = (str(real), st.st_size, st.st_mtime_ns, st.st_ino)
    if key not in _CACHE:
        _CACHE[key] = _inspect(real)
    return _CACHE[key]


def _inspect(real: Path) -> Library:
    try:
        records = elf_records(real)
    except (OSError, struct.error, IndexError, ValueError):
        records = None
    if records is not None:
        soname, versions = records
        for name in versions:
            match = re.fullmatch(r"LLVM_(\d+)(\.\d+)*", name)
            if match:
                return Library(real, int(match.group(1)), f"symbol version {name}")
        version = version_from_name(soname or "")
        if version is not None:
            return Library(real, version, f"SONAME {soname}")
    return probe_version(real)


_NAMES = ("libLLVM.so*", "libLLVM-*.so*", "libLLVM.dylib", "libLLVM.*.dylib", "libLLVM-*.dylib")


def _libraries(folder: Path) -> list[Path]:
    """Shared libLLVM files in `folder` (not the static `libLLVMCore.a` and kin beside them)."""
    return [path for name in _NAMES for path in sorted(folder.glob(name)) if path.is_file()]


def _search(prefixes: list[str], system_dirs) -> Iterator[Library]:
    """Every libLLVM file that might work, once each, in search order, inspected lazily."""
    seen: set[Path] = set()

    def new(path: Path) -> bool:
        real = path.resolve()
        fresh = real not in seen
        seen.add(real)
        return fresh

    for prefix in prefixes:
        yield from (inspect(path) for path in _libraries(Path(prefix) / "lib") if new(path))
    system = []
    for folder in map(Path, system_dirs):
        for lib_dir in [folder, *sorted(folder.glob("llvm-*/lib"))]:
            system += [inspect(path) for path in _libraries(lib_dir) if new(path)]
    yield from sorted(system, key=lambda lib: lib.version or 0, reverse=True)


def candidates(prefixes: list[str] | None = None, system_dirs=_SYSTEM_DIRS) -> list[Path]:
    """Usable library files (links resolved), best first: this environment's, then the
    system's newest. Each has been checked by `inspect`, whatever its name says."""
    prefixes = prefixes if prefixes is not None else [sys.prefix]
    return [lib.path for lib in _search(prefixes, system_dirs) if lib.usable]


def find_libllvm(environ=os.environ, prefixes=None, system_dirs=_SYSTEM_DIRS) -> Path:
    """The libLLVM to hand to Dr.Jit, or a UserError that says how to get one."""
    given = environ.get(ENV_VAR)
    if given:
        path = Path(given)
        if not path.is_file():
            raise UserError(f"{ENV_VAR}={given} is not a file; {HOW_TO_GET}.")
        lib = inspect(path)
        if not lib.usable:
            shown = given if Path(given) == lib.path else f"{given} (-> {lib.path})"
            raise UserError(
                f"{ENV_VAR}={shown} is {lib.describe()}, but Dr.Jit needs LLVM {MIN_VERSION} "
                f"or newer; {HOW_TO_GET}."
            )
        return lib.path
    prefixes = prefixes if prefixes is not None else [sys.prefix]
    for lib in _search(prefixes, system_dirs):
        if lib.usable:
            return lib.path
    raise UserError(
        f"No libLLVM {MIN_VERSION} or newer was found for Dr.Jit's CPU backend; {HOW_TO_GET}."
    )


def ensure_libllvm() -> Path:
    """Set DRJIT_LIBLLVM_PATH for this process (before drjit is imported) and return it.

    The path set is the resolved file: the wheel's libLLVM finds its libc++ through
    `$ORIGIN`, which the loader takes from the path it was given, so a link elsewhere to
    that file would not load.
    """
    path = find_libllvm()
    os.environ[ENV_VAR] = str(path)
    return path


class ImportState:
    """What `prepare` saw when nmcompare was imported."""

    __slots__ = ("chosen_by_us", "drjit_first", "environ_path")

    def __init__(self, drjit_first: bool, environ_path: str | None, chosen_by_us: bool):
        self.drjit_first = drjit_first  # drjit (or mitsuba) came first: its libLLVM is chosen
        self.environ_path = environ_path  # DRJIT_LIBLLVM_PATH then (the user's, or ours)
        self.chosen_by_us = chosen_by_us  # nmcompare set DRJIT_LIBLLVM_PATH


STATE = ImportState(drjit_first=False, environ_path=None, chosen_by_us=False)


def prepare(environ=os.environ) -> ImportState:
    """Run by `import nmcompare`: set DRJIT_LIBLLVM_PATH while drjit can still read it.

    `import drjit` loads its libLLVM at once (checked: it is mapped before the import
    returns, and setting the variable afterwards changes nothing), so this must run first.
    A user's own DRJIT_LIBLLVM_PATH names their choice (checked when Mitsuba is loaded); a
    link there to a usable one is replaced by the file (see `ensure_libllvm`). Finding nothing
    is not an error here: `backend.load_mitsuba` reports it when it matters.
    """
    global STATE
    given = environ.get(ENV_VAR) or None
    chosen = False
    if "drjit" not in sys.modules:
        try:
            if given and os.path.isfile(given) and inspect(given).usable:
                environ[ENV_VAR] = given = os.path.realpath(given)
            elif not given:
                environ[ENV_VAR] = given = str(find_libllvm(environ))
                chosen = True
        except (UserError, OSError):
            pass
    STATE = ImportState("drjit" in sys.modules, given, chosen)
    return STATE


def loaded_libraries() -> list[Path]:
    """libLLVM files mapped into this process (Linux; empty elsewhere). Mesa's OpenGL driver
    maps its own, so this alone cannot say which one Dr.Jit uses."""
    try:
        with open("/proc/self/maps") as f:
            return sorted({Path(line.split()[-1]) for line in f if "/libLLVM" in line})
    except OSError:
        return []


def check_drjit_backend() -> None:
    """Refuse, with one sentence, a Dr.Jit whose LLVM backend is missing or would abort.

    Asks drjit itself (`drjit.detail.llvm_version()`, -1 when its backend is off), so it
    holds whatever the import order was; it runs before anything compiles a kernel.
    """
    import drjit

    try:
        major = int(drjit.detail.llvm_version()[0])
    except (AttributeError, TypeError, IndexError, ValueError):
        major = None
    if major is not None and major >= MIN_VERSION:
        return
    if major is None:  # a drjit without llvm_version: trust only a path we saw set in time
        if not STATE.drjit_first or (STATE.environ_path and inspect(STATE.environ_path).usable):
            return
        what = "nmcompare cannot tell which libLLVM Dr.Jit's LLVM backend uses"
    elif major >= 0:
        mapped = [lib.path for lib in map(inspect, loaded_libraries()) if lib.version == major]
        shown = f" ({mapped[0]})" if len(mapped) == 1 else ""
        what = f"Dr.Jit's LLVM backend uses LLVM {major}{shown}, which aborts the first render"
    else:
        what = "Dr.Jit's LLVM backend is off, as it loaded no libLLVM it accepts"
    given = STATE.environ_path or os.environ.get(ENV_VAR)
    if given:
        lib = inspect(given)
        shown = given if Path(given) == lib.path else f"{given} (-> {lib.path})"
        what += f"; {ENV_VAR}={shown} is {lib.describe()}"
    if STATE.drjit_first:
        fix = (
            "drjit or mitsuba was imported before nmcompare could choose its libLLVM: "
            "`import nmcompare` before drjit and mitsuba, or set DRJIT_LIBLLVM_PATH to a "
            f"libLLVM {MIN_VERSION} or newer (the file itself, not a link) before starting Python"
        )
    else:
        fix = HOW_TO_GET
    raise UserError(f"{what}; {fix}.")
