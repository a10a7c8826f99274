"""One atomic writer for every output of the program (project file, exports, report).

Every file is written to a temporary name *in the target's folder*
(``.<name>.<pid>.<random>.tmp``), flushed and fsynced, and renamed over the target
at the end; on any error the temporary files are removed and a previous output is
left untouched. Like a careful editor:

* a symbolic link is followed: the file it points at is replaced, the link stays;
* a read-only target is refused (``OutputError``), never silently replaced;
* the new file gets the previous file's permission bits (else the umask's);
* temporary files of an earlier crash (our pattern, left by a process that is no
  longer running, or older than a day) are removed on the next write to that folder.

``AtomicBatch`` writes several files (a PAT-B set, a COLMAP model, ``solve --export``)
so that none is renamed before all are written: a failure leaves the old set or
none, never half of a new one.

All file operations go through ``_ops`` so that tests can simulate a full disk or a
refused permission at any single write (``ENOSPC``, ``EACCES``).
"""
from __future__ import annotations

import errno
import logging
import os
import re
import secrets
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Optional, Union

log = logging.getLogger(__name__)

CHUNK_BYTES = 1 << 16  # written in pieces so that a full disk can strike at any one
ORPHAN_AGE_S = 24 * 3600  # a temporary file older than this is an orphan whatever its pid
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}(?:\.[a-z]+)?\.tmp$")


class OutputError(Exception):
    """An output that could not be written; the message is one line naming the file."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class _Ops:
    """The file operations the writer uses (looked up at call time: tests replace them to inject failures)."""

    def open(self, *a):
        return os.open(*a)

    def write(self, fd, data):
        return os.write(fd, data)

    def fsync(self, fd):
        return os.fsync(fd)

    def close(self, fd):
        return os.close(fd)

    def replace(self, src, dst):
        return os.replace(src, dst)

    def unlink(self, path):
        return os.unlink(path)

    def chmod(self, path, mode):
        return os.chmod(path, mode)


_ops = _Ops()


def _reason(exc: OSError) -> str:
    what = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EACCES, errno.EPERM, errno.EDQUOT):
        return f"cannot write: {what}; the previous file is unchanged"
    return f"cannot write: {what}"


def resolve_target(path) -> Path:
    """The file a write to ``path`` replaces: symbolic links followed; OutputError if it
    cannot be written (a read-only file, a folder, or a missing or read-only folder)."""
    path = Path(path)
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    if target.is_dir():
        raise OutputError(path, "is a folder, not a file")
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(path, f"cannot write: no folder {folder}")
    if target.exists():
        mode = target.stat().st_mode
        if not mode & 0o222 or not os.access(target, os.W_OK):
            raise OutputError(path, "is read-only; not overwritten (make it writable or choose another name)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(path, f"cannot write: the folder {folder} is read-only")
    return target


def temp_name(target: Path, tag: str = "") -> Path:
    """A fresh temporary name next to ``target`` in our pattern (``tag``: e.g. 'bak')."""
    suffix = f".{tag}" if tag else ""
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}{suffix}.tmp")


def clean_orphans(folder, name: Optional[str] = None, now: Optional[float] = None) -> list[Path]:
    """Remove the temporary files of crashed writers in ``folder`` (of target ``name`` only,
    if given): those whose process is gone or that are older than a day. The removed paths."""
    folder = Path(folder) if str(folder) else Path(".")
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = _TEMP_RE.match(entry.name)
        if not m or (name is not None and m.group("name") != name):
            continue
        pid = int(m.group("pid"))
        try:
            age = now - entry.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        if pid != os.getpid() and _alive(pid) and age < ORPHAN_AGE_S:
            continue
        if pid == os.getpid() and age < ORPHAN_AGE_S:
            continue  # ours, being written now (another thread)
        try:
            os.unlink(entry.path)
            removed.append(Path(entry.path))
            log.info("removed %s, a temporary file left by an earlier crash", entry.path)
        except OSError:
            pass
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def _mode_for(target: Path) -> int:
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def _write_temp(tmp: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to the new file ``tmp`` (created exclusively), fsynced, with ``mode``."""
    fd = _ops.open(str(tmp), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        view = memoryview(data)
        while view:
            n = _ops.write(fd, view[:CHUNK_BYTES])
            view = view[n:]
        _ops.fsync(fd)
    finally:
        _ops.close(fd)
    _ops.chmod(str(tmp), mode)


def _remove(tmp: Path) -> None:
    try:
        _ops.unlink(str(tmp))
    except FileNotFoundError:
        pass
    except OSError:  # the injected failure may strike here too: fall back on the real unlink
        try:
            os.unlink(tmp)
        except OSError:
            pass


def fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _as_bytes(data: Union[str, bytes]) -> bytes:
    return data.encode("utf-8") if isinstance(data, str) else bytes(data)


def write_atomic(path, data: Union[str, bytes]) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically; the path written
    (the link's target when ``path`` is a symbolic link). OutputError on failure."""
    batch = AtomicBatch()
    batch.add(path, data)
    return batch.commit()[0]


class AtomicBatch:
    """Several files written together: ``add`` each, then ``commit``. Nothing is renamed over
    an old file before every new file is written; any failure removes every temporary file."""

    def __init__(self):
        self._pending: list[tuple[Path, Path, bytes]] = []  # (asked path, target, data)

    def add(self, path, data: Union[str, bytes]) -> None:
        target = resolve_target(path)
        self._pending.append((Path(path), target, _as_bytes(data)))

    def commit(self) -> list[Path]:
        written: list[tuple[Path, Path, Path]] = []
        folders = {t.parent for _, t, _ in self._pending}
        for folder in folders:
            clean_orphans(folder)
        try:
            for asked, target, data in self._pending:
                tmp = temp_name(target)
                written.append((asked, target, tmp))
                _write_temp(tmp, data, _mode_for(target))
            for asked, target, tmp in written:
                _ops.replace(str(tmp), str(target))
        except OSError as exc:
            for asked, target, tmp in written:
                _remove(tmp)
            failed = written[-1][0] if written else (self._pending[0][0] if self._pending else "")
            raise OutputError(failed, _reason(exc)) from None
        finally:
            self._pending = []
        for folder in folders:
            fsync_folder(folder)
        return [t for _, t, _ in written]


@contextmanager
def batch():
    """``with atomic.batch() as b: b.add(path, text)``; committed when the block ends without error."""
    b = AtomicBatch()
    yield b
    b.commit()


def check_writable(paths: Iterable) -> None:
    """OutputError for the first of ``paths`` that could not be replaced (before a long computation)."""
    for p in paths:
        resolve_target(p)
