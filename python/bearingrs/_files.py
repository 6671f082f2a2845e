"""The one file writer of bearingrs: every file the library or the command line writes
(`Trajectory.save`, `Formation.to_json`, `ExploreResult.save`, the CLI's plots, tables and
positions) goes through `atomic_write`.

Rules, in order:

1. The target is `path` with every symbolic link followed (`os.path.realpath`): saving through
   a link rewrites the file the link points to and keeps the link.
2. An existing target that is not a regular file (a directory, a device such as /dev/full, a
   FIFO, a socket) is refused with `ParameterError`: a rename would replace the node.
3. The data go to a temporary file `.<name>.<pid>.<random>.tmp` in the target's directory, are
   flushed and fsync'ed, renamed over the target (`os.replace`, atomic on POSIX), and the
   directory is fsync'ed so the rename itself survives a crash.
4. On any failure (including KeyboardInterrupt) the temporary file is removed; a save killed
   outright (SIGKILL, power loss) leaves one behind, and the next successful save of the same
   target removes it (temporary files of that target whose process is gone).

A new file gets the usual mode (0666 minus the umask); an existing target keeps its mode.

>>> import os, tempfile
>>> from bearingrs._files import atomic_write_text
>>> with tempfile.TemporaryDirectory() as d:
...     real = os.path.join(d, "real.json")
...     link = os.path.join(d, "link.json")
...     os.symlink(real, link)
...     _ = atomic_write_text(link, "[1]")
...     open(real).read(), os.path.islink(link), sorted(os.listdir(d))
('[1]', True, ['link.json', 'real.json'])
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import secrets
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from ._core import ParameterError

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "checked_target", "save_figure"]

#: Temporary files of older bearingrs versions (no pid in the name) count as stale after this.
_LEGACY_STALE_SECONDS = 600.0


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def checked_target(path) -> Path:
    """The file a save to `path` writes: symbolic links followed; `ParameterError` when it exists
    and is not a regular file, or when the links loop.

    >>> from bearingrs._files import checked_target
    >>> try:
    ...     checked_target("/dev/null")
    ... except Exception as e:
    ...     print(type(e).__name__)
    ParameterError
    """
    try:
        raw = os.fspath(path)
    except TypeError:
        raise ParameterError(f"expected a file path, got {type(path).__name__}") from None
    if isinstance(raw, bytes):
        raw = os.fsdecode(raw)
    if raw == "":
        raise ParameterError("expected a file path, got an empty string")
    try:
        target = Path(os.path.realpath(raw, strict=False))
    except (OSError, RuntimeError) as exc:  # a symbolic-link loop
        raise ParameterError(f"cannot resolve {raw}: {exc}") from None
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return target
    except OSError as exc:
        if os.path.islink(target):  # a link loop that realpath left unresolved
            raise ParameterError(f"cannot resolve {raw}: {exc.strerror}") from None
        raise
    if not stat.S_ISREG(st.st_mode):
        shown = raw if str(target) == raw else f"{raw} (-> {target})"
        raise ParameterError(
            f"refusing to write {shown}: it is {_kind(st.st_mode)}, bearingrs writes regular files only"
        )
    return target


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    except OSError:
        return True
    return True


def _clean_stale(directory: Path, name: str) -> None:
    """Removes temporary files of target `name` left by killed saves (best effort)."""
    ours = re.compile(r"^\." + re.escape(name) + r"\.(\d+)\.[0-9a-f]+\.tmp$")
    legacy = (f".{name}.", f"{name}.tmp")  # mkstemp names of Trajectory.save; save_json's fixed name
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return
    now = time.time()
    for entry in entries:
        stale = False
        match = ours.match(entry.name)
        if match:
            stale = not _pid_alive(int(match.group(1)))
        elif (entry.name.startswith(legacy[0]) and entry.name.endswith(".tmp")) or entry.name == legacy[1]:
            try:
                stale = now - entry.stat(follow_symlinks=False).st_mtime > _LEGACY_STALE_SECONDS
            except OSError:
                stale = False
        if stale:
            with contextlib.suppress(OSError):
                if entry.is_file(follow_symlinks=False):
                    os.unlink(entry.path)


def _fsync_directory(directory: Path) -> None:
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)
    try:
        fd = os.open(directory, flags)
    except OSError:  # e.g. a platform without directory handles
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems do not support fsync on directories
        pass
    finally:
        os.close(fd)


def atomic_write(path, write: Callable[[IO[Any]], object], *, text: bool = False) -> Path:
    """Calls `write(fh)` on a temporary file next to the target of `path` and renames it over
    the target (the rules in the module docs). `text=True` hands `write` a UTF-8 text stream.
    Returns `path` as a `Path` (the name the caller gave, not the resolved target).
    """
    target = checked_target(path)
    directory = target.parent
    try:
        old_mode = stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        old_mode = None
    tmp = directory / f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o600)
    except OSError as exc:
        # Name the user's file, not the hidden temporary (a missing or read-only directory).
        raise type(exc)(exc.errno, f"cannot write {path}: {exc.strerror} (in {directory})") from None
    try:
        with os.fdopen(fd, "wb") as raw:
            if text:
                stream = io.TextIOWrapper(raw, encoding="utf-8", newline="")
                write(stream)
                stream.flush()
                stream.detach()
            else:
                write(raw)
            raw.flush()
            os.fsync(raw.fileno())
        os.chmod(tmp, old_mode if old_mode is not None else 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_directory(directory)
    _clean_stale(directory, target.name)
    return Path(path)


def atomic_write_text(path, text: str) -> Path:
    """`atomic_write` of a string (UTF-8)."""
    return atomic_write(path, lambda fh: fh.write(text), text=True)


def atomic_write_bytes(path, data: bytes) -> Path:
    """`atomic_write` of bytes."""
    return atomic_write(path, lambda fh: fh.write(data))


def save_figure(fig, path, **options) -> Path:
    """`fig.savefig` through `atomic_write`; the format comes from the suffix (default png)."""
    fmt = options.pop("format", None) or (Path(path).suffix.lstrip(".").lower() or "png")
    return atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, **options))
