"""Writing results safely: a temporary file beside the target, then an atomic rename.

An interrupted or failed run therefore never leaves a half-written EXR or PNG, and an
earlier result stays intact until its replacement is complete.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import UserError


def ensure_output_dir(path: str | Path) -> Path:
    """Create the output folder (and parents) or explain in one sentence why not."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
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


def atomic_write(target: str | Path, write: Callable[[str], None]) -> Path:
    """Call `write(temp_path)`, then rename the temporary file onto `target`."""
    target = Path(target)
    fd, temp = tempfile.mkstemp(
        prefix=f".{target.stem}.", suffix=target.suffix + ".tmp", dir=target.parent
    )
    os.close(fd)
    try:
        write(temp)
        os.chmod(temp, 0o644)
        os.replace(temp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
        raise
    return target
