"""The command line's errors (issue 13, item 6): one line on stderr, never a traceback; exit 1 when
the work fails, 2 when the command or its input is wrong, 0 when the work is done (plots left out
without matplotlib). Each case is a subprocess or a call of ``cli.main``."""

import errno
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from servo_pendulum import (
    ConfigError,
    DataError,
    DatasetFormatError,
    EnvStateError,
    ModelFormatError,
    ParameterError,
    TrainingError,
    __version__,
    cli,
    workflow,
)

QUICK_TRAIN = ["--structure", "arx", "--duration", "10", "--validation-duration", "5", "--heldout-duration", "5"]
QUICK_TRAIN += ["--no-progress"]


def _run(args, *, prelude="", env=None):
    """``servo-pendulum ARGS`` in a fresh interpreter, after ``prelude`` (Python statements)."""
    code = f"import sys\n{prelude}\nfrom servo_pendulum.cli import main\nraise SystemExit(main(sys.argv[1:]))"
    full_env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", **(env or {})}
    full_env.pop("SERVO_PENDULUM_TRACEBACK", None)
    return subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=full_env, timeout=300
    )


def _no_traceback(err: str) -> None:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) <= 1, err


NO_MATPLOTLIB = "sys.modules['matplotlib'] = None  # as if it were not installed"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A 2 s closed-loop dataset from ``collect``."""
    out = tmp_path_factory.mktemp("collect")
    assert cli.main(["collect", "--duration", "2", "--no-plot", "--out", str(out)]) == 0
    return out / "dataset.npz"


def test_version():
    done = _run(["--version"])
    assert done.returncode == 0 and done.stdout.strip() == f"servo-pendulum {__version__}"


def test_train_without_matplotlib_writes_the_model_and_exits_0(tmp_path):
    out = tmp_path / "train"
    done = _run(["train", *QUICK_TRAIN, "--out", out], prelude=NO_MATPLOTLIB)
    assert done.returncode == 0, done.stderr
    _no_traceback(done.stderr)
    assert "matplotlib is not installed, plots skipped" in done.stderr
    assert (out / "model.npz").is_file() and (out / "table.json").is_file()
    assert not list(out.glob("*.png"))
    manifest = json.loads((out / "manifest.json").read_text())
    assert not [p for p in manifest["outputs"] if p.endswith(".png")]
    assert manifest["config"]["plot"] is False  # the run folder says what was made


def test_collect_without_matplotlib_and_with_it(tmp_path):
    done = _run(["collect", "--duration", "1", "--out", tmp_path / "a"], prelude=NO_MATPLOTLIB)
    assert done.returncode == 0 and "plots skipped" in done.stderr
    assert (tmp_path / "a" / "dataset.npz").is_file() and not (tmp_path / "a" / "collect.png").exists()
    pytest.importorskip("matplotlib")
    assert cli.main(["collect", "--duration", "1", "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "collect.png").is_file()


def test_a_dataset_whose_metadata_is_null_is_one_line_exit_2(dataset, tmp_path, capsys):
    with np.load(dataset) as f:
        arrays = dict(f)
    bad = tmp_path / "null.npz"
    arrays.pop("checksum", None)  # an edited file without its checksum reads as an earlier version's
    np.savez(bad, **{**arrays, "metadata": np.array("null")})
    for argv in (["train", *QUICK_TRAIN, "--data", bad], ["sweep", "--hidden", "2", "--data", bad]):
        assert cli.main([*map(str, argv), "--no-plot", "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert "error:" in err and "metadata: must be a JSON object" in err and "NoneType" in err
        _no_traceback(err)
    done = _run(["train", *QUICK_TRAIN, "--data", bad, "--no-plot", "--out", tmp_path / "out"])
    assert done.returncode == 2 and "metadata" in done.stderr
    _no_traceback(done.stderr)


def test_missing_files_are_one_line_exit_2(tmp_path, capsys):
    missing = tmp_path / "nope.npz"
    for argv in (
        ["train", *QUICK_TRAIN, "--data", missing],
        ["sweep", "--data", missing],
        ["compare", "--model", missing],
        ["identify", "--data", tmp_path / "nope.csv", "--input", "u", "--output", "y", "--dt", "0.1"],
        ["rl", "eval", "--policy", tmp_path / "no-run", "--env", "true"],
    ):
        assert cli.main([*map(str, argv), "--out", str(tmp_path / "out")]) == 2, argv
        err = capsys.readouterr().err
        assert "error:" in err and "nope" in err or "no-run" in err, err
        _no_traceback(err)
    done = _run(["compare", "--model", missing, "--out", tmp_path / "out"])
    assert done.returncode == 2 and "nope.npz" in done.stderr
    _no_traceback(done.stderr)


def test_an_out_that_cannot_be_a_folder_is_exit_2(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("")
    for out in (a_file, a_file / "sub"):  # a file where the folder should be, or inside one
        assert cli.main(["collect", "--duration", "1", "--no-plot", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "collect: error:" in err and str(a_file) in err
        _no_traceback(err)


def test_a_write_that_fails_is_one_line_exit_1(tmp_path):
    """A file-size limit (as a full disk would) makes writing the dataset fail: exit 1, no traceback."""
    limit = (
        "import resource, signal\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of killing us\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))"
    )
    done = _run(["collect", "--duration", "5", "--no-plot", "--out", tmp_path / "c"], prelude=limit)
    assert done.returncode == 1, done.stderr
    assert "collect: error: File too large" in done.stderr
    _no_traceback(done.stderr)


def test_bad_arguments_are_argparse_usage_errors_exit_2(capsys):
    for argv in (["train", "--hidden", "ten"], ["collect", "--duration", "-1"], ["nonsense"], []):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 2
        _no_traceback(capsys.readouterr().err)
    done = _run(["train", "--epochs", "x"])
    assert done.returncode == 2 and "usage:" in done.stderr
    _no_traceback(done.stderr)


def test_a_damaged_model_never_gives_a_traceback(surrogate_model, tmp_path):
    """A model whose output_max is shorter than output_min: a panic of the native code on the first
    step today (exit 1, an internal error), a ModelFormatError once the loader checks it (exit 2)."""
    surrogate_model.save(tmp_path / "model.npz")
    with np.load(tmp_path / "model.npz") as f:
        arrays = dict(f)
    arrays["output_max"] = arrays["output_max"][:2]
    np.savez(tmp_path / "bad.npz", **arrays)
    argv = ["compare", "--model", tmp_path / "bad.npz", "--episodes", "1", "--steps", "5", "--no-plot"]
    done = _run([*argv, "--no-progress", "--out", tmp_path / "cmp"], env={"RUST_BACKTRACE": "0"})
    assert done.returncode in (1, 2), done.stderr
    _no_traceback(done.stderr)
    assert "compare: error:" in done.stderr
    if done.returncode == 1:
        assert "internal error in the native code" in done.stderr


class PanicException(BaseException):
    """Stands in for pyo3's PanicException (a BaseException, matched by its name)."""


@pytest.mark.parametrize(
    "error, code",
    [
        (ConfigError("epochs must be positive", "epochs"), 2),
        (ParameterError("M must be positive", "M"), 2),
        (DataError("u has NaN", "u"), 2),
        (DatasetFormatError("not a dataset", "format"), 2),
        (ModelFormatError("not a model", "format"), 2),
        (ValueError("could not convert string to float"), 2),
        (FileNotFoundError(errno.ENOENT, "No such file or directory", "x.npz"), 2),
        (ImportError("needs scipy"), 2),
        (TrainingError("non-finite errors at the start", "horizon"), 1),
        (EnvStateError("the state is not finite", "x_dot"), 1),
        (OSError(errno.ENOSPC, "No space left on device", "runs/t/model.npz"), 1),
        (PermissionError(errno.EACCES, "Permission denied", "runs/t"), 1),
        (MemoryError(), 1),
        (RuntimeError("something inside broke"), 1),
        (PanicException("index out of bounds: the len is 3 but the index is 5"), 1),
        (KeyboardInterrupt(), 130),
    ],
)
def test_exit_codes_by_error(error, code, monkeypatch, capsys, tmp_path):
    def fail(config):
        raise error

    monkeypatch.setattr(workflow, "collect_data", fail)
    monkeypatch.delenv("SERVO_PENDULUM_TRACEBACK", raising=False)
    assert cli.main(["collect", "--no-plot", "--out", str(tmp_path)]) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("servo-pendulum collect: error: "), err
    text = str(error) if not isinstance(error, OSError) else error.strerror
    assert text in err
    if isinstance(error, PanicException):
        assert "internal error" in err
    if isinstance(error, OSError):
        assert error.filename in err


def test_system_exit_and_other_base_exceptions_pass_through(monkeypatch, tmp_path):
    for error in (SystemExit(3), GeneratorExit()):

        def fail(config, error=error):
            raise error

        monkeypatch.setattr(workflow, "collect_data", fail)
        with pytest.raises(type(error)):
            cli.main(["collect", "--no-plot", "--out", str(tmp_path)])


def test_the_traceback_on_request(monkeypatch, tmp_path):
    def fail(config):
        raise RuntimeError("inside")

    monkeypatch.setattr(workflow, "collect_data", fail)
    monkeypatch.setenv("SERVO_PENDULUM_TRACEBACK", "1")
    with pytest.raises(RuntimeError, match="inside"):
        cli.main(["collect", "--no-plot", "--out", str(tmp_path)])
