"""One starnet command at a time per output folder (prepare and sample on a staged folder, fit on
a run folder): an advisory ``flock`` on FOLDER/.starnet.lock, which the kernel releases when its
holder exits, however it exits (kill -9 included), so a lock is never stale.

Under the lock, every temporary in the folder is a dead run's, so the stages can sweep them.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from pipeline.errors import InputError

LOCK_NAME = ".starnet.lock"


@contextmanager
def folder_lock(folder: Path, command: str) -> Iterator[None]:
    """Hold FOLDER's lock for ``command``, or one line naming the holder when another has it."""
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    fh = (folder / LOCK_NAME).open("a+")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another starnet command"
            raise InputError(folder, f"in use by {holder}; wait for it to finish (one command per folder)") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"starnet {command} (pid {os.getpid()})")
        fh.flush()
        try:
            yield
        finally:
            fh.seek(0)
            fh.truncate()  # an idle folder's lock file is empty
            fh.flush()
    except BaseException:
        # A command that failed before writing anything leaves no folder it created behind.
        if created and [p.name for p in folder.iterdir()] == [LOCK_NAME]:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    finally:
        fh.close()


#: Readers of a run folder's weights (evaluate, predict, export, plot, animate) share this lock;
#: ``fit`` takes it alone while it writes config.json and the checkpoints, so a reader sees the
#: config and the weights of one moment.
WEIGHTS_LOCK_NAME = ".starnet.weights.lock"


@contextmanager
def weights_lock(folder: Path, shared: bool) -> Iterator[None]:
    """Hold FOLDER's weights lock, shared (reading) or alone (writing); waits for the other side,
    which holds it only while a file is written. A read-only folder that lacks the lock file has
    no writer to wait for."""
    path = Path(folder) / WEIGHTS_LOCK_NAME
    try:
        fh = path.open("a+") if not shared or not path.exists() else path.open("r")
    except OSError:
        if not shared:
            raise
        yield
        return
    with fh:
        fcntl.flock(fh, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        yield
