"""``servo-pendulum compare`` and ``demo``: surrogate env against true env, side by side."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401  (registers ServoPendulum-v0)
from servo_pendulum import cli, workflow
from servo_pendulum.cli import main
from servo_pendulum.identify import NarxModel, collect_wide
from servo_pendulum.identify import compare as cmp
from servo_pendulum.identify.compare import compare, make_policy, parting_step


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    """A quick surrogate (ARX, lags 1) on wide-range data, saved: its provenance names the preset."""
    data = collect_wide(60.0, seed=0)
    model = NarxModel.fit_dataset(
        data, input_lags=1, output_lags=1, hidden=0, structure="linear+tansig", division="none", max_epochs=0
    )
    path = tmp_path_factory.mktemp("model") / "model.npz"
    model.save(path)
    return path


def plant(**kwargs):
    return lambda: gym.make("ServoPendulum-v0", **kwargs)


@pytest.mark.parametrize("policy", ["lsvf", "zero", "random"])
def test_true_env_against_itself_is_exact_and_never_parts(model_path, policy):
    c = compare(model_path, policy=policy, episodes=3, steps=300, seed=5, true_env=plant(), surrogate_env=plant())
    assert np.all(c.rmse == 0.0) and np.all(c.fit_percent == 100.0)
    assert c.parting_steps == [None] * 3 and c.parting_summary()["parted"] == 0
    for e in c.episodes:
        assert e.seed == 5 + e.index and e.return_difference == 0 and e.length_difference == 0
        np.testing.assert_array_equal(e.true.states, e.surrogate.states)
        np.testing.assert_array_equal(e.true.voltage, e.surrogate.voltage)
        # The start is the true env's seeded reset.
        start = gym.make("ServoPendulum-v0").unwrapped
        start.reset(seed=e.seed)
        np.testing.assert_array_equal(e.true.states[0], start.state)
    assert c.compared_steps == sum(min(e.true.length, e.surrogate.length) for e in c.episodes)
    again = compare(model_path, policy=policy, episodes=3, steps=300, seed=5, true_env=plant(), surrogate_env=plant())
    for a, b in zip(c.episodes, again.episodes):
        np.testing.assert_array_equal(a.true.states, b.true.states)


def test_excitation_is_seeded_gaussian_per_sample(model_path):
    c = compare(
        model_path, policy="zero", episodes=2, steps=100, noise_std=2.0, seed=3, true_env=plant(), surrogate_env=plant()
    )
    for e in c.episodes:
        w = np.random.default_rng([3, e.index]).normal(0.0, 2.0, 100)
        np.testing.assert_array_equal(e.true.voltage, w[: e.true.length].astype(np.float32))
    assert c.settings["noise_std_V"] == 2.0 and c.settings["policy"] == "zero"


def test_a_perturbed_plant_differs_and_parts(model_path):
    c = compare(
        model_path, policy="zero", episodes=4, steps=300, true_env=plant(), surrogate_env=plant(Bm=0.08)
    )  # 0.05 on the paper rig
    assert np.all(c.rmse > 0) and np.all(c.fit_percent < 100) and np.all(np.isfinite(c.fit_percent))
    parted = [e for e in c.episodes if e.parting_step is not None]
    assert parted, c.parting_steps
    for e in parted:
        err = np.abs(e.errors()[:, 2])
        k = e.parting_step
        if k <= e.overlap:  # theta apart at step k and not before
            assert err[k - 1] > 0.01 and np.all(err[: k - 1] <= 0.01)
        else:  # together to the end of the shorter episode
            assert np.all(err <= 0.01) and k == e.overlap + 1
    summary = c.parting_summary()
    assert summary["parted"] == len(parted) and summary["min_step"] == min(e.parting_step for e in parted)


@pytest.mark.parametrize("short", ["surrogate", "true"])
def test_lengths_and_returns_when_one_env_ends_first(model_path, short):
    # The same plant with a tighter angle limit on one side: identical until that one terminates.
    envs = {"true": plant(), "surrogate": plant()}
    envs[short] = plant(theta_limit=0.08)
    c = compare(
        model_path, policy="zero", episodes=4, steps=400, true_env=envs["true"], surrogate_env=envs["surrogate"]
    )
    assert np.all(c.rmse == 0.0)
    earlier = 0
    for e in c.episodes:
        t, s = e.true, e.surrogate
        assert e.length_difference == s.length - t.length and e.return_difference == s.ret - t.ret
        assert e.return_difference == e.length_difference  # alive reward: +1 a step
        assert e.overlap == min(t.length, s.length)
        if t.length != s.length:
            earlier += 1
            assert (s.length < t.length) == (short == "surrogate")
            assert e.parting_step == min(t.length, s.length) + 1  # the first step only one has
            assert getattr(e, short).end == "terminated"
    assert earlier > 0
    r = c.returns()
    assert r["return_difference_mean"] == pytest.approx(np.mean([e.return_difference for e in c.episodes]))
    assert r["length_difference_mean"] == r["surrogate_length_mean"] - r["true_length_mean"]


def test_the_surrogate_env_tracks_the_plant_and_reports_out_of_domain(model_path):
    c = compare(model_path, policy="lsvf", episodes=3, steps=300)  # the real ServoPendulumSurrogate-v0
    assert np.all(c.fit_percent > 90), c.fit_percent
    assert c.settings["surrogate_id"] == cmp.SURROGATE_ID and c.settings["true_id"] == "ServoPendulum-v0"
    # No margin around the training range: falls leave the domain just past the termination angle.
    narrow = lambda: gym.make(cmp.SURROGATE_ID, model=model_path, domain_margin=0.0)  # noqa: E731
    c = compare(model_path, policy="random", episodes=4, steps=300, surrogate_env=narrow)
    ood = c.out_of_domain()
    assert ood and all("outside the model's domain" in o["message"] for o in ood)
    for o in ood:
        e = c.episodes[o["episode"]]
        s = e.surrogate
        assert s.end == "out_of_domain" and o["step"] == s.length + 1  # the refused step
        assert len(s.states) == s.length + 1 and len(s.voltage) == s.length and s.step_calls == s.length + 1
        if e.true.length > s.length:
            assert e.parting_step is not None and e.parting_step <= s.length + 1
    assert f"{len(ood)} of 4 surrogate episodes left" in c.markdown()
    assert c.speed()["surrogate_steps"] == sum(e.surrogate.step_calls for e in c.episodes)


def test_parting_step_rules():
    def roll(theta):
        states = np.zeros((len(theta), 4))
        states[:, 2] = theta
        return cmp.Rollout(states, np.zeros(len(theta) - 1), len(theta) - 1, 0.0, "truncated")

    same = roll([0.0, 0.001, 0.002])
    assert parting_step(same, roll([0.0, 0.001, 0.002]), 0.01) is None
    assert parting_step(same, roll([0.0, 0.001, 0.05]), 0.01) == 2
    assert parting_step(same, roll([0.0, 0.001]), 0.01) == 2  # only the true env has step 2
    assert parting_step(same, roll([0.0, np.nan, 0.0]), 0.01) == 1  # NaN is apart


def test_open_loop_replays_the_true_voltages(model_path):
    c = compare(model_path, policy="lsvf", episodes=2, open_loop=True, true_env=plant(), surrogate_env=plant())
    assert c.settings["steps"] == cmp.OPEN_LOOP_STEPS and c.settings["open_loop"]
    assert np.all(c.rmse == 0.0) and c.parting_steps == [None, None]
    c = compare(
        model_path, policy="lsvf", episodes=2, steps=200, open_loop=True, true_env=plant(), surrogate_env=plant(Bm=0.08)
    )
    for e in c.episodes:
        n = e.surrogate.length
        np.testing.assert_array_equal(e.surrogate.voltage, e.true.voltage[:n])
    assert np.all(c.rmse > 0)
    # A surrogate that outlives the true episode runs out of voltages to replay.
    c = compare(
        model_path,
        policy="zero",
        episodes=2,
        steps=300,
        open_loop=True,
        true_env=plant(theta_limit=0.08),
        surrogate_env=plant(),
    )
    for e in c.episodes:
        assert e.true.end == "terminated" and e.surrogate.end == "replay_ended"
        assert e.surrogate.length == e.true.length and e.parting_step is None


def test_report_files_and_json_schema(model_path, tmp_path):
    pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")
    c = compare(model_path, policy="zero", episodes=3, steps=200, true_env=plant(), surrogate_env=plant(Bm=0.08))
    paths = c.write(tmp_path)
    assert [p.name for p in paths] == ["report.md", "report.json", "trajectories.png", "error_growth.png"]
    for png in paths[2:]:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000

    def no_constants(name):
        raise AssertionError(f"{name} in report.json: not standard JSON")

    report = json.loads((tmp_path / "report.json").read_text(), parse_constant=no_constants)
    assert report["format"] == "servo-pendulum-compare" and report["format_version"] == cmp.REPORT_VERSION
    assert [(s["name"], s["unit"]) for s in report["states"]] == list(zip(cmp.STATE_NAMES, cmp.STATE_UNITS))
    assert [s["rmse"] for s in report["states"]] == pytest.approx(c.rmse.tolist())
    assert {"tolerance_rad", "parted", "episodes", "median_step", "min_step"} == set(report["parting"])
    settings = report["settings"]
    assert settings["preset"] == "paper" and settings["steps"] == 200 and settings["tolerance_rad"] == 0.01
    assert settings["dt_s"] == 0.01 and settings["max_voltage_V"] == 24.0 and settings["model"] == str(model_path)
    assert set(report["speed"]) == {
        f"{side}_{k}" for side in ("true", "surrogate") for k in ("steps", "step_seconds", "steps_per_s")
    }
    assert report["speed"]["true_steps"] == sum(e.true.length for e in c.episodes)
    assert len(report["episodes"]) == 3
    ep = report["episodes"][0]
    assert set(ep) >= {
        "index",
        "seed",
        "initial_state",
        "true",
        "surrogate",
        "return_difference",
        "length_difference",
        "parting_step",
        "compared_steps",
        "rmse",
    }
    assert ep["surrogate"]["length"] - ep["true"]["length"] == ep["length_difference"]
    md = (tmp_path / "report.md").read_text()
    for text in (
        "# Surrogate against plant",
        "| x [m] |",
        "## Parting horizon",
        "## Out-of-domain endings",
        "](trajectories.png)",
        "](error_growth.png)",
        "steps/s",
    ):
        assert text in md, text
    assert "theta [rad]" in c.text() and "parts at step" in c.text()


def test_policies_by_name_and_bad_ones():
    k = np.array([-103.0, -249.0, -407.0, -74.0])
    obs = np.array([0.01, 0.0, 0.02, 0.0], np.float32)
    lsvf = make_policy("lsvf", gain=k)
    assert lsvf.action(obs, 1.5) == pytest.approx(1.5 - k @ obs)
    assert make_policy("zero").action(obs, 1.5) == 1.5
    assert make_policy("random", max_voltage=24.0).uniform
    with pytest.raises(ValueError, match="unknown policy 'nope'.*lsvf, zero, random"):
        make_policy("nope")


@pytest.mark.filterwarnings("ignore:.*precision lowered by casting")  # RescaleAction's float64 bounds
def test_a_saved_sb3_policy_acts_in_volts(tmp_path, model_path):
    sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the test extra")
    from gymnasium.wrappers import RescaleAction

    env = RescaleAction(gym.make("ServoPendulum-v0"), -1.0, 1.0)
    agent = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu")
    agent.save(tmp_path / "ppo")
    policy = make_policy(str(tmp_path / "ppo.zip"), max_voltage=24.0)
    assert "PPO" in policy.description and "scaled to +-24 V" in policy.description
    obs = np.array([0.01, 0.02, 0.03, 0.1], np.float32)
    a, _ = agent.predict(obs, deterministic=True)
    assert policy.action(obs, 0.0) == pytest.approx(24.0 * float(a[0]))
    c = compare(model_path, policy=str(tmp_path / "ppo"), episodes=1, steps=50, true_env=plant(), surrogate_env=plant())
    assert np.all(c.rmse == 0.0) and c.settings["policy"] == str(tmp_path / "ppo")
    (tmp_path / "junk.zip").write_text("not a model")
    with pytest.raises(ValueError, match="not a stable-baselines3 model"):
        make_policy(str(tmp_path / "junk.zip"))


def test_cli_compare_writes_the_report(model_path, tmp_path, capsys):
    pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")
    out = tmp_path / "cmp"
    rc = main(
        [
            "compare",
            "--model",
            str(model_path),
            "--episodes",
            "2",
            "--steps",
            "150",
            "--seed",
            "7",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    assert report["settings"]["seed"] == 7 and report["settings"]["episodes"] == 2
    assert report["settings"]["surrogate_id"] == cmp.SURROGATE_ID
    assert all(ep["true"]["length"] <= 150 for ep in report["episodes"])
    assert all(fit is not None and fit > 90 for fit in (s["fit_percent"] for s in report["states"]))
    assert (out / "trajectories.png").exists() and (out / "error_growth.png").exists()
    from servo_pendulum.workflow_config import CompareConfig, config_from_manifest

    assert config_from_manifest(out) == CompareConfig(
        model=model_path, episodes=2, steps=150, seed=7, progress=False, out=out
    )
    text = capsys.readouterr().out
    assert "fit %" in text and "wrote" in text
    assert (
        main(
            [
                "compare",
                "--model",
                str(model_path),
                "--episodes",
                "1",
                "--open-loop",
                "--no-plot",
                "--no-progress",
                "--out",
                str(tmp_path / "open"),
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "open" / "report.json").read_text())["settings"]["steps"] == cmp.OPEN_LOOP_STEPS
    assert not (tmp_path / "open" / "trajectories.png").exists()


def test_cli_compare_rejects_bad_arguments(model_path, tmp_path, capsys):
    base = ["compare", "--no-plot", "--no-progress", "--out", str(tmp_path / "x")]
    assert main([*base, "--model", str(model_path), "--policy", "nope"]) == 2
    err = capsys.readouterr().err
    assert "servo-pendulum compare: error: unknown policy 'nope'" in err and "stable-baselines3" in err
    assert main([*base, "--model", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz does not exist" in capsys.readouterr().err
    (tmp_path / "corrupt.npz").write_bytes(b"PK\x03\x04 not really")
    assert main([*base, "--model", str(tmp_path / "corrupt.npz")]) == 2
    assert "corrupt.npz: not a" in capsys.readouterr().err
    for bad, message in [
        (["--episodes", "-2"], "must be positive"),
        (["--episodes", "x"], "expected a int"),
        (["--noise-std", "-1"], "non-negative"),
        (["--tolerance", "0"], "must be positive"),
        (["--seed", "-1"], "non-negative"),
        ([], "--model"),
    ]:
        model = [] if not bad else ["--model", str(model_path)]
        with pytest.raises(SystemExit) as e:
            main([*base, *model, *bad])
        assert e.value.code == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_help_of_compare_and_demo(capsys):
    for argv in (["compare", "--help"], ["demo", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--open-loop" in out and "unstable" in out and "[rad]" in out and "[V]" in out
    assert "DIR/train/" in out and "DIR/report.md" in out and "(default: None)" not in out


def test_demo_trains_with_train_defaults_then_compares(model_path, tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")
    seen = {}

    def quick_train(config):  # stands in for the 20-40 s of training; the config is the test
        seen["args"] = config
        config.out.mkdir(parents=True)
        (config.out / "model.npz").write_bytes(Path(model_path).read_bytes())
        return workflow.TrainRun("arx", 24, "| model |\n|---|\n| arx |\n", 0.1, config.out)

    monkeypatch.setattr(workflow, "train_surrogate", quick_train)
    out = tmp_path / "demo"
    assert main(["demo", "--seed", "3", "--episodes", "2", "--steps", "120", "--no-progress", "--out", str(out)]) == 0
    defaults = cli.train_config(cli._parser().parse_args(["train"])).to_dict()
    got = seen["args"].to_dict()
    got["out"], got["progress"] = Path(got["out"]), not got["progress"]
    defaults["progress"] = not defaults["progress"]
    assert got["out"] == out / "train" and got["seed"] == 3 and got["preset"] == "paper"
    assert {k: v for k, v in got.items() if k not in ("out", "seed", "progress")} == {
        k: v for k, v in defaults.items() if k not in ("out", "seed", "progress")
    }
    report = (out / "report.md").read_text()
    for link in (
        "(train/model.npz)",
        "(train/table.md)",
        "(train/regression.png)",
        "(compare/report.md)",
        "(compare/trajectories.png)",
        "(compare/error_growth.png)",
    ):
        assert link in report, link
    assert "Wall time" in report and "**arx**" in report and "| theta [rad] |" in report
    compared = json.loads((out / "compare" / "report.json").read_text())
    assert compared["settings"]["seed"] == 3 and len(compared["episodes"]) == 2
    assert compared["settings"]["model"] == str(out / "train" / "model.npz")
    top = json.loads((out / "report.json").read_text())
    assert set(top["wall_seconds"]) == {"total", "train", "compare"} and top["train"]["chosen"] == "arx"
    assert "demo wall time" in capsys.readouterr().out
    # A bad policy fails before any training.
    seen.clear()
    assert main(["demo", "--policy", "nope", "--out", str(tmp_path / "bad")]) == 2
    assert "unknown policy" in capsys.readouterr().err and not seen
