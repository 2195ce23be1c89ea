"""servo_pendulum.rl and ``servo-pendulum rl train`` / ``rl eval``: tiny runs, seeded evaluation, the LSVF."""

import json
import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the rl and test extras")
pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")

import servo_pendulum.envs  # noqa: E402,F401  (registers the envs)
from servo_pendulum import rl  # noqa: E402
from servo_pendulum.cli import main  # noqa: E402
from servo_pendulum.identify import FallWarning, NarxModel, collect_wide  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"
# Small rollouts so that 512 steps are two PPO updates (2 envs x 128 steps) in about a second.
TINY = ["--steps", "512", "--n-envs", "2", "--hp", "n_steps=128", "--hp", "batch_size=64", "--no-progress"]


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    """A small linear+tansig surrogate (lags 1), trained in about a second, saved as 'train' would."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FallWarning)
        data = collect_wide(60.0, seed=3)
    model = NarxModel.fit_dataset(
        data,
        input_lags=1,
        output_lags=1,
        hidden=5,
        structure="linear+tansig",
        normalization="standard",
        max_epochs=30,
        min_grad=0.0,
        seed=0,
    )
    path = tmp_path_factory.mktemp("surrogate") / "model.npz"
    model.save(path)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory, model_path):
    """``rl train`` on each env: {kind: output folder}."""
    out = {}
    for kind in rl.KINDS:
        folder = tmp_path_factory.mktemp(f"rl-{kind}")
        model = ["--model", str(model_path)] if kind == "surrogate" else []
        assert main(["rl", "train", "--env", kind, *model, *TINY, "--eval-episodes", "4", "--out", str(folder)]) == 0
        out[kind] = folder
    return out


@pytest.mark.parametrize("kind", rl.KINDS)
def test_train_writes_policy_progress_run_json_and_plots(runs, model_path, kind):
    folder = runs[kind]
    for name in ("policy.zip", "obs_normalization.npz", "sb3/progress.csv"):
        assert (folder / name).stat().st_size > 0, name
    progress = rl.read_progress(folder / "progress.csv")
    assert (folder / "progress.csv").read_text().splitlines()[0] == ",".join(rl.PROGRESS_COLUMNS)
    assert list(progress["timesteps"]) == [256.0, 512.0]  # a row per PPO rollout
    assert np.all(np.diff(progress["episodes"]) >= 0) and progress["episodes"][-1] > 0
    assert np.all(np.diff(progress["wall_s"]) > 0)
    finished = np.isfinite(progress["ep_length_mean"])
    assert finished.any() and np.all(progress["ep_length_mean"][finished] >= 1)

    run = json.loads((folder / "run.json").read_text())
    assert run["format"] == "servo-pendulum-rl-run" and run["format_version"] == 1
    assert run["env"] == kind and run["algo"] == "ppo" and run["steps"] == 512 and run["num_timesteps"] == 512
    assert run["model"] == (str(model_path.resolve()) if kind == "surrogate" else None)
    assert run["seed"] == 0 and run["n_envs"] == 2 and run["reward"] == rl.DEFAULT_REWARD
    assert run["hyperparameters"]["n_steps"] == 128 and run["hyperparameters"]["n_epochs"] == 10
    assert run["wall_s"] > 0 and run["normalize_obs"] is True
    assert (folder / "returns.png").read_bytes()[:8] == PNG
    from servo_pendulum.workflow_config import RlTrainConfig, config_from_manifest, read_manifest

    manifest = read_manifest(folder)
    assert manifest["kind"] == "rl-train" and "policy.zip" in manifest["outputs"]
    config = config_from_manifest(manifest)
    assert isinstance(config, RlTrainConfig) and config.env == kind and config.steps == 512
    assert all(json.loads(p.read_text())["format"] == "servo-pendulum-rl-eval" for p in folder.glob("eval-*.json"))
    # Evaluated after training on its env, and a surrogate policy also on the plant.
    evaluated = {p.stem for p in folder.glob("eval-*.json")}
    assert evaluated == ({"eval-surrogate", "eval-true"} if kind == "surrogate" else {"eval-true"})
    for stem in evaluated:
        assert len(json.loads((folder / f"{stem}.json").read_text())["lengths"]) == 4
        assert (folder / f"{stem}.png").read_bytes()[:8] == PNG


def test_eval_runs_20_seeded_episodes_and_repeats_exactly(runs, tmp_path, capsys):
    argv = ["rl", "eval", "--policy", str(runs["true"]), "--env", "true", "--seed", "7", "--no-plot"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "| PPO (true env) | true | 20 |" in out and "held 10 s" in out
    a = json.loads((tmp_path / "a" / "eval-true.json").read_text())
    b = json.loads((tmp_path / "b" / "eval-true.json").read_text())
    assert a == b and a["episodes"] == 20 and a["seed"] == 7 and len(a["returns"]) == 20
    assert np.mean(a["lengths"]) == pytest.approx(a["length_mean"])
    # The library gives the same episodes; another seed gives other ones.
    again = rl.evaluate(runs["true"] / "policy.zip", "true", 20, seed=7)
    assert again.lengths.tolist() == a["lengths"] and again.returns.tolist() == pytest.approx(a["returns"])
    assert rl.evaluate(runs["true"], "true", 20, seed=8).returns.tolist() != a["returns"]


def test_eval_episode_i_is_a_single_env_reset_with_seed_plus_i(runs, model_path):
    policy = rl.load_policy(runs["surrogate"])
    evaluation = rl.evaluate(policy, "surrogate", 3, seed=11, model=model_path)
    assert evaluation.reward == rl.DEFAULT_REWARD and evaluation.max_steps == 1000
    from servo_pendulum.policy import ObservationStats

    # SB3's own VecNormalize, holding the saved statistics, normalises the observations here.
    stats = ObservationStats.load(policy.obs_stats_file).to_vecnormalize(
        rl.make_sb3_env("surrogate", 1, model=model_path)
    )
    for i in (0, 2):
        env = gym.wrappers.RescaleAction(
            gym.make("ServoPendulumSurrogate-v0", model=str(model_path), reward=rl.DEFAULT_REWARD),
            np.float32(-1),
            np.float32(1),
        )
        obs, _ = env.reset(seed=11 + i)
        total, steps, done, x_max, volts = 0.0, 0, False, abs(float(obs[0])), []
        while not done:
            action = policy.act(stats.normalize_obs(obs[None]))[0]
            obs, r, terminated, truncated, info = env.step(np.clip(action, -1, 1))
            total, steps, done = total + r, steps + 1, terminated or truncated
            x_max, volts = max(x_max, abs(float(obs[0]))), volts + [info["voltage"]]
        assert steps == evaluation.lengths[i]
        assert total == pytest.approx(evaluation.returns[i], rel=1e-5)
        assert x_max == pytest.approx(evaluation.max_abs_x[i], rel=1e-6)
        assert np.sqrt(np.mean(np.square(volts))) == pytest.approx(evaluation.rms_voltage[i], rel=1e-6)
        assert evaluation.out_of_domain[i] == ("out_of_domain" in info)


def test_lsvf_reference_keeps_about_96_percent_of_starts_up():
    """MODEL.md: the pole-placement LSVF holds 96.4 % of starts from the +-0.05 box for 10 s at +-24 V."""
    n, p = 200, 0.964
    evaluation = rl.evaluate("lsvf", "true", n, seed=0, reward="quadratic")
    assert evaluation.label.startswith("LSVF") and evaluation.reward == "quadratic"
    sd = math.sqrt(p * (1 - p) / n)  # binomial standard deviation of the fraction
    assert abs(evaluation.full_fraction - p) < 4 * sd, evaluation.full_fraction
    assert evaluation.full_fraction < 1.0  # some starts fall, as MODEL.md's figure says
    fallen = evaluation.lengths < 1000
    held = evaluation.returns[~fallen]  # quadratic reward: just below 1 per step held near upright
    assert np.all((900 < held) & (held < 1000))
    # A few volts RMS (MODEL.md: peaks of 25 V under 5 V noise), the cart within centimetres.
    assert np.all((0 < evaluation.rms_voltage) & (evaluation.rms_voltage <= 24.0))
    assert 1.0 < evaluation.rms_voltage[~fallen].mean() < 10.0
    assert np.all(evaluation.max_abs_x[~fallen] < 0.2) and np.all(evaluation.max_abs_x >= 0)
    # The LSVF through the policy path equals V = -K obs in volts on a single env.
    K = servo_pendulum.envs.lsvf_gain("paper")
    env = gym.make("ServoPendulum-v0")
    i = int(np.flatnonzero(fallen)[0])
    obs, _ = env.reset(seed=i)
    for steps in range(1, 1001):  # noqa: B007 (steps is the length read after the loop)
        obs, r, terminated, truncated, _ = env.step(np.array([-K @ obs], np.float32))
        if terminated or truncated:
            break
    assert steps == evaluation.lengths[i]


def test_lsvf_on_the_surrogate_reports_out_of_domain_cuts(model_path, capsys, tmp_path):
    argv = ["rl", "eval", "--policy", "lsvf", "--env", "surrogate", "--model", str(model_path), "--episodes", "20"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "eval-surrogate.json").read_text())
    assert report["episodes"] == 20 and 0 <= report["out_of_domain"] <= 20
    assert len(report["out_of_domain_episodes"]) == report["out_of_domain"]
    assert (tmp_path / "eval-surrogate.png").read_bytes()[:8] == PNG
    assert "LSVF (pole placement) | surrogate | 20" in capsys.readouterr().out


def test_make_sb3_env_seeds_sub_env_i_with_seed_plus_i(model_path):
    for kind, model, single in [
        ("true", None, "ServoPendulum-v0"),
        ("surrogate", model_path, "ServoPendulumSurrogate-v0"),
    ]:
        venv = rl.make_sb3_env(kind, 3, model=model, seed=4)
        assert venv.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        obs = venv.reset()
        kwargs = {"model": str(model)} if model else {}
        for i in range(3):
            np.testing.assert_array_equal(obs[i], gym.make(single, **kwargs).reset(seed=4 + i)[0])
        obs, rewards, dones, infos = venv.step(np.full((3, 1), 0.5, np.float32))
        assert obs.shape == (3, 4) and rewards.shape == (3,) and not dones.any()
        venv.close()


def test_sac_trains_and_evaluates_through_the_library(tmp_path):
    run = rl.train(
        "true",
        algo="sac",
        steps=120,
        out=tmp_path,
        hyperparams={"learning_starts": 40, "batch_size": 32},
        progress=False,
        plot=False,
        log_every=40,
    )
    assert run.run["algo"] == "sac" and run.run["n_envs"] == 1 and run.algorithm.num_timesteps == 120
    assert rl.read_progress(run.progress_path)["timesteps"].tolist() == [40.0, 80.0, 120.0]
    assert not (tmp_path / "returns.png").exists()
    assert rl.evaluate(tmp_path, "true", 2).episodes == 2
    (tmp_path / "run.json").unlink()  # without run.json the zip itself names the algorithm
    assert rl.load_policy(tmp_path / "policy.zip").name.startswith("SAC")
    with pytest.raises(ValueError, match="unknown PPO hyperparameter.*n_stepz"):
        rl.train("true", steps=10, out=tmp_path, hyperparams={"n_stepz": 8})
    with pytest.raises(ValueError, match="unknown algorithm"):
        rl.train("true", algo="dqn", steps=10, out=tmp_path)
    with pytest.raises(ValueError, match="needs a model"):
        rl.make_sb3_env("surrogate", 2)
    with pytest.raises(ValueError, match="unknown env"):
        rl.make_sb3_env("plant", 2)


def test_reward_scale_reaches_the_learner_only(tmp_path):
    """The learner's rewards are scaled; the episode statistics (progress.csv, SB3's ep_rew_mean) stay the env's."""
    hp = {"n_steps": 64, "batch_size": 64, "n_epochs": 1}
    kw = dict(steps=256, n_envs=2, hyperparams=hp, progress=False, plot=False, max_episode_steps=50)
    run = rl.train("true", out=tmp_path / "scaled", reward_scale=0.25, **kw)
    assert run.run["reward_scale"] == 0.25
    # "alive" is 1 per step: the buffer holds the scaled rewards (plus SB3's bootstrap gamma V(s')
    # at the truncations, every 50th step), the statistics the raw ones.
    rewards = run.algorithm.rollout_buffer.rewards
    assert rewards.min() == 0.25 and np.mean(rewards == 0.25) >= 0.95
    progress = rl.read_progress(run.progress_path)
    finished = np.isfinite(progress["ep_return_mean"])
    assert finished.any()
    np.testing.assert_allclose(progress["ep_return_mean"][finished], progress["ep_length_mean"][finished])
    assert rl.train("true", out=tmp_path / "raw", **kw).run["reward_scale"] == 1.0
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="reward_scale"):
            rl.train("true", out=tmp_path / "bad", reward_scale=bad, **kw)


def test_cli_errors_exit_2_with_clear_messages(tmp_path, model_path, capsys, monkeypatch):
    out = ["--out", str(tmp_path / "run")]
    assert main(["rl", "train", "--env", "surrogate", *TINY, *out]) == 2
    assert "rl train: error: --env surrogate needs --model" in capsys.readouterr().err
    assert main(["rl", "train", "--env", "surrogate", "--model", str(tmp_path / "nope.npz"), *TINY, *out]) == 2
    assert "no surrogate model at" in capsys.readouterr().err
    assert main(["rl", "train", "--env", "true", "--model", str(model_path), *TINY, *out]) == 2
    assert "--model applies to --env surrogate only" in capsys.readouterr().err
    assert main(["rl", "train", "--env", "true", *TINY, "--hp", "n_stepz=3", *out]) == 2
    assert "unknown PPO hyperparameter" in capsys.readouterr().err
    assert main(["rl", "eval", "--policy", str(tmp_path / "missing"), "--env", "true"]) == 2
    assert "rl eval: error: no policy at" in capsys.readouterr().err
    assert main(["rl", "eval", "--policy", "lsvf", "--env", "surrogate"]) == 2
    assert "--env surrogate needs --model" in capsys.readouterr().err
    for argv, message in [
        (["rl", "train", "--env", "true", "--algo", "dqn"], "invalid choice: 'dqn'"),
        (["rl", "train", "--env", "sim"], "invalid choice: 'sim'"),
        (["rl", "train", "--env", "true", "--steps", "0"], "must be positive"),
        (["rl", "train", "--env", "true", "--hp", "lr"], "expected NAME=VALUE"),
        (["rl", "eval", "--env", "true"], "--policy"),
        (["rl"], "ACTION"),
    ]:
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # as if the rl extra were not installed
    assert main(["rl", "eval", "--policy", "lsvf", "--env", "true"]) == 2
    err = capsys.readouterr().err
    assert "need stable-baselines3" in err and 'pip install "servo-pendulum[rl]"' in err


def test_help_explains_itself(capsys):
    for argv in (["rl", "--help"], ["rl", "train", "--help"], ["rl", "eval", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
    out = capsys.readouterr().out
    for text in (
        "--env",
        "--model",
        "--algo",
        "--steps",
        "--policy",
        "--episodes",
        "lsvf",
        "progress.csv",
        "run.json",
        "returns.png",
        "seed + i",
        "out of domain",
        "24 V",
    ):
        assert text in out, text
    assert "(default: None)" not in out
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "rl" in capsys.readouterr().out


def test_importing_the_module_does_not_import_sb3_or_torch():
    code = "import sys, servo_pendulum, servo_pendulum.rl, servo_pendulum.cli; print('torch' in sys.modules, 'stable_baselines3' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_compare_acts_as_rl_eval_does_with_the_saved_observation_statistics(runs):
    """A policy from 'rl train' in 'compare' sees observations normalised as in training."""
    from servo_pendulum.identify.compare import make_policy
    from servo_pendulum.policy import ObservationStats

    policy = rl.load_policy(runs["true"])
    stats = ObservationStats.load(policy.obs_stats_file).to_vecnormalize(rl.make_sb3_env("true", 1))
    as_compared = make_policy(str(runs["true"] / "policy.zip"), max_voltage=24.0)
    assert "obs_normalization.npz" in as_compared.description
    for obs in np.random.default_rng(0).uniform(-0.05, 0.05, (5, 4)).astype(np.float32):
        volts = 24.0 * float(policy.act(stats.normalize_obs(obs[None]))[0, 0])
        assert as_compared.action(obs, 0.0) == pytest.approx(volts, rel=1e-6, abs=1e-9)


def test_evaluate_counts_held_episodes_against_the_truncation_it_ran_with():
    # The LSVF holds every start; with episodes cut at 60 steps each is held for all of them.
    short = rl.evaluate("lsvf", "true", 4, seed=0, max_episode_steps=60)
    assert short.max_steps == 60 and short.lengths.tolist() == [60] * 4
    assert short.full_fraction == 1.0
    default = rl.evaluate("lsvf", "true", 2, seed=0)
    assert default.max_steps == gym.spec("ServoPendulum-v0").max_episode_steps
