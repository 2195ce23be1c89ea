"""The checks every versioned ``.npz`` file of this package goes through when it is read, and
the one way its files are written (:func:`atomic_write`)."""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
import zipfile
from collections.abc import Iterator
from typing import IO, Any

import numpy as np

from servo_pendulum.errors import ConfigError


def read_npz(
    path: str | os.PathLike,
    *,
    format_name: str,
    version: int | tuple[int, ...],
    required: set[str],
    what: str,
    error: type[ValueError],
) -> dict[str, np.ndarray]:
    """All arrays of the archive at ``path``, once its format tag, version and keys are right.

    ``version`` is the one version this release reads, or a tuple of the versions it reads.

    Anything else raises ``error`` with a message that names the file and the problem; a missing
    file stays a ``FileNotFoundError``.
    """
    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise error(f"{path}: not a {what} (.npz): {e}") from e
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise error(f"{path}: not a {what}: a single .npy array, not an .npz archive")
    with archive:
        keys = set(archive.files)
        found = str(archive["format"]) if "format" in keys else None
        if found != format_name:
            raise error(f"{path}: not a {what} (format tag {found!r}, expected {format_name!r})")
        got = int(archive["format_version"]) if "format_version" in keys else None
        accepted = (version,) if isinstance(version, int) else tuple(version)
        if got not in accepted:
            reads = ", ".join(str(v) for v in accepted)
            raise error(f"{path}: {what} format version {got} is not supported (this release reads {reads})")
        missing = required - keys
        if missing:
            raise error(f"{path}: {what} file is missing {sorted(missing)}")
        try:
            return {k: archive[k] for k in keys}
        except (ValueError, zipfile.BadZipFile, EOFError, OSError) as e:
            raise error(f"{path}: {what} file is corrupt: {e}") from e


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", **open_args: Any) -> Iterator[IO[Any]]:
    """A file to write ``path``'s new content into, put in place only once it is complete.

    The content goes to a temporary file in the same folder (so the rename stays on one file
    system), which is flushed and fsynced, then renamed over ``path`` by ``os.replace`` (atomic
    on POSIX and Windows) and the folder fsynced. If anything fails first (an exception in the ``with``
    body, a full disk, a file-size limit), the temporary file is removed and ``path`` keeps its
    previous content; a kill -9 leaves at most a stray ``.NAME.*.tmp`` beside it. The new file
    gets the old one's permissions, or the usual ones (0o666 less the umask) if it is new.
    ``mode`` is ``"wb"`` or ``"w"``; ``open_args`` go to :func:`open` (``encoding``, ``newline``).
    """
    if mode not in ("wb", "w"):
        raise ConfigError(f"atomic_write writes whole files: mode 'wb' or 'w', got {mode!r}", "mode")
    target = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(target))
    while True:
        tmp = os.path.join(folder, f".{name}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
            break
        except FileExistsError:
            continue
    try:
        if os.chmod in os.supports_fd:
            with contextlib.suppress(FileNotFoundError):  # a new file keeps the umask's mode
                os.chmod(fd, stat.S_IMODE(os.stat(target).st_mode))
        with open(fd, mode, **open_args) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_folder(folder)


def _fsync_folder(folder: str) -> None:
    """Make the rename durable (POSIX; folders cannot be opened for that on Windows)."""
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


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_write`)."""
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(text)


def save_figure(fig: Any, path: str | os.PathLike, **savefig_args: Any) -> None:
    """``fig.savefig`` to ``path`` atomically, in the format its suffix names (PNG without one)."""
    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".").lower()
    with atomic_write(path) as f:
        fig.savefig(f, format=suffix or "png", **savefig_args)
