"""servo-pendulum collect --rig and servo-pendulum calibrate, end to end."""

from __future__ import annotations

import json
import subprocess
import sys

from servo_pendulum.identify import Dataset


def run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "servo_pendulum", *args], cwd=cwd, capture_output=True, text=True)


def test_collect_on_a_rig_then_calibrate(tmp_path):
    rig = tmp_path / "rig.json"
    rig.write_text(json.dumps({"delay_samples": 2.0, "cart_coulomb": 0.3}))
    out = run("collect", "--rig", str(rig), "--dt", "0.002", "--preset", "quanser-ip02", "--duration", "20",
              "--no-plot", "--out", "log", cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    data = Dataset.load(tmp_path / "log" / "dataset.npz")
    assert data.truth is not None and data.metadata["rig"]["delay_samples"] == 2.0
    out = run("calibrate", "log/dataset.npz", "--rig", "ip02", "--stride", "1.0", "--max-iter", "15", "--out", "cal",
              cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "cal" / "calibration.json").read_text())
    assert result["format"] == "servo-pendulum-calibration" and result["format_version"] == 1
    # Started from the IP02-like rig's one sample, it finds the log's two.
    assert abs(result["combinations"]["delay_samples"] - 2.0) < 0.1, result["combinations"]
    assert set(result["rig"]) >= {"delay_samples", "cart_coulomb", "estimator_cutoff_hz"}
    assert "overall scale" in (tmp_path / "cal" / "report.md").read_text()
    manifest = json.loads((tmp_path / "cal" / "manifest.json").read_text())
    assert manifest["kind"] == "calibrate" and "calibration.json" in manifest["outputs"]


def test_a_bad_rig_option_is_one_line_and_exit_2(tmp_path):
    for value, needle in (("ip03", "rig"), ("{", "rig")):
        out = run("collect", "--rig", value, "--duration", "1", "--no-plot", "--out", "x", cwd=tmp_path)
        assert out.returncode == 2, out.stderr
        assert needle in out.stderr and "Traceback" not in out.stderr
    (tmp_path / "bad.json").write_text('{"delay": 1}')
    out = run("collect", "--rig", "bad.json", "--duration", "1", "--no-plot", "--out", "x", cwd=tmp_path)
    assert out.returncode == 2 and "delay" in out.stderr and "Traceback" not in out.stderr
    out = run("calibrate", "missing.npz", "--out", "c", cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr


def test_train_on_a_rig_fits_judges_and_writes_a_surrogate_env_model(tmp_path):
    out = run("train", "--rig", "ip02", "--preset", "quanser-ip02", "--duration", "6", "--heldout-duration", "2",
              "--members", "2", "--no-progress", "--out", "tr", cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    table = json.loads((tmp_path / "tr" / "table.json").read_text())
    assert table["format"] == "servo-pendulum-rig-train-table" and table["judged_on"] == "true"
    rows = table["rows"]
    names = list(rows)
    assert names[0].startswith("ceiling") and names[-1].startswith("NARX") and "2 members" in names[-1]
    assert rows[names[0]][0] > 95.0, rows  # the rig's own equations track the rig
    assert all(-1e3 < v <= 100.0 for fits in rows.values() for v in fits), rows
    assert 0 < table["disagreement"]["median"] <= table["disagreement"]["max"]
    assert (tmp_path / "tr" / "validation.png").stat().st_size > 10_000
    # The model is an ensemble the surrogate env steps, reporting its disagreement.
    import gymnasium as gym
    import numpy as np

    import servo_pendulum.envs  # noqa: F401
    from servo_pendulum import control

    env = gym.make("ServoPendulumSurrogate-v0", model=str(tmp_path / "tr" / "model.npz"), preset="quanser-ip02",
                   controller="lsvf", lsvf_gain=list(control.lsvf_gain("quanser-ip02")))  # fmt: skip
    env.reset(seed=0)
    assert "uncertainty" in env.step(np.zeros(1))[4]
    # Again from the log just written (--rig log): the same data, the same rows.
    out = run("train", "--rig", "log", "--data", "tr/log.npz", "--heldout-duration", "2", "--members", "2",
              "--no-progress", "--no-plot", "--out", "again", cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "again" / "table.json").read_text())["rows"] == rows


def test_train_rig_refuses_what_does_not_apply_by_name(tmp_path):
    for args, needle in (
        (["--rig", "ip02", "--structure", "paper"], "--structure does not apply with --rig"),
        (["--rig", "ip02", "--quantization", "ip02"], "--quantization does not apply"),
        (["--rig", "log"], "--rig log needs --data"),
        (["--rig", "ip03"], "rig"),
    ):
        out = run("train", *args, "--duration", "1", "--no-plot", "--out", "x", cwd=tmp_path)
        assert out.returncode == 2, (args, out.stderr)
        assert needle in out.stderr and "Traceback" not in out.stderr, out.stderr
