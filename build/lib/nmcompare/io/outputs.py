"""Writing a run's results as one set: all of them replaced, or none.

A run writes several files (`render`: the EXR and the PNG; `validate`: an EXR and one
heatmap per mode). Each is first written to a temporary file in the output folder
(`stage`); only when all are written are they renamed onto their targets (`commit`), so a
failure or a signal leaves either the earlier set or the new one, never a mix:

- before any rename, every target is checked (a folder in the way) and every existing
  target is hard-linked (or, where links fail, copied) to a backup;
- during the renames SIGINT, SIGTERM and SIGHUP are deferred (`deferred_signals`), so a
  signal takes effect only after the set is complete; a rename that still fails (an
  immutable file) puts the backups back, and the backups go only once all are renamed;
- on any failure (an exception or a signal) every temporary file is removed.

A full disk while writing is a `UserError`. One run at a time per folder: `output_lock`
takes a non-blocking `flock` on `OUT/.nmcompare.lock` and refuses a second run at once,
naming the process that holds it (waiting would render for nothing behind a run that may
take minutes, and would hide that two runs target the same folder). The lock file is
removed when the run ends.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from nmcompare.core.errors import UserError

DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
LOCK_NAME = ".nmcompare.lock"
FULL_DISK = (errno.ENOSPC, errno.EDQUOT)
TEST_HOOK = "NMCOMPARE_TEST_SIGNAL_AT"
"""Tests only: `<point>:<SIGNAL>` makes the process send itself SIGNAL at a named point
(`stage:<file name>` after that file is staged, `staged`, `renamed:<k>` after the k-th
rename, `committed`), so signals are tested at fixed points, not by timing."""


def signal_hook(point: str) -> None:
    """Raise the signal that `NMCOMPARE_TEST_SIGNAL_AT` names for `point`, if any."""
    hook = os.environ.get(TEST_HOOK)
    if hook and hook.rpartition(":")[0] == point:
        signal.raise_signal(getattr(signal, hook.rpartition(":")[2]))


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT/SIGTERM/SIGHUP back inside the block; one that came is raised after it.

    Blocking with `pthread_sigmask` covers only the calling thread: a signal sent to the
    process can land on one of Dr.Jit's threads, and Python would still run its handler in
    the main thread mid-block. So the Python handlers are replaced too, by one that
    records the signal, and the first recorded signal is raised again once the block ends.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {
        signum: signal.signal(signum, lambda signum, frame: caught.append(signum))
        for signum in DEFERRED_SIGNALS
    }
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, DEFERRED_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a pending signal is recorded now
        for signum, handler in previous.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)
        if caught:
            signal.raise_signal(caught[0])


def ensure_output_dir(path: str | Path) -> Path:
    """Create the output folder (and parents) or explain in one sentence why not."""
    if str(path) == "":
        raise UserError("--out is empty; name an output folder, for example --out out.")
    path = Path(path)
    missing = [p for p in (path, *path.parents) if not _exists(p)]
    try:
        path.mkdir(parents=True, exist_ok=True)
        _created.extend(missing)  # deepest first
    except (FileExistsError, NotADirectoryError):
        raise UserError(
            f"Output folder '{path}' cannot be created because a file is in the way; "
            "choose another --out."
        ) from None
    except OSError as err:
        raise UserError(
            f"Output folder '{path}' cannot be created ({err.strerror}); choose another --out."
        ) from None
    if not os.access(path, os.W_OK):
        raise UserError(f"Output folder '{path}' is not writable; choose another --out.")
    return path


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:  # a name too long, say: mkdir below says so in one sentence
        return True


_created: list[Path] = []
"""Folders `ensure_output_dir` created in this process, deepest first."""


def forget_created_dirs() -> None:
    _created.clear()


def remove_created_dirs() -> None:
    """Remove the output folders this run created, if they are still empty: a run that
    failed or was interrupted before its commit leaves the file system as it found it."""
    while _created:
        with contextlib.suppress(OSError):
            _created[0].rmdir()
        _created.pop(0)


@contextlib.contextmanager
def output_lock(out_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on `out_dir` for the block; refuse if another run holds it."""
    path = Path(out_dir) / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip()
            os.close(fd)
            who = f" (process {holder})" if holder.isdigit() else ""
            raise UserError(
                f"Another nmcompare run{who} is writing into '{out_dir}'; wait for it to "
                "finish or choose another --out."
            ) from None
        except OSError:  # a file system without flock: run unlocked rather than refuse
            os.close(fd)
            yield
            return
        # The holder before us may have removed the file after we opened it: lock the
        # file that is at `path` now, or try again.
        with contextlib.suppress(FileNotFoundError):
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        with deferred_signals():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)
            os.close(fd)


def target_problem(target: Path) -> str | None:
    """Why `target` cannot be replaced by a rename, or None."""
    if target.is_symlink() or not target.exists():
        return None
    if target.is_dir():
        return "is a folder"
    if not target.is_file():
        return "is not a regular file"
    return None


def check_targets(out_dir: Path, names: list[str]) -> None:
    """Refuse, before any work, targets that a rename cannot replace."""
    for name in names:
        problem = target_problem(Path(out_dir) / name)
        if problem:
            raise UserError(
                f"'{Path(out_dir) / name}' {problem}; move it away or choose another --out."
            )


class OutputSet:
    """The files of one run, staged as temporaries and committed together.

    with OutputSet(out_dir) as outs:
        outs.stage("scene.exr", lambda temp: write_exr(temp))
        outs.stage("scene.png", lambda temp: write_png(temp))
        outs.commit()

    Leaving the block without `commit` (an exception, a signal) removes the temporaries
    and leaves the folder as it was. `committed` says whether the new set is in place.
    """

    def __init__(self, out_dir: str | Path):
        self.out_dir = Path(out_dir)
        self.staged: dict[str, str] = {}  # target name -> temporary path
        self.committed = False

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, *exc) -> None:
        with deferred_signals():
            for temp in self.staged.values():
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(temp)
            self.staged.clear()

    def path(self, name: str) -> Path:
        return self.out_dir / name

    def stage(self, name: str, write: Callable[[str], None]) -> Path:
        """Call `write(temp_path)` for the file `name`; a full disk is a `UserError`."""
        target = self.path(name)
        try:
            fd, temp = tempfile.mkstemp(
                prefix=f".{target.stem}.", suffix=target.suffix + ".tmp", dir=self.out_dir
            )
            os.close(fd)
            self.staged[name] = temp
            write(temp)
            os.chmod(temp, 0o644)
        except OSError as err:
            raise self._write_error(name, err.errno, err.strerror) from None
        except Exception:
            if _disk_full(self.out_dir):  # writers that hide errno (OpenEXR)
                raise self._write_error(name, errno.ENOSPC, "") from None
            raise
        signal_hook(f"stage:{name}")
        return target

    def _write_error(self, name: str, code: int | None, reason: str | None) -> UserError:
        if code in FULL_DISK:
            return UserError(
                f"No space left in '{self.out_dir}' while writing {name}; free some space "
                "or choose another --out (nothing was replaced)."
            )
        return UserError(
            f"Cannot write {name} in '{self.out_dir}' ({reason}); choose another --out "
            "(nothing was replaced)."
        )

    def commit(self) -> list[Path]:
        """Rename every staged file onto its target, all or none; returns the targets."""
        signal_hook("staged")
        names = list(self.staged)
        check_targets(self.out_dir, names)
        backups: dict[str, str] = {}
        replaced: list[str] = []
        with deferred_signals():
            try:
                for name in names:  # before anything changes
                    if self.path(name).is_file() and not self.path(name).is_symlink():
                        backups[name] = self._backup(name)
                for k, name in enumerate(names, 1):
                    os.replace(self.staged[name], self.path(name))
                    replaced.append(name)
                    signal_hook(f"renamed:{k}")
            except OSError as err:
                kept = self._roll_back(replaced, backups)
                failed = err.filename2 or err.filename or ""
                raise UserError(
                    f"Could not replace the outputs in '{self.out_dir}' ({err.strerror}: "
                    f"{Path(failed).name}); {kept}."
                ) from None
            for backup in backups.values():
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(backup)
            self.staged.clear()
            self.committed = True
        signal_hook("committed")
        return [self.path(name) for name in names]

    def _backup(self, name: str) -> str:
        backup = self.path(f".{name}.{os.getpid()}.bak")
        with contextlib.suppress(FileNotFoundError):
            os.unlink(backup)
        try:
            os.link(self.path(name), backup)
        except OSError:  # no hard links here (or an immutable file): a copy does as well
            shutil.copy2(self.path(name), backup)
        return str(backup)

    def _roll_back(self, replaced: list[str], backups: dict[str, str]) -> str:
        """Undo the renames done so far; say truthfully what the folder now holds."""
        failed = []
        for name in reversed(replaced):
            try:
                if name in backups:
                    os.replace(backups.pop(name), self.path(name))
                else:
                    os.unlink(self.path(name))
            except OSError:
                failed.append(name)
        for backup in backups.values():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(backup)
        if failed:
            return (
                f"{', '.join(failed)} could not be restored and hold the new output (the "
                "earlier files are kept beside them as .<name>.<process>.bak)"
            )
        return "the folder was left as it was"


def _disk_full(folder: Path) -> bool:
    try:
        stats = os.statvfs(folder)
    except OSError:
        return False
    return stats.f_bavail == 0


def atomic_write(target: str | Path, write: Callable[[str], None]) -> Path:
    """One file as a set of one: `write(temp_path)`, then a rename onto `target`."""
    target = Path(target)
    with OutputSet(target.parent) as outs:
        outs.stage(target.name, write)
        (path,) = outs.commit()
    return path
