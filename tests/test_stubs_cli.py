"""The native module's type stubs, and the command line."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import servo_pendulum
from servo_pendulum.cli import main
from servo_pendulum.identify import Dataset


def test_native_stubs_match_the_compiled_module(tmp_path):
    pytest.importorskip("mypy", reason="mypy is in the test extra")
    package = Path(servo_pendulum.__file__).parent
    assert (package / "py.typed").exists()
    # Stubtest reads stubs from MYPYPATH; give it just this package's stubs, whatever the install mode.
    stubs = tmp_path / "servo_pendulum"
    stubs.mkdir()
    (stubs / "__init__.pyi").write_text("__version__: str\n")
    shutil.copy(package / "_native.pyi", stubs / "_native.pyi")
    out = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "servo_pendulum._native", "--mypy-config-file", "/dev/null"],
        capture_output=True,
        text=True,
        env={"MYPYPATH": str(tmp_path), "PATH": "/usr/bin:/bin"},
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_collect_writes_dataset_and_plot(tmp_path, capsys):
    pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")
    rc = main(
        ["collect", "--duration", "5", "--episodes", "2", "--seed", "3", "--param", "Bm=0.06", "--out", str(tmp_path)]
    )
    assert rc == 0
    data = Dataset.load(tmp_path / "dataset.npz")
    assert len(data) == 1000 and data.n_episodes == 2
    assert data.metadata["params"]["Bm"] == 0.06 and data.metadata["seed"] == 3
    png = (tmp_path / "collect.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    out = capsys.readouterr().out
    assert "collected 1000 samples" in out and "theta" in out


def test_collect_wide_and_sensor_flags(tmp_path, capsys):
    from servo_pendulum.identify import IP02_ENCODER_QUANTIZATION

    rc = main(["collect", "--wide", "--seed", "4", "--no-plot", "--out", str(tmp_path / "wide")])
    assert rc == 0
    data = Dataset.load(tmp_path / "wide" / "dataset.npz")
    meta = data.metadata
    assert meta["source"] == "servo_pendulum.identify.collect_wide" and meta["seed"] == 4
    assert meta["duration_s"] == 120.0 and meta["episodes"] == 12 and data.w is not None
    out = capsys.readouterr().out
    assert "coverage: max |theta|" in out and "% of samples at +-24 V" in out

    argv = ["collect", "--duration", "2", "--no-plot", "--measurement-noise", "1e-4", "--quantization", "ip02"]
    assert main([*argv, "--out", str(tmp_path / "ip02")]) == 0
    meta = Dataset.load(tmp_path / "ip02" / "dataset.npz").metadata
    assert meta["measurement_noise"] == [1e-4] * 4 and meta["quantization"] == list(IP02_ENCODER_QUANTIZATION)
    assert "sensor: noise std" in capsys.readouterr().out

    argv = ["collect", "--duration", "2", "--no-plot", "--measurement-noise", "1e-4,2e-4,3e-4,4e-4"]
    assert main([*argv, "--quantization", "1e-5,0,1e-3,0", "--out", str(tmp_path / "four")]) == 0
    meta = Dataset.load(tmp_path / "four" / "dataset.npz").metadata
    assert meta["measurement_noise"] == [1e-4, 2e-4, 3e-4, 4e-4] and meta["quantization"] == [1e-5, 0, 1e-3, 0]
    argv = ["collect", "--duration", "2", "--no-plot", "--quantization", "none"]
    assert main([*argv, "--out", str(tmp_path / "none")]) == 0
    assert Dataset.load(tmp_path / "none" / "dataset.npz").metadata["quantization"] == [0.0] * 4

    wide = [
        "collect",
        "--wide",
        "--duration",
        "20",
        "--episodes",
        "4",
        "--measurement-noise",
        "1e-4",
        "--param",
        "M=1.2",
    ]
    assert main([*wide, "--no-plot", "--out", str(tmp_path / "w2")]) == 0
    meta = Dataset.load(tmp_path / "w2" / "dataset.npz").metadata
    assert meta["params"]["M"] == 1.2 and meta["measurement_noise"] == [1e-4] * 4 and meta["episodes"] == 4


def test_collect_sensor_and_wide_flags_reject_bad_values(tmp_path, capsys):
    for bad, message in [
        (["--measurement-noise", "-1"], "non-negative"),
        (["--measurement-noise", "1e-3,2e-3"], "one number or four"),
        (["--measurement-noise", "abc"], "comma-separated numbers"),
        (["--quantization", "1,2"], "four numbers"),
        (["--quantization", "ip03"], "expected ip02, none or four"),
        (["--quantization", "0,0,nan,0"], "finite"),
    ]:
        with pytest.raises(SystemExit) as e:
            main(["collect", "--no-plot", "--out", str(tmp_path), *bad])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert message in err and bad[0] in err, err
    assert main(["collect", "--wide", "--noise-std", "3", "--no-plot", "--out", str(tmp_path)]) == 2
    assert "--noise-std does not apply to --wide" in capsys.readouterr().err
    assert main(["collect", "--wide", "--episodes", "1", "--no-plot", "--out", str(tmp_path)]) == 2
    assert "episodes" in capsys.readouterr().err
    assert not (tmp_path / "dataset.npz").exists()


def test_help_explains_itself(capsys):
    for argv in (["--help"], ["collect", "--help"], ["presets", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
    out = capsys.readouterr().out
    assert "band-limited" in out or "noise" in out
    assert "--noise-std" in out and "[V]" in out
    for flag in ("--wide", "--measurement-noise", "--quantization"):
        assert flag in out
    assert "theta [rad]" in out and "22.75e-6 m" in out and "(default: None)" not in out


def test_bad_arguments_fail_with_a_clear_message(tmp_path, capsys):
    assert main(["collect", "--duration", "1", "--param", "M=-1", "--out", str(tmp_path), "--no-plot"]) == 2
    assert "`M`" in capsys.readouterr().err
    assert main(["collect", "--duration", "1", "--preset", "nope", "--out", str(tmp_path), "--no-plot"]) == 2
    assert "unknown preset" in capsys.readouterr().err
    for argv in (["collect", "--duration", "-3"], ["collect", "--param", "Bm"], ["frobnicate"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2


def test_presets_lists_units(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    assert "N m s/rad" in out and "quanser-ip02" in out
    assert main(["presets", "--json"]) == 0
    import json

    table = json.loads(capsys.readouterr().out)
    assert table["paper"]["params"]["M"] == 1.094


def test_console_script_is_installed():
    exe = shutil.which("servo-pendulum")
    if exe is None:
        pytest.skip("servo-pendulum console script not on PATH (package not installed with pip)")
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, check=True)
    assert "collect" in out.stdout
    np.testing.assert_equal(out.returncode, 0)


def test_installs_no_top_level_envs_or_identify_package(tmp_path):
    """Ours are servo_pendulum.envs / .identify; PyPI's `identify` (pre-commit's) must stay its own."""
    code = (
        "import importlib.util as u, servo_pendulum.envs, servo_pendulum.identify\n"
        "for name in ('envs', 'identify'):\n"
        "    spec = u.find_spec(name)\n"
        "    print(name, None if spec is None else spec.origin)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path)
    ours = Path(__file__).resolve().parents[1]
    for line in out.stdout.splitlines():
        name, origin = line.split(" ", 1)
        assert origin == "None" or not origin.startswith(str(ours)), f"top-level `{name}` is ours: {origin}"
        if name == "envs":
            assert origin == "None", f"a top-level `envs` is importable: {origin}"
    # And the installed distribution (read from outside the checkout) declares only servo_pendulum.
    code = (
        "from importlib.metadata import distribution\n"
        "d = distribution('servo-pendulum')\n"
        "print(repr(d.read_text('top_level.txt')), sorted({f.parts[0] for f in d.files}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path)
    top_level, parts = out.stdout.split(" ", 1)
    assert ast.literal_eval(top_level).split() == ["servo_pendulum"], out.stdout
    assert "'envs'" not in parts and "'identify'" not in parts, out.stdout
