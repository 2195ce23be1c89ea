"""The checks every versioned ``.npz`` file of this package goes through when it is read, and
the one way its files are written (:func:`atomic_write`)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import secrets
import socket
import stat
import zipfile
import zlib
from collections.abc import Iterator
from typing import IO, Any

import numpy as np

from servo_pendulum.errors import ConfigError, ServoPendulumError

#: The default limit on the total size of a file's arrays (the sum of the uncompressed sizes its
#: zip directory declares), checked before anything is decompressed: 2 GiB. Every loader takes
#: ``max_bytes`` to change it.
MAX_BYTES = 2 * 2**30

#: The integrity check's field: ``"sha256:"`` and the hex SHA-256 of :func:`checksum`.
CHECKSUM = "checksum"

_CHUNK = 1 << 24  # bytes read from a zip member at a time (no second copy of a large array)


def checksum(arrays: dict[str, np.ndarray]) -> str:
    """``"sha256:<hex>"`` over every array but ``checksum`` itself, in sorted key order: for each,
    its name, dtype (``dtype.str``), shape, the length of its data and its data in C order."""
    h = hashlib.sha256()
    for key in sorted(k for k in arrays if k != CHECKSUM):
        a = np.ascontiguousarray(arrays[key])
        shape = ",".join(str(n) for n in a.shape)
        h.update(f"{key}\0{a.dtype.str}\0{shape}\0".encode())
        h.update(a.nbytes.to_bytes(8, "little"))
        h.update(a.reshape(-1).view(np.uint8).data if a.nbytes else b"")  # the bytes, not a copy
    return "sha256:" + h.hexdigest()


def with_checksum(arrays: dict[str, Any]) -> dict[str, np.ndarray]:
    """``arrays`` as :func:`numpy.savez` stores them, with their :func:`checksum` added."""
    out = {k: np.asanyarray(v) for k, v in arrays.items()}
    out[CHECKSUM] = np.array(checksum(out))
    return out


def _read_member(z: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, fail) -> np.ndarray:
    """One ``.npy`` member, its header checked against the size the zip declares before the
    array is allocated (a header may claim any shape)."""
    with z.open(info) as f:
        major, _ = np.lib.format.read_magic(f)
        read_header = {1: np.lib.format.read_array_header_1_0, 2: np.lib.format.read_array_header_2_0}.get(major)
        if read_header is None:
            raise fail(f"array {name!r} has an unsupported .npy version {major}", name)
        shape, fortran_order, dtype = read_header(f)
        if dtype.hasobject or dtype.itemsize == 0 or dtype.fields is not None or dtype.subdtype is not None:
            raise fail(f"array {name!r} has dtype {dtype}, not a plain number, boolean or string type", name)
        count = math.prod(shape)
        nbytes = count * dtype.itemsize
        stored = info.file_size - f.tell()
        if nbytes != stored:
            raise fail(f"array {name!r} declares shape {shape} of {dtype} ({nbytes} bytes) but holds {stored}", name)
        buf = bytearray(nbytes)
        view = memoryview(buf)
        done = 0
        while done < nbytes:
            chunk = f.read(min(_CHUNK, nbytes - done))
            if not chunk:
                raise fail(f"array {name!r} ends after {done} of {nbytes} bytes", name)
            view[done : done + len(chunk)] = chunk
            done += len(chunk)
        if f.read(1):  # also where the zip's CRC-32 is checked
            raise fail(f"array {name!r} holds more than its {nbytes} bytes", name)
    arr = np.frombuffer(buf, dtype=dtype, count=count)
    return arr.reshape(shape[::-1]).T if fortran_order else arr.reshape(shape)


def declared_bytes(file: IO[bytes]) -> int:
    """The arrays' total size the zip directory of ``file`` declares (0 if it has none to read:
    the loader then says why)."""
    try:
        with zipfile.ZipFile(file) as z:
            return sum(i.file_size for i in z.infolist())
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, NotImplementedError):
        return 0
    finally:
        file.seek(0)


def _starts_like_npy(path: Any) -> bool:
    """The file begins with the .npy magic (``np.save``'s output, not an archive)."""
    if isinstance(path, (str, os.PathLike)):
        with open(path, "rb") as f:
            return f.read(6) == b"\x93NUMPY"
    start = path.tell()
    try:
        return path.read(6) == b"\x93NUMPY"
    finally:
        path.seek(start)


def read_npz(
    path: str | os.PathLike | IO[bytes],
    *,
    format_name: str,
    version: int | tuple[int, ...],
    required: set[str],
    what: str,
    error: type[ServoPendulumError],
    max_bytes: int = MAX_BYTES,
) -> dict[str, np.ndarray]:
    """All arrays of the archive at ``path``, once its format tag, version, checksum and keys are right.

    ``version`` is the one version this release reads, or a tuple of the versions it reads.
    The arrays' total size as the zip declares it must not exceed ``max_bytes`` (checked before
    reading any); each array's header must agree with its declared size; object arrays are
    refused (nothing is unpickled). A file with a ``checksum`` (:func:`checksum`) must match it;
    one without (written before checksums existed) is read as it is.

    Anything else raises ``error`` with a message that names the file and the problem, and its
    ``field`` the array at fault (``"file"`` when no one array is); a missing file stays a
    ``FileNotFoundError``.
    """
    label = path if isinstance(path, (str, os.PathLike)) else "<bytes>"

    def fail(message: str, field: str) -> ServoPendulumError:
        return error(f"{label}: {message}", field)

    if not (isinstance(max_bytes, (int, np.integer)) and not isinstance(max_bytes, bool) and max_bytes >= 0):
        raise ConfigError(f"max_bytes must be a non-negative integer, got {max_bytes!r}", "max_bytes")
    try:
        if _starts_like_npy(path):
            raise fail(f"not a {what}: a single .npy array, not an .npz archive", "file")
        z = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, NotImplementedError) as e:
        if isinstance(e, ServoPendulumError):
            raise
        raise fail(f"not a {what} (.npz): {e}", "file") from e
    with z:
        infos = z.infolist()
        names = [i.filename for i in infos]
        if len(set(names)) != len(names) or not all(n.endswith(".npy") for n in names):
            raise fail(f"not a {what}: an .npz holds distinct .npy arrays, this zip holds {names[:8]}", "file")
        total = sum(i.file_size for i in infos)
        if total > max_bytes:
            raise fail(f"its arrays declare {total} bytes, more than max_bytes = {max_bytes}", "file")
        keys = {n[: -len(".npy")] for n in names}
        by_key = dict(zip((n[: -len(".npy")] for n in names), infos))

        def read(key: str) -> np.ndarray:
            try:
                return _read_member(z, by_key[key], key, fail)
            except ServoPendulumError:
                raise
            except (
                ValueError,
                SyntaxError,
                TypeError,
                RecursionError,
                MemoryError,
                OverflowError,
                EOFError,
                OSError,
                NotImplementedError,
                zipfile.BadZipFile,
                zlib.error,
            ) as e:
                raise fail(f"{what} file is corrupt in {key!r}: {type(e).__name__}: {e}", key) from e

        tag = read("format") if "format" in keys else None
        if tag is None or tag.shape != () or tag.dtype.kind != "U" or str(tag) != format_name:
            found = None if tag is None else (str(tag) if tag.dtype.kind == "U" and tag.size == 1 else repr(tag))
            raise fail(f"not a {what} (format tag {found!r}, expected {format_name!r})", "format")
        got = read("format_version") if "format_version" in keys else None
        accepted = (version,) if isinstance(version, int) else tuple(version)
        if got is None or got.shape != () or got.dtype.kind not in "iu" or int(got) not in accepted:
            reads = ", ".join(str(v) for v in accepted)
            shown = None if got is None else (int(got) if got.shape == () and got.dtype.kind in "iu" else repr(got))
            raise fail(f"{what} format version {shown} is not supported (this release reads {reads})", "format_version")
        missing = required - keys
        if missing:
            raise fail(f"{what} file is missing {sorted(missing)}", sorted(missing)[0])
        fields = {k: read(k) for k in sorted(keys)}
    if CHECKSUM in fields:
        stored = fields[CHECKSUM]
        if stored.shape != () or stored.dtype.kind != "U" or not str(stored).startswith("sha256:"):
            raise fail(f"{CHECKSUM} must be a string 'sha256:<hex>', got {stored!r}", CHECKSUM)
        if str(stored) != checksum(fields):
            raise fail(f"{what} file is damaged: its arrays do not match their checksum", CHECKSUM)
        del fields[CHECKSUM]
    return fields


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", **open_args: Any) -> Iterator[IO[Any]]:
    """A file to write ``path``'s new content into, put in place only once it is complete.

    The content goes to a temporary file in the same folder (so the rename stays on one file
    system), which is flushed and fsynced, then renamed over ``path`` by ``os.replace`` (atomic
    on POSIX and Windows) and the folder fsynced. If anything fails first (an exception in the ``with``
    body, a full disk, a file-size limit), the temporary file is removed and ``path`` keeps its
    previous content. A kill -9 mid-write leaves a stray ``.NAME.HOST-PID-TOKEN.tmp`` beside it; the
    next successful save of ``NAME`` removes those whose process is gone (POSIX). The new file
    gets the old one's permissions, or the usual ones (0o666 less the umask) if it is new.
    ``mode`` is ``"wb"`` or ``"w"``; ``open_args`` go to :func:`open` (``encoding``, ``newline``).
    """
    if mode not in ("wb", "w"):
        raise ConfigError(f"atomic_write writes whole files: mode 'wb' or 'w', got {mode!r}", "mode")
    target = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(target))
    while True:
        tmp = os.path.join(folder, f".{name}.{_HOST}-{os.getpid()}-{secrets.token_hex(4)}.tmp")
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
    with contextlib.suppress(OSError):
        _remove_orphans(folder, name)


#: This machine in temporary names (a process id means nothing on another host sharing the folder).
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _remove_orphans(folder: str, name: str) -> None:
    """Remove the temporaries of ``name`` that writers on this host left when killed mid-write
    (kill -9 skips every cleanup): those whose process no longer exists."""
    if os.name != "posix":  # os.kill(pid, 0) would terminate the process on Windows
        return
    prefix = f".{name}.{_HOST}-"
    for entry in os.scandir(folder):
        if not (entry.name.startswith(prefix) and entry.name.endswith(".tmp")):
            continue
        pid = entry.name[len(prefix) : -len(".tmp")].split("-")[0]
        if pid.isdigit() and not _alive(int(pid)):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: it exists, run by someone else
        return True
    return True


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


class Fields:
    """Typed access to the arrays :func:`read_npz` returned: each getter checks the array's dtype,
    shape, finiteness and range before anything uses it, and raises ``error`` naming the field."""

    def __init__(self, fields: dict[str, np.ndarray], path: Any, error: type[ServoPendulumError]) -> None:
        self.fields = fields
        self.label = path if isinstance(path, (str, os.PathLike)) else "<bytes>"
        self.error = error

    def fail(self, field: str, message: str) -> ServoPendulumError:
        return self.error(f"{self.label}: {field}: {message}", field)

    def array(self, key: str, kinds: str, ndim: int, itemsize: int | None = None) -> np.ndarray:
        """``key`` as an array of ``ndim`` dimensions whose dtype kind is one of ``kinds``."""
        if key not in self.fields:
            raise self.fail(key, f"the file is missing {key!r}")
        a = self.fields[key]
        if a.dtype.kind not in kinds or (itemsize is not None and a.dtype.itemsize != itemsize):
            raise self.fail(key, f"has dtype {a.dtype}, expected {_KINDS.get(kinds, kinds)}")
        if a.ndim != ndim:
            raise self.fail(key, f"must have {ndim} dimension(s), got shape {a.shape}")
        return a

    def integer(self, key: str, lo: int, hi: int) -> int:
        """A 0-d integer array (not a boolean) with a value in [lo, hi]."""
        v = int(self.array(key, "iu", 0))
        if not lo <= v <= hi:
            raise self.fail(key, f"must be an integer in [{lo}, {hi}], got {v}")
        return v

    def integers(self, key: str, lo: int, hi: int) -> list[int]:
        """A 1-d integer array with every value in [lo, hi]."""
        a = self.array(key, "iu", 1)
        values = [int(v) for v in a.tolist()]
        if any(not lo <= v <= hi for v in values):
            raise self.fail(key, f"must hold integers in [{lo}, {hi}], got {values[:8]}")
        return values

    def boolean(self, key: str) -> bool:
        return bool(self.array(key, "b", 0))

    def floats(self, key: str, ndim: int = 1) -> np.ndarray:
        """A float64 array of ``ndim`` dimensions, every value finite."""
        a = self.array(key, "f", ndim, itemsize=8)
        if not np.all(np.isfinite(a)):
            raise self.fail(key, "must be finite (holds NaN or infinity)")
        return a.astype(np.float64, copy=False)

    def json_object(self, key: str) -> dict[str, Any]:
        """A 0-d string array holding a JSON object."""
        text = str(self.array(key, "U", 0))
        try:
            value = json.loads(text)
        except (ValueError, RecursionError) as e:
            raise self.fail(key, f"is not valid JSON: {type(e).__name__}: {str(e)[:200]}") from e
        if not isinstance(value, dict):
            raise self.fail(key, f"must be a JSON object, got {type(value).__name__}")
        return value


_KINDS = {"iu": "an integer type", "b": "bool", "f": "a float type", "U": "a string", "fiu": "a real number type"}


def number(x: Any) -> bool:
    """``x`` is a JSON number (an int or a float, not a boolean)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def check_json(fields: Fields, key: str, value: Any, path: str, expected: str, ok: bool) -> None:
    """Raise ``fields``' error (field ``key``) unless ``ok``: ``path`` inside ``key``'s JSON is not ``expected``."""
    if not ok:
        raise fields.fail(key, f"{path} must be {expected}, got {str(value)[:80]!r}")
