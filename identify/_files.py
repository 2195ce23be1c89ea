"""The checks every versioned ``.npz`` file of this package goes through when it is read."""

from __future__ import annotations

import os
import zipfile

import numpy as np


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
