"""The workflow layer: configs and their manifest, the one Policy, the dependency direction, --version."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_pendulum import __version__, cli, workflow
from servo_pendulum.policy import FunctionPolicy, LinearStateFeedback, Policy, as_policy
from servo_pendulum.workflow_config import (
    CONFIGS,
    MANIFEST_FORMAT,
    CollectConfig,
    CompareConfig,
    DemoConfig,
    IdentifyConfig,
    RlEvalConfig,
    RlTrainConfig,
    SweepConfig,
    TrainConfig,
    config_from_manifest,
    read_manifest,
    write_manifest,
)


def _modules_after(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys; print(' '.join(sys.modules))"],
        capture_output=True,
        text=True,
        check=True,
    )
    return set(out.stdout.split())


def test_identification_imports_no_gymnasium():
    loaded = _modules_after(
        "import servo_pendulum.identify, servo_pendulum.identify.compare, servo_pendulum.plant, "
        "servo_pendulum.control, servo_pendulum.policy, servo_pendulum.workflow"
    )
    assert "gymnasium" not in loaded and "servo_pendulum.envs" not in loaded
    assert "stable_baselines3" not in loaded and "torch" not in loaded


def test_help_and_version_import_neither_rl_nor_gymnasium(capsys):
    code = (
        "from servo_pendulum.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "try:\n    main(['rl', 'train', '--help'])\nexcept SystemExit:\n    pass\n"
        "try:\n    main(['identify', '--help'])\nexcept SystemExit:\n    pass"
    )
    loaded = _modules_after(code)
    assert "gymnasium" not in loaded and "servo_pendulum.rl" not in loaded and "servo_pendulum.envs" not in loaded
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"servo-pendulum {__version__}"


def test_the_old_design_module_still_re_exports_everything():
    from servo_pendulum import control, plant
    from servo_pendulum.envs import design

    assert design.lsvf_gain is control.lsvf_gain and design.PRESETS is plant.PRESETS
    assert design.resolve_params is plant.resolve_params and design.check_controller is control.check_controller


def _parse(*argv):
    return cli._parser().parse_args(list(argv))


def test_the_command_line_defaults_are_the_configs_defaults():
    assert cli.train_config(_parse("train")) == TrainConfig()
    assert cli.sweep_config(_parse("sweep")) == SweepConfig()
    assert cli.collect_config(_parse("collect")) == CollectConfig()
    assert cli.compare_config(_parse("compare", "--model", "m.npz")) == CompareConfig(model=Path("m.npz"))
    assert cli.demo_config(_parse("demo")) == DemoConfig()
    assert cli.rl_train_config(_parse("rl", "train", "--env", "true")) == RlTrainConfig()
    assert cli.rl_eval_config(_parse("rl", "eval", "--policy", "lsvf", "--env", "true")) == RlEvalConfig()
    assert cli.identify_config(_parse("identify", "--data", "d.csv")) == IdentifyConfig(data=Path("d.csv"))
    demo = DemoConfig(preset="quanser-ip02", seed=4, out=Path("d"))
    assert demo.train_config() == TrainConfig(preset="quanser-ip02", seed=4, out=Path("d/train"))
    assert workflow.train_argv(demo.train_config()) == [
        "train",
        "--preset",
        "quanser-ip02",
        "--seed",
        "4",
        "--out",
        str(Path("d/train")),
    ]


@pytest.mark.parametrize(
    "config",
    [
        CollectConfig(
            wide=True,
            measurement_noise=(0.001, 0.0, 0.002, 0.0),
            quantization=(1e-5, 0.0, 1e-3, 0.0),
            params=(("Bm", 0.06),),
            out=Path("c"),
        ),
        TrainConfig(structure="arx", data=Path("d.npz"), measurement_noise=0.01, out=Path("t")),
        SweepConfig(hidden=(5, 7), heldout=Path("h.npz")),
        CompareConfig(model=Path("m.npz"), steps=50, open_loop=True),
        DemoConfig(preset="quanser-ip02", episodes=3),
        RlTrainConfig(env="surrogate", model=Path("m.npz"), hyperparams=(("learning_rate", 1e-4),)),
        RlEvalConfig(policy="runs/rl/a", env="surrogate", reward="quadratic", out=Path("e")),
        IdentifyConfig(
            data=Path("d.csv"),
            test=Path("t.npz"),
            input=("uEst",),
            output=("yEst", "2"),
            dt=4.0,
            configs=((3, 3, 3), (5, 5, 5)),
            curriculum=((10, 20), (None, 300)),
            arx_lags=(6, 6),
            quick=True,
        ),
    ],
)
def test_configs_round_trip_through_the_manifest(tmp_path, config):
    path = write_manifest(tmp_path, config, [tmp_path / "a.npz", tmp_path / "sub" / "b.png"], {"wall_seconds": 1.5})
    data = read_manifest(tmp_path)
    assert data["format"] == MANIFEST_FORMAT and data["format_version"] == 1 and data["kind"] == config.KIND
    assert data["package_version"] == __version__ and data["outputs"] == ["a.npz", "sub/b.png"]
    assert config_from_manifest(path) == config and CONFIGS[config.KIND] is type(config)


def test_a_foreign_or_newer_manifest_is_refused(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other", "format_version": 1}))
    with pytest.raises(ValueError, match="not a servo-pendulum run manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": MANIFEST_FORMAT, "format_version": 99}))
    with pytest.raises(ValueError, match="newer"):
        read_manifest(tmp_path)
    with pytest.raises(ValueError, match="unknown setting"):
        TrainConfig.from_dict({"hiden": 3})


def test_collect_writes_its_manifest(tmp_path, capsys):
    out = tmp_path / "c"
    assert cli.main(["collect", "--duration", "2", "--no-plot", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    manifest = read_manifest(out)
    assert manifest["outputs"] == ["dataset.npz"]
    assert config_from_manifest(manifest) == CollectConfig(duration=2.0, plot=False, out=out)


def test_train_writes_versioned_table_and_manifest(tmp_path):
    config = TrainConfig(
        structure="arx",
        duration=10.0,
        validation_duration=5.0,
        heldout_duration=5.0,
        progress=False,
        plot=False,
        out=tmp_path / "t",
    )
    run = workflow.train_surrogate(config)
    assert run.chosen == "arx" and run.model_path.is_file()
    table = json.loads((tmp_path / "t" / "table.json").read_text())
    assert table["format"] == workflow.TABLE_FORMAT and table["format_version"] == 1 and table["chosen"] == "arx"
    manifest = read_manifest(tmp_path / "t")
    assert (
        manifest["kind"] == "train" and "model.npz" in manifest["outputs"] and "models/arx.npz" in manifest["outputs"]
    )
    assert config_from_manifest(manifest) == config


def test_policies_are_one_protocol():
    k = np.array([-103.0, -249.0, -407.0, -74.0])
    lsvf = LinearStateFeedback(k)
    obs = np.random.default_rng(1).normal(0.0, 0.05, (6, 4)).astype(np.float32)
    assert isinstance(lsvf, Policy) and lsvf(obs).shape == (6,)
    # Row by row as compare computed it before the Policy existed, and the batch as rl.evaluate did.
    assert lsvf(obs).tolist() == [-float(k @ o) for o in obs] == (-(obs.astype(np.float64) @ k)).tolist()
    wrapped = as_policy(lambda o: -(o @ k))
    assert isinstance(wrapped, FunctionPolicy) and np.array_equal(wrapped(obs), lsvf(obs))
    assert lsvf.action(obs[0], 1.5) == 1.5 - float(k @ obs[0])
    assert LinearStateFeedback(k, max_voltage=1.0)(obs * 100).max() <= 1.0
    with pytest.raises(ValueError, match="4 finite numbers"):
        LinearStateFeedback([1.0, 2.0])


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    from servo_pendulum.identify import NarxModel, collect_wide

    data = collect_wide(60.0, seed=0)
    model = NarxModel.fit_dataset(
        data, input_lags=1, output_lags=1, hidden=0, structure="linear+tansig", division="none", max_epochs=0
    )
    path = tmp_path_factory.mktemp("model") / "model.npz"
    model.save(path)
    return path


def _numbers(comparison) -> dict:
    d = comparison.to_dict()
    for key in ("speed", "wall_seconds", "settings"):
        d.pop(key)
    return d


def test_the_lsvf_through_compare_and_rl_eval_gives_the_same_numbers_as_a_plain_callable(model_path):
    pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the test extra")
    from servo_pendulum import rl
    from servo_pendulum.control import lsvf_gain
    from servo_pendulum.identify.compare import compare

    k = np.asarray(lsvf_gain("paper"))
    by_name = compare(model_path, policy="lsvf", episodes=3, steps=200, seed=2)
    by_callable = compare(
        model_path, policy=lambda obs: -(np.asarray(obs, np.float64) @ k), episodes=3, steps=200, seed=2
    )
    assert _numbers(by_name) == _numbers(by_callable)
    reference = rl.evaluate("lsvf", "true", 6, seed=5, reward="quadratic")
    # The normalised action rl.evaluate sent before there was one Policy: clip(-K obs / 24 V, -1, 1).
    callable_ = rl.evaluate(
        FunctionPolicy(
            lambda obs: 24.0 * np.clip(-(obs.astype(np.float64) @ k) / 24.0, -1, 1), "LSVF (pole placement)"
        ),
        "true",
        6,
        seed=5,
        reward="quadratic",
    )
    assert reference.to_json() == callable_.to_json()
    # Measured before the refactor (rl.evaluate's own LSVF, 12 episodes from seed 5).
    assert rl.evaluate(rl.lsvf_policy(), "true", 12, seed=5, reward="quadratic").summary()[
        "return_mean"
    ] == pytest.approx(995.6402535935243, rel=1e-9)


def _subparser(parser, *path):
    import argparse

    for name in path:
        parser = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    return parser


COMMANDS = [
    (("collect",), CollectConfig, cli.collect_config),
    (("train",), TrainConfig, cli.train_config),
    (("sweep",), SweepConfig, cli.sweep_config),
    (("compare",), CompareConfig, cli.compare_config),
    (("demo",), DemoConfig, cli.demo_config),
    (("rl", "train"), RlTrainConfig, cli.rl_train_config),
    (("rl", "eval"), RlEvalConfig, cli.rl_eval_config),
    (("identify",), IdentifyConfig, cli.identify_config),
]


@pytest.mark.parametrize("path, cls, to_config", COMMANDS, ids=lambda v: " ".join(v) if isinstance(v, tuple) else "")
def test_every_config_field_has_its_option(path, cls, to_config):
    import dataclasses

    dests = {a.dest for a in _subparser(cli._parser(), *path)._actions}
    for f in dataclasses.fields(cls):
        name = cli._RENAMED.get(f.name, f.name)
        assert name in dests or f"no_{name}" in dests, f"{' '.join(path)}: config field {f.name!r} has no option"


def test_options_reach_the_config_by_name():
    args = cli._parser().parse_args(
        ["collect", "--wide", "--param", "Bm=0.06", "--quantization", "ip02", "--no-plot", "--seed", "7"]
    )
    c = cli.collect_config(args)
    assert c.wide and c.params == (("Bm", 0.06),) and isinstance(c.quantization, tuple) and not c.plot and c.seed == 7
    args = cli._parser().parse_args(["rl", "train", "--env", "true", "--hp", "gamma=0.9", "--no-normalize-obs"])
    r = cli.rl_train_config(args)
    assert r.hyperparams == (("gamma", 0.9),) and not r.normalize_obs and r.progress
