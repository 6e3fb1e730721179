"""A library of assets in one command: find them, validate each in its own process, summarise.

`nmcompare validate DIR` (or several paths, or a glob) runs `asset.validate_asset` once per
mesh file and writes one row per asset to `OUT/assets.jsonl`, per-asset outputs to
`OUT/<asset-id>/`, and a summary table. Exit 0 when every asset is right, 1 when one is wrong
or fails, 2 only for a bad command line (nothing found, a bad flag).

Fault isolation. Every asset runs in a fresh interpreter (`subprocess`, never `fork`: Dr.Jit's
and LLVM's threads do not survive a fork), watched by `run_isolated`: past `timeout_s` it is
killed, above `memory_gib` of resident memory (psutil, polled every 0.1 s) it is killed, and
a crash (a signal, `os._exit`) is noticed from its exit status. Each becomes one error row
with one sentence; the other assets go on. The cap is on resident memory, not RLIMIT_AS:
Dr.Jit and LLVM reserve address space they never touch (a 48x32 validation peaks at 1.2 GB
virtual for 0.25 GB resident), and under a tight RLIMIT_AS the failure is an arbitrary
exception (EGL fails to initialise) rather than a sentence about memory.
`concurrent.futures.ProcessPoolExecutor` is not used because it cannot kill the one task
that hangs without breaking the whole pool; threads that each wait on one child can.

Backends. Local (`--jobs N`): a thread pool of N, each thread waiting on one child process.
Dask (`--dask ADDRESS`, `--dask local` for a LocalCluster here): `client.submit(run_isolated,
job, retries=0)`, so the same isolated run of the same `validate_asset` happens on a Dask
worker; a Dask worker that dies anyway is an error row (`KilledWorker`), never a hang. Dask
rather than Ray: pure-Python wheels (Ray ships large platform binaries), a LocalCluster runs
inside one process for tests (`processes=False`), and its install is light. Assets and OUT
must be on a file system the workers share.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import glob
import importlib
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from nmcompare.core.backend import THREADS_ENV
from nmcompare.core.errors import UserError, cut
from nmcompare.io import inputs, outputs
from nmcompare.io.materials import ASSET_SUFFIXES

DEFAULT_WORKER = "nmcompare.assets.asset:validate_asset"
DEFAULT_TIMEOUT_S = 600.0
JSONL_NAME = "assets.jsonl"
POLL_S = 0.1
EXIT_GRACE_S = 10.0
TEST_HOOKS = ("NMCOMPARE_TEST_CRASH_ON", "NMCOMPARE_TEST_HANG_ON", "NMCOMPARE_TEST_MEMORY_ON")
"""Tests only: `<asset>` (its path as listed, e.g. `sub/b.glb`) makes that asset's worker
crash with SIGSEGV, sleep forever, or allocate memory without end, before it validates."""
GLOB_CHARS = re.compile(r"[*?\[]")


@dataclasses.dataclass(frozen=True)
class Asset:
    """One mesh file found on the command line: where it is and what it is called."""

    path: Path  # absolute
    name: str  # relative to the folder given (or the path as given), '/' separated

    @property
    def id(self) -> str:
        return asset_id(self.name)


def asset_id(name: str) -> str:
    """An asset's output folder name: `sub/b.glb` -> `sub__b_glb`, safe and collision-free
    (the report page links rows to it through this same function)."""
    stem, dot, suffix = name.rpartition(".")
    text = f"{stem}_{suffix}" if dot else name
    text = re.sub(r"[^A-Za-z0-9._-]", "_", text.replace("/", "__"))
    return "_" + text[1:] if text.startswith(".") else text


@dataclasses.dataclass(frozen=True)
class Job:
    """Everything one worker process needs; picklable, so Dask can ship it."""

    asset: str
    path: str
    out_dir: str
    options: object
    worker: str = DEFAULT_WORKER  # "module:function", imported in the worker
    timeout_s: float = DEFAULT_TIMEOUT_S
    memory_gib: float | None = None
    threads: int | None = None  # Dr.Jit threads in the worker (0, None: its default)


def wants_library(paths: list[Path]) -> bool:
    """True for several paths, a folder or a glob; one file keeps the single-file command."""
    if len(paths) != 1:
        return True
    path = paths[0]
    return path.is_dir() or (not path.exists() and bool(GLOB_CHARS.search(str(path))))


def discover(paths: Iterable[str | Path]) -> list[Asset]:
    """The assets named by `paths`: files, folders (recursive) and globs; sorted by name.

    In a folder, every .gltf/.glb/.obj below it, named relative to the folder (with more
    than one path given, prefixed by the folder as given, so `a/` and `b/` may both hold
    `x.glb`); links to folders are not followed, and a linked file counts only if it
    resolves inside the folder. A file named directly (or by a glob) must be a mesh file (a
    scene file is refused) and keeps the name it was given (`_as_given`). The same file
    reached twice is listed once; two files whose output folders would collide are refused.
    """
    paths = [Path(given) for given in paths]
    found: dict[Path, Asset] = {}
    for given in paths:
        for asset in _expand(given, prefix=len(paths) > 1):
            found.setdefault(inputs.resolve(asset.path), asset)
    assets = sorted(found.values(), key=lambda a: a.name)
    ids: dict[str, Asset] = {}
    for asset in assets:
        other = ids.setdefault(asset.id, asset)
        if other is not asset:
            raise UserError(
                f"'{other.name}' and '{asset.name}' would share the output folder '{asset.id}'; "
                "validate them in separate runs or rename one."
            )
    return assets


def _expand(given: Path, prefix: bool) -> list[Asset]:
    if given.is_dir():
        assets = _walk(given, _as_given(given) if prefix else None)
        if not assets:
            raise UserError(
                f"No {', '.join(ASSET_SUFFIXES)} files in the folder '{given}'; name a folder "
                "that holds assets."
            )
        return assets
    if given.is_file():
        if given.suffix.lower() not in ASSET_SUFFIXES:
            raise UserError(
                f"'{given}' is not a {', '.join(ASSET_SUFFIXES)} file; validate scene files one "
                "at a time, or name only mesh files."
            )
        return [Asset(given.absolute(), _as_given(given))]
    if GLOB_CHARS.search(str(given)):
        matches = sorted(glob.glob(str(given), recursive=True))
        files = [Path(m) for m in matches if Path(m).is_file()]
        files = [f for f in files if f.suffix.lower() in ASSET_SUFFIXES]
        if not files:
            raise UserError(
                f"The pattern '{cut(given)}' matches no {', '.join(ASSET_SUFFIXES)} file; check "
                "it, or quote it so the shell does not expand it."
            )
        base = _glob_base(given)
        # as in a folder, links to folders are not followed (Python's `**` follows them)
        files = [f for f in files if not _through_link(f, base)]
        return [Asset(f.absolute(), _glob_name(f, base)) for f in files]
    what = inputs.describe_path(given)
    if what not in (None, "missing"):  # a link loop, a FIFO, a device
        raise UserError(f"'{cut(given)}' is {what}; name a mesh file, a folder or a glob.")
    raise UserError(f"'{cut(given)}' does not exist; name a mesh file, a folder or a glob.")


def _glob_base(pattern: Path) -> Path:
    """The folder a glob searches under: its leading parts without a wildcard."""
    parts = []
    for part in pattern.parts[:-1]:
        if GLOB_CHARS.search(part):
            break
        parts.append(part)
    return Path(*parts) if parts else Path(".")


def _through_link(path: Path, base: Path) -> bool:
    """Whether a folder between `base` and `path` is a symbolic link."""
    base = base.absolute()
    for folder in path.absolute().parents:
        if folder == base or not folder.is_relative_to(base):
            return False
        if folder.is_symlink():
            return True
    return False


def _glob_name(path: Path, base: Path) -> str:
    """A glob match is called by its path below the glob's own folder (as a folder's files
    are), so `/d/**/*.glb` names `v1/x.glb` and `v2/x.glb`, not `x.glb` twice."""
    try:
        return Path(os.path.normpath(path.absolute().relative_to(base.absolute()))).as_posix()
    except ValueError:
        return _as_given(path)


def _as_given(path: Path) -> str:
    """A path named on the command line (or matched by a glob) is called as it was given,
    relative to the current folder; an absolute path outside it by its last part."""
    if path.is_absolute():
        try:
            path = path.relative_to(Path.cwd())
        except ValueError:
            return path.name
    return Path(os.path.normpath(path)).as_posix()


def _walk(root: Path, prefix: str | None) -> list[Asset]:
    base = inputs.resolve(root)
    assets = []
    for folder, dirs, files in os.walk(root, followlinks=False):
        dirs.sort()
        for name in sorted(files):
            path = Path(folder) / name
            if path.suffix.lower() not in ASSET_SUFFIXES:
                continue
            real = inputs.resolve(path)
            if inputs.describe_path(real) is not None or not real.is_relative_to(base):
                continue  # a broken link, a link loop, a FIFO, or a link out of the folder
            name = path.relative_to(root).as_posix()
            assets.append(Asset(path.absolute(), f"{prefix}/{name}" if prefix else name))
    return assets


# --- one asset in its own process ---------------------------------------------------------

_CHILD = (
    "import sys, json; sys.path[:0] = json.loads(sys.stdin.buffer.readline()); "
    "from nmcompare.assets.library import _child_main; _child_main()"
)
_live: set[subprocess.Popen] = set()
_live_lock = threading.Lock()


def error_row(asset: str, message: str, seconds: float = 0.0) -> dict:
    """The row of an asset that could not be validated: verdict 'error' and one sentence."""
    return {
        "asset": asset,
        "primitives": None,
        "islands": None,
        "verdict": "error",
        "failed": [],
        "renderers_off": [],
        "coverage": None,
        "not_checked": [],
        "seconds": round(seconds, 3),
        "error": message,
    }


def run_isolated(job: Job) -> dict:
    """Validate one asset in a fresh interpreter; any failure of it is one error row.

    The same function runs in every backend (on a Dask worker too): the child's crash,
    hang or memory blow-up never reaches the caller's process.
    """
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="nmcompare-asset-") as tmp:
        result, log = Path(tmp) / "row.json", Path(tmp) / "log.txt"
        with open(log, "wb") as log_file:
            env = dict(os.environ)
            if job.threads:
                env[THREADS_ENV] = str(job.threads)
            proc = subprocess.Popen(
                [sys.executable, "-c", _CHILD],
                stdin=subprocess.PIPE,
                stdout=log_file,
                stderr=subprocess.STDOUT,
                env=env,
            )
        with _live_lock:
            _live.add(proc)
        try:
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.write(json.dumps([p for p in sys.path if p]).encode() + b"\n")
                proc.stdin.write(pickle.dumps((job, str(result), os.getpid())))
                proc.stdin.close()
            problem = _watch(proc, job, start, result)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            with _live_lock:
                _live.discard(proc)
        seconds = time.monotonic() - start
        if problem is None and result.is_file():
            return json.loads(result.read_text())
        if problem is None:
            problem = _death(proc.returncode, log)
    _tidy(Path(job.out_dir))
    return error_row(job.asset, problem, seconds)


def _tidy(out_dir: Path) -> None:
    """What a killed worker leaves in its folder (staged temporaries, its lock file) goes;
    the outputs of an earlier run stay as they were, since `OutputSet` never mixes them."""
    if not out_dir.is_dir():
        return
    for path in [*out_dir.glob(".*.tmp"), out_dir / outputs.LOCK_NAME]:
        with contextlib.suppress(OSError):
            path.unlink()
    with contextlib.suppress(OSError):
        out_dir.rmdir()  # only if empty


def _watch(proc: subprocess.Popen, job: Job, start: float, result: Path) -> str | None:
    """Wait for the child; kill it past its time or memory and say why, else None. A child
    that wrote its row but does not exit (a thread that never joins) is given
    `EXIT_GRACE_S`, then stopped, and its row kept."""
    import psutil

    finished = None
    cap = None if job.memory_gib is None else job.memory_gib * 2**30
    try:
        handle = psutil.Process(proc.pid)
    except psutil.Error:
        handle = None
    while True:
        try:
            proc.wait(POLL_S)
            return None
        except subprocess.TimeoutExpired:
            pass
        if finished is None and result.is_file():
            finished = time.monotonic()
        if finished is not None:
            if time.monotonic() - finished > EXIT_GRACE_S:
                proc.kill()
                return None
            continue
        if time.monotonic() - start > job.timeout_s:
            proc.kill()
            return (
                f"timed out after {job.timeout_s:g} s and was stopped; raise --timeout if the "
                "asset is simply large."
            )
        if cap is not None and handle is not None:
            rss = _rss(handle)
            if rss > cap:
                proc.kill()
                return (
                    f"used more than {job.memory_gib:g} GiB of memory ({rss / 2**30:.2f} GiB) "
                    "and was stopped; raise --memory-gib or reduce --size."
                )


def _rss(handle) -> int:
    import psutil

    try:
        procs = [handle, *handle.children(recursive=True)]
    except psutil.Error:
        return 0
    total = 0
    for p in procs:
        with contextlib.suppress(psutil.Error):
            total += p.memory_info().rss
    return total


def _death(code: int, log: Path) -> str:
    """One sentence for a child that ended without a row: its signal or status, last line."""
    if code < 0:
        try:
            how = f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            how = f"was killed by signal {-code}"
    else:
        how = f"exited with status {code}"
    lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    last = f" (its last output: {cut(lines[-1], 120)})" if lines else ""
    return f"the worker process {how} before it finished{last}; its folder was left as it was."


def _child_main() -> None:
    """The worker process: run the hooks, then the worker; write the row for the parent."""
    job, result, parent = pickle.loads(sys.stdin.buffer.read())
    _die_with(parent)
    _test_hooks(job.asset)
    start = time.monotonic()
    try:
        module, _, name = job.worker.partition(":")
        worker = getattr(importlib.import_module(module), name)
        row = worker(Path(job.path), Path(job.out_dir), job.options)
        row = dict(row, asset=job.asset)
    except UserError as err:
        row = error_row(job.asset, str(err), time.monotonic() - start)
    except MemoryError:
        row = error_row(job.asset, "ran out of memory; raise --memory-gib or reduce --size.")
    except Exception as err:  # a bug, but only this asset's: the traceback goes to the log
        import traceback

        traceback.print_exc()
        row = error_row(
            job.asset,
            f"internal error ({type(err).__name__}: {cut(err, 120)}); please report it.",
            time.monotonic() - start,
        )
    text = json.dumps(row, allow_nan=False, default=_plain)
    outputs.atomic_write(result, lambda temp: Path(temp).write_text(text))


def _die_with(parent: int) -> None:
    """Linux: be killed when the process that watches us dies (a Dask worker killed by its
    nanny, a SIGKILL'd parent), rather than validate on as an orphan. Safe with threads: the
    thread that started us waits on us, so it cannot end first."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # it died before the line above
        os._exit(1)


def _plain(value):
    """numpy scalars a worker may leave in its row, as plain numbers."""
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"{type(value).__name__} in a row is not JSON")


def _test_hooks(asset: str) -> None:
    if os.environ.get("NMCOMPARE_TEST_CRASH_ON") == asset:
        os.kill(os.getpid(), signal.SIGSEGV)
    if os.environ.get("NMCOMPARE_TEST_HANG_ON") == asset:
        time.sleep(1e6)
    if os.environ.get("NMCOMPARE_TEST_MEMORY_ON") == asset:
        hoard = []
        while True:  # touched pages, so they are resident
            hoard.append(bytearray(b"\1" * 2**26))


# --- the library -------------------------------------------------------------------------


def validate_library(
    paths: Iterable[str | Path],
    out: Path,
    options: object,
    jobs: int | None = None,
    backend: object = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    memory_gib: float | None = None,
    worker: str = DEFAULT_WORKER,
    on_row: Callable[[dict], None] | None = None,
    on_commit: Callable[[], None] | None = None,
) -> list[dict]:
    """Validate every asset `paths` names, each in its own process, and write
    OUT/<asset-id>/ per asset and OUT/assets.jsonl, committed together.

    Parameters
    ----------
    paths : iterable of str or Path
        Mesh files, folders (walked for .gltf, .glb and .obj) and globs.
    out : Path
        The output folder.
    options : AssetOptions
        What `validate_asset` takes, for every asset.
    jobs : int, optional
        Assets at once (default: the machine's cores).
    backend : optional
        None for local processes; a Dask scheduler address, "local" (a LocalCluster of
        `jobs` workers here), or a `distributed.Client`.
    timeout_s, memory_gib : float
        Per asset: seconds and resident memory before it is stopped (an error row).
    worker : str
        "module:function" validating one asset (tests replace it).
    on_row, on_commit : callable, optional
        Called with each finished row, and once the outputs are committed.

    Returns
    -------
    list of dict
        One row per asset, sorted by asset: its verdict, failed checks, renderers off,
        coverage, seconds, or its error sentence.
    """
    check_limits(jobs, timeout_s, memory_gib)
    assets = discover(paths)
    out_dir = outputs.ensure_output_dir(out)
    outputs.check_targets(out_dir, [JSONL_NAME])
    jobs = jobs or os.cpu_count() or 1
    parallel = min(jobs, len(assets)) if backend is None else 1
    if memory_gib is None and backend is None:
        import psutil

        memory_gib = 0.8 * psutil.virtual_memory().total / 2**30 / parallel
    # Dr.Jit threads per worker, so that N workers do not each start one per core.
    threads = (
        max(1, (os.cpu_count() or 1) // parallel) if backend is None and parallel > 1 else None
    )
    with outputs.output_lock(out_dir):
        # The run's outputs are one set: every asset writes under a hidden staging folder,
        # and only when all are done are their folders and assets.jsonl moved into OUT
        # together; a failure or a signal before that leaves OUT as it was.
        release = outputs.hold_signals()  # until the folder's removal is armed below
        try:
            staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out_dir))
            outputs.signal_hook("staging")
        except OSError as err:
            release()
            raise UserError(
                f"Cannot create a staging folder in '{out_dir}' ({outputs.os_sentence(err)})."
            ) from None
        try:
            release()
            job_list = [
                Job(a.name, str(a.path), str(staging / a.id), options, worker, timeout_s,
                    memory_gib, threads)
                for a in assets
            ]  # fmt: skip
            if backend is None:
                rows = _run_local(job_list, parallel, on_row)
            else:
                rows = _run_dask(job_list, backend, jobs, on_row)
            rows.sort(key=lambda row: row["asset"])
            text = "".join(json.dumps(row, sort_keys=True) + "\n" for row in rows)
            try:
                outputs.write_new(staging / JSONL_NAME, text.encode())
            except OSError as err:
                raise UserError(
                    f"Cannot write {JSONL_NAME} in '{out_dir}' ({outputs.os_sentence(err)}); "
                    "nothing was replaced."
                ) from None
            _commit(staging, out_dir, [a.id for a in assets], on_commit)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    return rows


STAGING_PREFIX = outputs.STAGING_PREFIX


def _commit(staging: Path, out_dir: Path, ids: list[str], on_commit=None) -> None:
    """Move the staged asset folders and assets.jsonl into OUT, signals held back; an asset
    that wrote nothing (its row is an error) keeps an earlier run's folder, so nothing is
    lost. A rename that fails puts the earlier folders back."""
    moved: list[tuple[Path, Path | None]] = []  # (new place, earlier folder set aside)
    with outputs.deferred_signals():
        try:
            for asset_id in ids:
                new = staging / asset_id
                if not new.is_dir() or not any(new.iterdir()):
                    continue
                target, aside = out_dir / asset_id, None
                if target.exists() or target.is_symlink():  # a link is moved, never followed
                    aside = staging / f".earlier-{asset_id}"
                    target.rename(aside)
                new.rename(target)
                moved.append((target, aside))
            os.replace(staging / JSONL_NAME, out_dir / JSONL_NAME)
            if on_commit is not None:  # before a held-back signal is raised
                on_commit()
        except BaseException as err:
            for target, aside in reversed(moved):
                with contextlib.suppress(OSError):
                    shutil.rmtree(target)
                    if aside is not None:
                        aside.rename(target)
            if isinstance(err, OSError):
                raise UserError(
                    f"Could not move the outputs into '{out_dir}' ({outputs.os_sentence(err)}); "
                    "the folder was left as it was."
                ) from None
            raise


def check_limits(jobs, timeout_s, memory_gib) -> None:
    if jobs is not None and not (isinstance(jobs, int) and jobs >= 1):
        raise UserError(f"--jobs {jobs} is not valid; use a number of processes of 1 or more.")
    if not (isinstance(timeout_s, int | float) and 0 < timeout_s < float("inf")):
        raise UserError(f"--timeout {timeout_s} is not valid; use a positive number of seconds.")
    if memory_gib is not None and not (0 < memory_gib < float("inf")):
        raise UserError(f"--memory-gib {memory_gib} is not valid; use a positive number of GiB.")


def _run_local(jobs: list[Job], parallel: int, on_row) -> list[dict]:
    rows = []
    pool = concurrent.futures.ThreadPoolExecutor(parallel, thread_name_prefix="nmcompare-asset")
    try:
        futures = [pool.submit(run_isolated, job) for job in jobs]
        for future in concurrent.futures.as_completed(futures):
            rows.append(future.result())
            if on_row:
                on_row(rows[-1])
    finally:  # an interrupt: stop the children now, not when they finish
        pool.shutdown(wait=False, cancel_futures=True)
        with _live_lock:
            for proc in list(_live):
                with contextlib.suppress(OSError):
                    proc.kill()
        pool.shutdown(wait=True)
    return rows


def _run_dask(jobs: list[Job], backend, workers: int, on_row) -> list[dict]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise UserError(
            "--dask needs Dask's distributed scheduler; install it with "
            "pip install 'nmcompare[cluster]'."
        ) from None
    with contextlib.ExitStack() as stack:
        if isinstance(backend, Client):
            client = backend
        elif backend == "local":
            cluster = stack.enter_context(
                LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None)
            )
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(str(backend), timeout="10s"))
            except (OSError, TimeoutError, ValueError) as err:
                raise UserError(
                    f"--dask {cut(backend)}: no Dask scheduler answered ({cut(err, 100)}); "
                    "check the address (tcp://host:8786) or use --dask local."
                ) from None
        futures = {
            client.submit(run_isolated, job, key=f"nmcompare-{job.asset}-{time.time_ns()}",
                          retries=0, pure=False): job
            for job in jobs
        }  # fmt: skip
        rows = []
        try:
            for future in as_completed(futures):
                job = futures[future]
                try:
                    row = future.result()
                except Exception as err:  # KilledWorker, a lost connection: this asset only
                    row = error_row(
                        job.asset,
                        f"its Dask worker failed ({type(err).__name__}: {cut(err, 100)}); "
                        "nothing was written for it.",
                    )
                rows.append(row)
                if on_row:
                    on_row(row)
        finally:
            client.cancel(list(futures))
    return rows


def exit_code(rows: list[dict]) -> int:
    """0 when every asset is right; 1 when one is wrong or could not be validated."""
    return int(any(row["verdict"] in ("wrong", "error") for row in rows))


# --- what the command line shows ---------------------------------------------------------


# --- the command line ---------------------------------------------------------------------
