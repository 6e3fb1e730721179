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

The output folder may hold anything a stranger put there, so nothing in it is written
through a link: every file nmcompare creates there is opened `O_CREAT | O_EXCL |
O_NOFOLLOW` (`create_new`; `tempfile.mkstemp` does the same), and the lock is refused when
it is a link, a folder or anything but a regular file. What a run killed outright (SIGKILL,
a power cut) leaves behind, its lock, a library's staging folder, staged temporaries, is
removed by the next run that takes the lock, since holding the `flock` proves that the
process that made them is gone; the run says so in one line (`note`). Every `OSError` on
the way is one sentence naming the file and the flag to change.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import shutil
import stat
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from nmcompare.core.errors import UserError
from nmcompare.core.signals import (  # noqa: F401 (the API of this module too)
    DEFERRED_SIGNALS,
    TEST_HOOK,
    deferred_signals,
    hold_signals,
    raise_lost_signal,
    signal_hook,
)

LOCK_NAME = ".nmcompare.lock"
STAGING_PREFIX = ".nmcompare-staging-"
"""A library run's staging folder in OUT: `.nmcompare-staging-<pid>-<random>`."""
NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
CLOEXEC = getattr(os, "O_CLOEXEC", 0)
FULL_DISK = (errno.ENOSPC, errno.EDQUOT)


def note(text: str) -> None:
    """One line for the user that is not an error (what a run cleaned up, say)."""
    print(f"nmcompare: note: {text}", file=sys.stderr, flush=True)


def create_new(path: str | Path, mode: int = 0o644) -> int:
    """A descriptor of a new file at `path`, open for writing: `FileExistsError` if any
    entry is there already (a link included, which is never followed)."""
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | NOFOLLOW | CLOEXEC, mode)


def write_new(path: str | Path, data: bytes) -> None:
    """Write `data` to a new file at `path` (`create_new`)."""
    fd = create_new(path)
    with os.fdopen(fd, "wb") as file:
        file.write(data)


def os_sentence(err: OSError, flag: str = "--out") -> str:
    """The end of a sentence for an `OSError`: what failed and what to do."""
    if err.errno in FULL_DISK:
        return f"no space left ({err.strerror}); free some space or choose another {flag}"
    return f"{err.strerror or type(err).__name__}; choose another {flag}"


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
    """Hold an exclusive lock on `out_dir` for the block; refuse if another run holds it.

    The lock file is created new (`create_new`); one found there is opened without
    following a link and must be a regular file. Getting the `flock` of a lock file that
    was already there means the run that made it died without removing it: what that run
    left (`clean_leftovers`) is removed and a note says so. Signals are held back from
    before the file is created until the block that removes it is entered: one in between
    left the lock behind (found by the fuzzer, a SIGTERM 11 ms into a run).
    """
    out_dir = Path(out_dir)
    path = out_dir / LOCK_NAME
    release = hold_signals()
    try:
        fd, created = _take_lock(path, out_dir)
    except BaseException:
        release()
        raise
    if fd is None:  # a file system without flock: run unlocked rather than refuse
        release()
        yield
        return
    try:
        release()  # a signal that came meanwhile is raised here
        # A lock file we did not make whose flock we got: its maker is gone (an empty one
        # may be a run that has just made it and not yet locked it: that run is refused).
        dead = None if created else _read_holder(fd)
        dead = dead if dead and not _alive(int(dead)) else None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as err:
            raise UserError(f"Cannot write the lock file '{path}' ({os_sentence(err)}).") from None
        removed = clean_leftovers(out_dir)
        if dead is not None or removed:
            what = ", ".join(["the lock", *removed] if dead is not None else removed)
            whose = f"process {dead}" if dead is not None else "a process"
            note(
                f"removed what an earlier run ({whose}, no longer running) left in "
                f"'{out_dir}': {what}."
            )
        yield
    finally:
        with deferred_signals():
            with contextlib.suppress(OSError):
                os.unlink(path)
            os.close(fd)


def _take_lock(path: Path, out_dir: Path) -> tuple[int | None, bool]:
    """(descriptor, created) of the lock file at `path` with its `flock` held; (None, False)
    where the file system has no flock."""
    while True:
        fd, created = _open_lock(path)
        signal_hook("lock")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            who = f" (process {holder})" if holder else ""
            raise UserError(
                f"Another nmcompare run{who} is writing into '{out_dir}'; wait for it to "
                "finish or choose another --out."
            ) from None
        except OSError:  # no flock here: run unlocked, leaving no lock file behind
            os.close(fd)
            if created:
                with contextlib.suppress(OSError):
                    os.unlink(path)
            return None, False
        # The holder before us may have removed the file after we opened it: lock the
        # file that is at `path` now, or try again.
        with contextlib.suppress(OSError):
            if os.fstat(fd).st_ino == os.lstat(path).st_ino:
                return fd, created
        os.close(fd)


def _open_lock(path: Path) -> tuple[int, bool]:
    """(descriptor, created) of the lock file, opened read-write, never through a link."""
    flags = os.O_RDWR | NOFOLLOW | CLOEXEC
    while True:
        try:
            return os.open(path, flags | os.O_CREAT | os.O_EXCL, 0o644), True
        except FileExistsError:
            pass
        except OSError as err:
            raise UserError(f"Cannot create the lock file '{path}' ({os_sentence(err)}).") from None
        try:  # O_NONBLOCK: a FIFO put there must not hang the open
            fd = os.open(path, flags | os.O_NONBLOCK)
        except FileNotFoundError:  # removed since: create it again
            continue
        except OSError as err:
            raise _lock_problem(path, err.errno, err.strerror) from None
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            os.close(fd)
            raise _lock_problem(path, None, _kind(mode))
        return fd, False


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    return "not a regular file"


def _lock_problem(path: Path, code: int | None, what: str | None) -> UserError:
    extra = ""
    if code == errno.ELOOP:  # O_NOFOLLOW on a link
        what, extra = "a symbolic link", " (nothing was written through it)"
    elif code == errno.EISDIR:
        what = "a folder"
    elif code is not None:
        return UserError(f"Cannot open the lock file '{path}' ({what}); choose another --out.")
    return UserError(
        f"'{path}' is {what} where nmcompare keeps its lock file{extra}; remove it or choose "
        "another --out."
    )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except PermissionError:  # another user's process
        return True
    except (OSError, OverflowError, ValueError):  # none by that number
        return False
    return True


def _read_holder(fd: int) -> str:
    """The process id written in a lock file, or ''."""
    try:
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
    except OSError:
        return ""
    return text if text.isdigit() else ""


TEMPORARY = re.compile(r"\..+\.[a-z0-9_]{8}(\.[^.]+)?\.tmp")
"""`OutputSet.stage`'s temporaries: `.<stem>.` + mkstemp's 8 characters + `<suffix>.tmp`."""


def is_temporary(name: str) -> bool:
    """Whether `name` is one of `OutputSet.stage`'s temporaries (not a user's own file)."""
    return TEMPORARY.fullmatch(name) is not None


def clean_leftovers(out_dir: Path) -> list[str]:
    """Remove the staging folders and staged temporaries in `out_dir`; only called with the
    lock held, when no live run can own them. Links are left alone. Returns what went, in
    words."""
    removed = {"staging folder": 0, "temporary file": 0}
    try:
        entries = list(os.scandir(out_dir))
    except OSError:
        return []
    for entry in entries:
        try:
            if entry.is_symlink():
                continue
            if entry.name.startswith(STAGING_PREFIX) and entry.is_dir():
                shutil.rmtree(entry.path)
                removed["staging folder"] += 1
            elif is_temporary(entry.name) and entry.is_file():
                os.unlink(entry.path)
                removed["temporary file"] += 1
        except OSError:
            continue  # not ours to fight over: it stays, and the run goes on
    return [f"{n} {what}{'s' * (n != 1)}" for what, n in removed.items() if n]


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
    and leaves the folder as it was. `committed` says whether the new set is in place. A
    name may lie in an existing subfolder (`report` writes a library's asset pages as
    `<asset-id>/index.html`); its temporary is staged in `out_dir`, on the same file system.
    """

    def __init__(self, out_dir: str | Path, flag: str = "--out"):
        self.out_dir = Path(out_dir)
        self.flag = flag  # the option that names the folder, for the error sentences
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
            with deferred_signals():  # a temporary made is a temporary known to __exit__
                fd, temp = tempfile.mkstemp(
                    prefix=f".{target.stem}.", suffix=target.suffix + ".tmp", dir=self.out_dir
                )
                signal_hook("temporary")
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
                f"or choose another {self.flag} (nothing was replaced)."
            )
        return UserError(
            f"Cannot write {name} in '{self.out_dir}' ({reason}); choose another {self.flag} "
            "(nothing was replaced)."
        )

    def commit(self) -> list[Path]:
        """Rename every staged file onto its target, all or none; returns the targets."""
        signal_hook("staged")
        raise_lost_signal()  # a signal Python swallowed ends the run before, not after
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
        target = self.path(name)  # a name may lie in a subfolder: the backup goes beside it
        backup = target.with_name(f".{target.name}.{os.getpid()}.bak")
        with contextlib.suppress(FileNotFoundError):
            os.unlink(backup)
        try:
            os.link(self.path(name), backup, follow_symlinks=False)
        except OSError:  # no hard links here (or an immutable file): a copy does as well
            with open(self.path(name), "rb") as source, os.fdopen(create_new(backup), "wb") as f:
                shutil.copyfileobj(source, f)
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


def atomic_write(target: str | Path, write: Callable[[str], None], flag: str = "--out") -> Path:
    """One file as a set of one: `write(temp_path)`, then a rename onto `target`."""
    target = Path(target)
    with OutputSet(target.parent, flag) as outs:
        outs.stage(target.name, write)
        (path,) = outs.commit()
    return path
