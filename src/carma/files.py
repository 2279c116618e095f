"""Files that hold person images or run records, created readable by their owner only.

Memory (person crops: faces), the response cache, prompt mosaics, ``run.json``, the prompt
journal and the triplet files are all created with mode 0600, whatever the umask: on a
shared machine, another user must not read who was filmed doing what.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from typing import IO

from carma.errors import ConfigError

#: The mode of every file carma creates that holds person images or run records.
PRIVATE_MODE = 0o600


def write_private(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` atomically (a unique temporary file in the same folder,
    then ``os.replace``), the file 0600: a reader sees the old file or the new one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:40]}.", suffix=".tmp", dir=path.parent)  # mode 0600
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def open_private_append(path: Path) -> IO[str]:
    """``path`` opened for appending text, created 0600 (an existing file is made 0600).

    Never through a symlink (``O_NOFOLLOW``) and never a FIFO or device: a link planted in a
    folder someone sent you must not make carma append to, or chmod, the file it points to."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, PRIVATE_MODE)
    except OSError as e:
        raise ConfigError(f"{path}: cannot open for writing ({e.strerror or e}; a symlink is never followed)") from e
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise ConfigError(f"{path}: not a regular file")
    os.fchmod(fd, PRIVATE_MODE)
    return os.fdopen(fd, "a", encoding="utf-8")


def open_private(path: Path) -> IO[bytes]:
    """``path`` opened for writing bytes (truncated), 0600 whatever the umask, also when it
    existed with another mode: for files written as they come (an MCAP of person crops)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, PRIVATE_MODE)
    os.fchmod(fd, PRIVATE_MODE)
    return os.fdopen(fd, "wb")


def create_private(path: Path) -> None:
    """Create ``path`` empty with mode 0600 if it does not exist (before a library such as
    SQLite creates it with the umask's mode; SQLite's ``-wal``/``-shm`` files copy the mode)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, PRIVATE_MODE)
    except FileExistsError:
        return
    os.close(fd)
