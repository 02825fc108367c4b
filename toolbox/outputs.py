"""Output files: checked before any work, written atomically, readable as the umask says.

- ``check_outputs`` refuses, before anything is computed or written, an output whose folder is
  missing, not a folder or not writable, a path that is a folder, a wrong suffix, or two outputs
  on one path: a command either writes every output it was asked for or none.
- ``atomic_write`` writes a temporary file beside the target and renames it into place, so a
  failed or interrupted run leaves the previous file (or none), never half of one. A symbolic
  link is followed (the file it points to is replaced, the link stays); a stream
  (``/dev/stdout``, ``/dev/null``, a FIFO) is written directly. The new file
  gets the mode a plain ``open()`` would give (``0o666 & ~umask``), or keeps the mode of the
  file it replaces (``toolbox design --write``).
- The temporary file is locked (``flock``) while it is written; the next write into the same
  folder removes temporary files left by a killed run (unlocked), never one being written.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from toolbox.errors import OutputError, printable

try:
    import fcntl
except ImportError:  # not POSIX: stale temporary files are then only removed by age
    fcntl = None  # type: ignore[assignment]

# ".<name>.<8 random characters><suffix>", as tempfile.mkstemp names them below
_TEMP = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}(?P<suffix>\.[^./]*)?$")
STALE_AGE_S = 24 * 3600.0  # without flock: a temporary file this old is stale


def _say(path: Path | str) -> str:
    return printable(str(path), 200)


def check_outputs(outputs: Sequence[tuple[str | Path | None, str, tuple[str, ...]]]) -> None:
    """Check each ``(path, option, suffixes)`` (``path`` None: not asked for) before any work:
    the suffix is one of ``suffixes`` (empty: any), the path is not a folder, its folder exists
    and is writable, and no two outputs share a path. Raises ``OutputError`` naming the option."""
    seen: dict[Path, str] = {}
    for raw, option, suffixes in outputs:
        if raw is None:
            continue
        path = Path(raw)
        what = f"{option} {_say(path)}"
        stream = is_stream(path)
        text_out = not suffixes or ".csv" in suffixes or ".json" in suffixes
        if suffixes and path.suffix.lower() not in suffixes and not (stream and text_out):
            raise OutputError(f"{what}: must end in {' or '.join(suffixes)}")
        if path.is_dir():
            raise OutputError(f"{what}: is a folder; give a file name")
        if stream:  # /dev/stdout, a FIFO: written in place, nothing to rename
            continue
        if path.is_symlink():
            path = path.resolve()
        if path.exists() and not path.is_file():
            raise OutputError(f"{what}: exists and is not a regular file")
        check_folder(path.parent if str(path.parent) else Path("."), what)
        key = path.resolve()
        if key in seen:
            raise OutputError(f"{what}: is also the path of {seen[key]}; give two files")
        seen[key] = option


def is_stream(path: Path) -> bool:
    """``path`` is a character device or a FIFO (``/dev/stdout``, ``/dev/null``, a named
    pipe): written directly, never replaced by a rename (which would replace the device)."""
    try:
        return path.is_char_device() or path.is_fifo()
    except OSError:
        return False


def check_folder(folder: Path, what: str) -> None:
    """``folder`` exists, is a folder and accepts a new file (tried, then removed: permission
    bits do not tell for root, read-only mounts or ACLs)."""
    if not folder.exists():
        raise OutputError(f"{what}: the folder {_say(folder)} does not exist")
    if not folder.is_dir():
        raise OutputError(f"{what}: {_say(folder)} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".toolbox-probe.", dir=folder)
    except OSError as exc:
        raise OutputError(f"{what}: cannot write in the folder {_say(folder)} "
                          f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def file_mode(path: Path) -> int:
    """The mode for a new version of ``path``: its current mode, else ``0o666 & ~umask``."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def remove_stale_temporaries(folder: Path, name: str | None = None,
                             recursive: bool = False) -> list[Path]:
    """Remove temporary files of interrupted writes in ``folder`` (those of ``name`` only, when
    given), skipping any that a running write holds locked. Returns what was removed."""
    removed: list[Path] = []
    try:
        candidates = folder.rglob(".*") if recursive else folder.glob(".*")
        for tmp in candidates:
            m = _TEMP.match(tmp.name)
            if m is None or (name is not None and m.group("name") != name):
                continue
            if tmp.is_file() and not tmp.is_symlink() and _is_stale(tmp):
                with contextlib.suppress(OSError):
                    tmp.unlink()
                    removed.append(tmp)
    except OSError:  # a folder we cannot list: nothing of ours is there
        pass
    return removed


def _is_stale(tmp: Path) -> bool:
    if fcntl is None:
        import time

        try:
            return time.time() - tmp.stat().st_mtime > STALE_AGE_S
        except OSError:
            return False
    try:
        fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False  # a live write holds it
    finally:
        os.close(fd)  # closing releases our lock
    return True


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place."""
    return write_all([(path, write)])[0]


def write_all(outputs: Sequence[tuple[str | Path, Callable[[Path], None]]]) -> list[Path]:
    """Every ``(path, write)``: each written to a temporary file beside its path, and only
    once all are written, renamed into place together. A failure while writing any of them
    (a full disk, an error, an interrupt) leaves none written and the earlier versions as they
    were. Streams (``/dev/stdout``, a FIFO) are written directly, after the files."""
    staged: list[tuple[Path, Path, int]] = []  # (temporary, final path, its descriptor)
    streams: list[tuple[Path, Callable[[Path], None]]] = []
    done: list[Path] = []
    try:
        for raw, write in outputs:
            path = Path(raw)
            if path.is_symlink():  # write the file it points to; the link stays (and
                path = path.resolve()  # /dev/stdout is never replaced by a file)
            if is_stream(path):
                streams.append((path, write))
                continue
            tmp, fd = _temporary(path)
            staged.append((tmp, path, fd))
            try:
                write(tmp)
                os.chmod(tmp, file_mode(path))
            except OSError as exc:
                if isinstance(exc, (BlockingIOError, InterruptedError)):
                    raise
                raise OutputError(f"{_say(path)}: could not be written "
                                  f"({exc.strerror or exc})") from exc
        for tmp, path, _ in staged:
            os.replace(tmp, path)
            done.append(path)
    finally:
        for tmp, _, fd in staged:
            tmp.unlink(missing_ok=True)  # nothing left where a rename did not happen
            os.close(fd)
    for path, write in streams:
        try:
            write(path)
        except OSError as exc:
            raise OutputError(f"{_say(path)}: could not be written "
                              f"({exc.strerror or exc})") from exc
        done.append(path)
    return done


def _temporary(path: Path) -> tuple[Path, int]:
    """A locked temporary file beside ``path`` (see ``remove_stale_temporaries``)."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{_say(path)}: the folder {_say(parent)} does not exist")
    if path.is_dir():
        raise OutputError(f"{_say(path)}: is a folder; give a file name")
    remove_stale_temporaries(parent, path.name)
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix,
                                        dir=parent)
    except OSError as exc:
        raise OutputError(f"{_say(path)}: cannot write in {_say(parent)} "
                          f"({exc.strerror or exc})") from None
    if fcntl is not None:
        fcntl.flock(fd, fcntl.LOCK_EX)  # held until the rename: see remove_stale_...
    return Path(tmp_name), fd


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_bytes(data))

