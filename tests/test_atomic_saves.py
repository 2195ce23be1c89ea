"""Saves never destroy the previous file: every writer of a user file goes through
``identify._files.atomic_write`` (a temporary file in the same folder, flushed and fsynced, then
renamed over the target). Each failure below strikes mid-write; the old file must survive byte
for byte and no temporary file may be left."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from servo_pendulum.identify import Dataset, NarxEnsemble, NarxModel, _files
from servo_pendulum.workflow_config import read_manifest, write_manifest


@pytest.fixture(scope="module")
def models():
    rng = np.random.default_rng(0)
    u = rng.standard_normal((200, 1))
    y = np.sin(np.cumsum(u, axis=0) * 0.1)
    return [NarxModel.fit(u, y, hidden=h, max_epochs=3, output_lags=1, input_lags=1) for h in (1, 2)]


def dataset(n: int = 50, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    return Dataset(rng.standard_normal((n, 1)), rng.standard_normal((n, 4)), 0.01)


def failing_savez(written: int, error: BaseException):
    """An ``np.savez`` that writes ``written`` bytes into the file and then fails."""

    def savez(f, *args, **kwargs):
        f.write(b"\0" * written)
        raise error

    return savez


FAILURES = [
    pytest.param(OSError(errno.ENOSPC, "No space left on device"), id="full-disk"),
    pytest.param(OSError(errno.EFBIG, "File too large"), id="file-size-limit"),
    pytest.param(KeyboardInterrupt(), id="ctrl-c"),
]


def saves(models):
    """(name, the module whose np.savez the save calls, save(path, variant))."""
    ens = [NarxEnsemble(models), NarxEnsemble(models[:1], (-2.0, 2.0))]
    return [
        ("NarxModel.save", "servo_pendulum.identify.narx_format", lambda p, i: models[i].save(p)),
        ("Dataset.save", "servo_pendulum.identify.dataset", lambda p, i: dataset(50 + i, seed=i).save(p)),
        ("NarxEnsemble.save", "servo_pendulum.identify.ensemble", lambda p, i: ens[i].save(p)),
    ]


def listing(folder) -> list[str]:
    return sorted(os.listdir(folder))


@pytest.mark.parametrize("error", FAILURES)
@pytest.mark.parametrize("which", [0, 1, 2], ids=["model", "dataset", "ensemble"])
def test_a_save_that_fails_mid_write_leaves_the_old_file(tmp_path, monkeypatch, models, which, error):
    import importlib

    name, module, save = saves(models)[which]
    target = tmp_path / "file.npz"
    save(target, 0)
    before, files = target.read_bytes(), listing(tmp_path)
    monkeypatch.setattr(importlib.import_module(module).np, "savez", failing_savez(100, error))
    with pytest.raises(type(error)):
        save(target, 1)
    monkeypatch.undo()
    assert target.read_bytes() == before, name
    assert listing(tmp_path) == files, f"{name} left {set(listing(tmp_path)) - set(files)}"


def test_a_failed_fsync_leaves_the_old_file(tmp_path, monkeypatch, models):
    target = tmp_path / "model.npz"
    models[0].save(target)
    before = target.read_bytes()

    def fsync(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(_files.os, "fsync", fsync)
    with pytest.raises(OSError):
        models[1].save(target)
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert listing(tmp_path) == ["model.npz"]


def test_a_save_over_an_existing_file_replaces_it_whole(tmp_path, models):
    target = tmp_path / "model.npz"
    models[0].save(target)
    old = os.stat(target)
    os.chmod(target, 0o640)
    models[1].save(target)
    new = os.stat(target)
    # A new file renamed over the old one (not the old one truncated and rewritten), which keeps
    # the old one's permissions.
    assert new.st_ino != old.st_ino
    assert new.st_mode & 0o777 == 0o640
    assert NarxModel.load(target).hidden == 2
    assert listing(tmp_path) == ["model.npz"]


def test_a_new_file_gets_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    _files.write_text(tmp_path / "a.json", "{}")
    assert os.stat(tmp_path / "a.json").st_mode & 0o777 == 0o666 & ~umask


def test_text_writers_are_atomic_too(tmp_path, monkeypatch):
    from servo_pendulum.workflow_config import DemoConfig

    path = write_manifest(tmp_path, DemoConfig(out=tmp_path), [])
    before = path.read_bytes()
    real_open = open

    class HalfWritten:
        """A file whose write stores half the text, then finds the disk full."""

        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, text):
            self.f.write(text[: len(text) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_files, "open", lambda *a, **k: HalfWritten(real_open(*a, **k)), raising=False)
    with pytest.raises(OSError):
        write_manifest(tmp_path, DemoConfig(out=tmp_path), [tmp_path / "x.png"])
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert read_manifest(path)["outputs"] == []
    assert listing(tmp_path) == ["manifest.json"]


def test_kill_9_mid_save_never_destroys_the_previous_file(tmp_path):
    # The case: a kill -9 during a save lost the previous good file in 11 of 14 tries.
    target = tmp_path / "data.npz"
    dataset(10).save(target)
    code = textwrap.dedent(
        f"""
        import numpy as np
        from servo_pendulum.identify import Dataset
        rng = np.random.default_rng(1)
        d = Dataset(rng.standard_normal((400_000, 1)), rng.standard_normal((400_000, 4)), 0.01)
        print("saving", flush=True)
        while True:
            d.save({str(target)!r})
        """
    )
    rng = np.random.default_rng(0)
    for _ in range(5):
        child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == "saving"
            time.sleep(float(rng.uniform(0.05, 0.6)))
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=60)
        assert len(Dataset.load(target)) in (10, 400_000)
    stray = [f for f in listing(tmp_path) if f != "data.npz"]
    assert all(f.startswith(".data.npz.") and f.endswith(".tmp") for f in stray), stray
    # The next save clears what the killed writers left.
    dataset(10).save(target)
    assert listing(tmp_path) == ["data.npz"]


def test_a_save_removes_only_the_orphans_of_dead_writers(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    mine = f".data.npz.{_files._HOST}-{os.getpid()}-0000.tmp"  # a live writer's (this process)
    orphan = f".data.npz.{_files._HOST}-{dead.pid}-0000.tmp"
    other_host = f".data.npz.00000000-{dead.pid}-0000.tmp"  # a process id of another machine
    other_file = f".other.npz.{_files._HOST}-{dead.pid}-0000.tmp"
    for name in (mine, orphan, other_host, other_file):
        (tmp_path / name).write_bytes(b"partial")
    dataset(10).save(tmp_path / "data.npz")
    assert set(listing(tmp_path)) == {"data.npz", mine, other_host, other_file}


def test_the_writer_refuses_modes_that_do_not_write_a_whole_file(tmp_path):
    from servo_pendulum.errors import ConfigError

    with pytest.raises(ConfigError) as e, _files.atomic_write(tmp_path / "x", "ab"):
        pass
    assert e.value.field == "mode"
    assert listing(tmp_path) == []
