"""The writer of a run folder: :class:`OutputFolder` (the layout is in :mod:`carma.runfolder`)."""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import re
import socket
import stat
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from carma.errors import ConfigError, DatasetError
from carma.files import open_private_append, write_private
from carma.runfolder.layout import (
    ANSWERS_DIR,
    CACHE_DIR,
    CACHE_ENTRY,
    FIXED_NAMES,
    JOURNAL,
    LOCK_FILE,
    MANIFEST,
    OWN_FILES,
    PROMPTS_DIR,
    RUN_FILE,
    STATE_DIR,
    check_person_id,
    check_timestamp,
    result_name,
)
from carma.runfolder.records import JOURNAL_FIELDS
from carma.untrusted import check_record, finite, json_lines, load_json_file, read_text

logger = logging.getLogger(__name__)


class OutputFolder:
    """``--out`` for one run: :meth:`open` locks it and prepares it (new, resumed or
    overwritten) and returns the journal of a resumed run; :meth:`write` and
    :meth:`journal` add to it; :meth:`close` releases the lock.

    Args:
        path: the folder.
        resume: continue the run the folder holds.
        overwrite: remove what carma wrote there before (nothing else) and start afresh.
        keep_cache: with ``overwrite``, keep the VLM response cache.
        journal: keep a journal (``carma ground`` writes none, only files).
    """

    def __init__(
        self,
        path: Path,
        *,
        resume: bool = False,
        overwrite: bool = False,
        keep_cache: bool = False,
        journal: bool = True,
    ) -> None:
        self.path = Path(path)
        self.resume = resume
        self.overwrite = overwrite
        self.keep_cache = keep_cache
        self.keeps_journal = journal
        self._lock: IO[str] | None = None
        self._manifest: IO[str] | None = None
        self._journal: IO[str] | None = None
        self._listed: set[str] = set()
        self._made: list[Path] = []  # folders open() created, innermost first
        self._fresh = False  # open() found no run here

    # -- open / close ---------------------------------------------------------------------
    def holds_run(self) -> bool:
        """Did a run here get as far as its first answer? A start that failed before (it made
        only the lock and an empty journal) holds none: the same command again just runs."""
        out = self.path
        if (out / RUN_FILE).exists() or any(name != JOURNAL for name in self._read_manifest()):
            return True
        journal = out / JOURNAL
        return journal.is_file() and journal.stat().st_size > 0

    def check(self) -> None:
        """:meth:`open`'s refusals (not a folder; holds a run without ``resume``/``overwrite``),
        without creating anything: a start is refused before it checks the reasoner and input."""
        out = self.path
        if out.exists() and not out.is_dir():
            raise ConfigError(f"{out}: --out exists and is not a folder")
        if (out / LOCK_FILE).is_file():
            with open(out / LOCK_FILE, encoding="utf-8") as handle:
                self._refuse_if_held(handle)
        self._refuse_a_run()

    def _refuse_a_run(self) -> None:
        if self.path.is_dir() and self.holds_run() and not (self.resume or self.overwrite):
            raise ConfigError(
                f"{self.path}: output folder already holds a run; pass --resume to continue it or --overwrite"
            )

    def open(self, configuration: str) -> list[dict[str, Any]]:
        """Lock the folder and make it ready; returns the journal of a resumed run."""
        out = self.path
        if out.exists() and not out.is_dir():
            raise ConfigError(f"{out}: --out exists and is not a folder")
        self._made = [p for p in (out, *out.parents) if not p.exists()]
        out.mkdir(mode=0o700, parents=True, exist_ok=True)  # person images: a new OUT is private
        self._refuse_links()
        self._acquire()
        try:
            existing = self.holds_run()
            self._refuse_a_run()
            if existing and self.overwrite:
                self._remove_own_files()
                existing = False
            journal = self._read_journal() if existing else []
            self._fresh = not existing
            if existing:
                self._check_configuration(configuration)
            self._listed = set(self._read_manifest())
            self._manifest = open_private_append(out / MANIFEST)
            if self.keeps_journal:
                self._journal = open_private_append(out / JOURNAL)
                self._list(JOURNAL)
            return journal
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for f in (self._journal, self._manifest):
            if f is not None:
                f.close()
        self._journal = self._manifest = None
        if self._lock is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None

    def discard(self, also: Iterable[str] = ()) -> None:
        """Undo :meth:`open` of a start that failed before its first answer: remove the lock,
        the empty journal and file list, the files named in ``also`` (e.g. a Memory file
        created for the run), and the folders open() created, if they are empty then.
        Nothing is removed from a folder that held a run or got an answer."""
        journal = self.path / JOURNAL
        answered = journal.is_file() and journal.stat().st_size > 0
        self.close()
        if not self._fresh or answered or any(n != JOURNAL for n in self._listed):
            return
        for name in (JOURNAL, MANIFEST, LOCK_FILE, *also):
            (self.path / name).unlink(missing_ok=True)
        for folder in (self.path / STATE_DIR, *self._made):
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty: nothing of the user's goes
        self._fresh = False

    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writing --------------------------------------------------------------------------
    def write(self, name: str, data: str | bytes) -> Path:
        """Write ``OUT/name`` atomically (0600), listing it first as carma's own."""
        path = self.path / name
        self._list(name)
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        write_private(path, data)
        return path

    def journal(self, entry: dict[str, Any]) -> None:
        """Append one answered prompt to the journal (flushed: a crash keeps it)."""
        assert self._journal is not None, "OutputFolder.open() first"
        self._journal.write(json.dumps(finite(entry)) + "\n")  # read back strictly on --resume
        self._journal.flush()

    def written(self) -> set[str]:
        """The files runs of this folder wrote (its manifest; readable before :meth:`open`)."""
        return set(self._read_manifest())

    def result_file(self, t: float, person: str, suffix: str = "json") -> str:
        name = result_name(t, person, suffix)
        return f"{PROMPTS_DIR}/{name}" if suffix == "jpg" else name

    def answer_file(self, t: float, person: str) -> str:
        """Where the answer stream's file of ``person`` at ``t`` goes (``answers/``)."""
        return f"{ANSWERS_DIR}/{result_name(t, person)}"

    def _list(self, name: str) -> None:
        if name in self._listed or self._manifest is None:
            return
        self._manifest.write(name + "\n")
        self._manifest.flush()
        os.fsync(self._manifest.fileno())  # listed before it exists, even across a power cut
        self._listed.add(name)

    # -- internals ------------------------------------------------------------------------
    def _refuse_links(self) -> None:
        """A planted symlink among carma's fixed names would have it write where the link
        points (outside ``OUT``): refused, as a ``.carma`` or ``cache`` that is not a folder."""
        for name in FIXED_NAMES:
            path = self.path / name
            try:
                mode = path.lstat().st_mode
            except FileNotFoundError:
                continue
            except OSError as e:
                raise ConfigError(f"{path}: cannot inspect ({e.strerror or e})") from e
            if stat.S_ISLNK(mode):
                raise ConfigError(f"{path}: a symlink; carma writes only real files and folders inside --out")
            folder = name in (ANSWERS_DIR, CACHE_DIR, PROMPTS_DIR, STATE_DIR)
            if folder != stat.S_ISDIR(mode) or (not folder and not stat.S_ISREG(mode)):
                kind = "a folder" if folder else "a regular file"
                raise ConfigError(f"{path}: not {kind}; move it away or choose another --out")

    def _acquire(self) -> None:
        (self.path / STATE_DIR).mkdir(mode=0o700, exist_ok=True)
        lock_path = self.path / LOCK_FILE
        try:
            # O_NOFOLLOW: a link planted after _refuse_links() is still never followed.
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o600)
        except OSError as e:
            raise ConfigError(f"{lock_path}: cannot open the lock ({e.strerror or e})") from e
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise ConfigError(f"{lock_path}: not a regular file")
        handle = os.fdopen(fd, "r+", encoding="utf-8")
        try:
            self._refuse_if_held(handle, keep=True)
        except ConfigError:
            handle.close()
            raise
        handle.seek(0)
        handle.truncate()
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime())
        handle.write(f"carma run pid {os.getpid()} on {socket.gethostname()} since {started}")
        handle.flush()
        self._lock = handle

    def _refuse_if_held(self, handle: IO[str], keep: bool = False) -> None:
        """Take the lock on ``handle`` (kept with ``keep``, else released at once); held by
        another run: a one-line error naming it."""
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = handle.read().strip() or "another process"
            raise ConfigError(
                f"{self.path}: in use by {holder}; wait for it to finish or choose another --out"
            ) from None
        if not keep:
            fcntl.flock(handle, fcntl.LOCK_UN)

    def _read_manifest(self) -> list[str]:
        path = self.path / MANIFEST
        if not path.exists():
            return []
        text = read_text(path, follow=False)
        return [line for line in text.splitlines() if line]

    def _read_journal(self) -> list[dict[str, Any]]:
        path = self.path / JOURNAL
        if not path.exists():
            return []
        entries: list[dict[str, Any]] = []
        torn = False
        for n, entry in json_lines(path, follow=False):
            if entry is None:
                # A run killed mid-write leaves at most one torn last line: redo that prompt.
                logger.warning("%s line %d: torn journal entry dropped (the prompt is asked again)", path, n)
                torn = True
                continue
            where = f"{path} line {n}"
            try:
                check_record(entry, JOURNAL_FIELDS, {"t", "person"}, where)
                check_timestamp(entry["t"], where)
                check_person_id(entry["person"], where)
            except DatasetError as e:
                raise ConfigError(f"{e} (not a journal entry)") from e
            entries.append(entry)
        if torn:
            write_private(path, "".join(json.dumps(e) + "\n" for e in entries))
        return entries

    def _check_configuration(self, configuration: str) -> None:
        run_file = self.path / RUN_FILE
        if not run_file.exists():
            return
        previous = load_json_file(run_file, follow=False)
        config = previous.get("config") if isinstance(previous, dict) else None
        if not isinstance(config, dict):
            raise ConfigError(f"{run_file}: not a carma run record (no 'config' object)")
        old = config.get("configuration")
        if old and old != configuration:
            raise ConfigError(f"{self.path}: holds a run of configuration {old}, not {configuration}")

    def _own_files(self) -> Iterable[Path]:
        """What earlier runs here wrote: the manifest's entries, or for a folder written
        before carma kept one, the fixed names and the files its journal names."""
        names = self._read_manifest()
        if not (self.path / MANIFEST).is_file():
            names = list(OWN_FILES)
            for entry in self._read_journal():
                with contextlib.suppress(TypeError, ValueError):
                    names += [self.result_file(float(entry["t"]), str(entry["person"]), s) for s in ("json", "jpg")]
        root = self.path.resolve()
        for name in dict.fromkeys(names):
            path = self.path / name
            # Only regular files inside the folder: a listed "../x" or a symlinked folder is skipped.
            if path.resolve().parent.is_relative_to(root) and (path.is_file() or path.is_symlink()):
                yield path

    def _remove_own_files(self) -> None:
        removed = 0
        for path in list(self._own_files()):
            path.unlink(missing_ok=True)
            removed += 1
        for folder in (PROMPTS_DIR, ANSWERS_DIR):
            with contextlib.suppress(OSError):
                (self.path / folder).rmdir()  # only when nothing else is in it
        if not self.keep_cache:
            removed += self._empty_cache()
        (self.path / MANIFEST).unlink(missing_ok=True)
        logger.info("%s: --overwrite removed %d files of earlier runs", self.path, removed)

    def _empty_cache(self) -> int:
        """Remove the response cache's entries (``cache/ab/ab….json``) and nothing else:
        a file of yours in ``cache/`` stays, and no link is followed."""
        cache = self.path / CACHE_DIR
        removed = 0
        if not cache.is_dir() or cache.is_symlink():
            return 0
        for shard in cache.iterdir():
            if shard.is_symlink() or not shard.is_dir() or not re.fullmatch(r"[0-9a-f]{2}", shard.name):
                continue
            for entry in shard.iterdir():
                if CACHE_ENTRY.fullmatch(entry.name) and entry.name.startswith(shard.name) and not entry.is_dir():
                    entry.unlink(missing_ok=True)
                    removed += 1
            with contextlib.suppress(OSError):
                shard.rmdir()  # only when nothing else is in it
        with contextlib.suppress(OSError):
            cache.rmdir()
        return removed


__all__ = ["OutputFolder"]
