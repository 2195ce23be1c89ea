"""Argument types and shared option groups of the ``servo-pendulum`` command line (:mod:`.cli_parser`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .workflow_config import CompareConfig, NetworkOptions

# Option defaults: the configs' (one spelling, see workflow_config).
_NET, _CMP = NetworkOptions(), CompareConfig()


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (e.g. Bm=0.06), got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"value of {name!r} must be a number, got {value!r}") from None


def _positive(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return value

    return parse


def _non_negative(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}") from None
        if not (value >= 0 and np.isfinite(value)):
            raise argparse.ArgumentTypeError(f"must be finite and non-negative, got {text}")
        return value

    return parse


_STATE_UNITS = "x [m], x_dot [m/s], theta [rad], theta_dot [rad/s]"


class _DefaultsHelp(argparse.ArgumentDefaultsHelpFormatter):
    """Shows defaults, except ``None`` ones (their help text says what happens instead)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None:
            return action.help
        return super()._get_help_string(action)


def _non_negative_floats(text: str, *, allow_one: bool) -> list[float] | float:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if len(values) != 4 and not (allow_one and len(values) == 1):
        what = "one number or four" if allow_one else "four numbers"
        raise argparse.ArgumentTypeError(f"expected {what} ({_STATE_UNITS}), got {len(values)} in {text!r}")
    if not all(np.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"values must be finite and non-negative, got {text!r}")
    return values[0] if len(values) == 1 else values


def _measurement_noise(text: str) -> list[float] | float:
    return _non_negative_floats(text, allow_one=True)


def _quantization(text: str) -> list[float] | None:
    from servo_pendulum.identify import IP02_ENCODER_QUANTIZATION

    name = text.strip().lower()
    if name == "ip02":
        return list(IP02_ENCODER_QUANTIZATION)
    if name == "none":
        return None
    try:
        [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected ip02, none or four comma-separated steps ({_STATE_UNITS}), got {text!r}"
        ) from None
    values = _non_negative_floats(text, allow_one=False)
    assert isinstance(values, list)
    return values


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"hidden sizes must be positive integers, got {text!r}")
    return values


def _sensor_arguments(p: argparse.ArgumentParser, scope: str) -> None:
    """The sensor model of ``collect``: noise and quantisation of the measured (recorded) state."""
    p.add_argument(
        "--measurement-noise",
        type=_measurement_noise,
        default=None,
        metavar="STD[,STD,STD,STD]",
        help="Gaussian sensor noise on the measured state, which the LSVF acts on and which is recorded: one "
        f"standard deviation for all four states or four, in {_STATE_UNITS}{scope} (default: none)",
    )
    p.add_argument(
        "--quantization",
        type=_quantization,
        default=None,
        metavar="ip02|none|q1,q2,q3,q4",
        help="round the measured state to multiples of a step (after the sensor noise): 'ip02' for the "
        "Quanser IP02's encoders (22.75e-6 m on the cart, 2 pi/4096 rad on the pendulum, velocities not "
        f"quantised), 'none', or four steps in {_STATE_UNITS}, 0 for none{scope} (default: none)",
    )


def _paper_network_arguments(t: argparse.ArgumentParser, whose: str) -> None:
    """The paper network's training options, shared by ``train`` and ``sweep``."""
    t.add_argument("--input-lags", type=int, default=_NET.input_lags, help=f"{whose}delays on the voltage")
    t.add_argument("--output-lags", type=int, default=_NET.output_lags, help=f"{whose}feedback delays on each state")
    t.add_argument(
        "--division",
        choices=["random", "block", "none"],
        default=_NET.division,
        help="train/validation/test split of the one-step fits",
    )
    t.add_argument(
        "--normalization",
        choices=["none", "standard"],
        default=_NET.normalization,
        help=f"{whose}error units: target or mapminmax",
    )
    t.add_argument("--epochs", type=int, default=_NET.epochs, help="maximum trainlm epochs of the one-step fits")
    t.add_argument("--model-seed", type=int, default=_NET.model_seed, help="Nguyen-Widrow, division and window seed")
    t.add_argument("--solver", choices=["cholesky", "qr"], default=_NET.solver, help="damped-step solve")
    t.add_argument("--no-progress", action="store_true", help="no progress bars")


def _compare_arguments(t: argparse.ArgumentParser, *, model: bool, episodes: int = _CMP.episodes) -> None:
    """The options of ``compare``, shared by ``demo`` (which trains the model instead of taking one)."""
    if model:
        t.add_argument(
            "--model",
            type=Path,
            required=True,
            help="surrogate model (.npz from 'train'); its training data's preset, parameter overrides "
            "and limits set up the true env",
        )
    t.add_argument(
        "--policy",
        default=_CMP.policy,
        metavar="lsvf|zero|random|PATH",
        help="lsvf: V = -K obs + w, K the pole-placement LSVF of the rig; zero: V = w; random: uniform over "
        "+-max_voltage (the same draws for both envs) + w; or the path of a saved stable-baselines3 model (PPO, "
        "SAC, TD3, A2C or DDPG; deterministic; a [-1, 1] action box is scaled to volts) + w",
    )
    t.add_argument("--episodes", type=_positive(int), default=episodes, help="episodes")
    t.add_argument(
        "--steps",
        type=_positive(int),
        default=None,
        help="steps per episode at most (default: 1000, the env's time limit; 50 with --open-loop)",
    )
    t.add_argument(
        "--noise-std",
        type=_non_negative(float),
        default=None,
        help="std [V] of the Gaussian excitation w added to the policy's action, one value per sample "
        "(default: 5 V on the paper rig, 1 V on quanser-ip02, as train's test data)",
    )
    t.add_argument(
        "--seed",
        type=_non_negative(int),
        default=_CMP.seed,
        help="episode i starts from the true env's reset with seed K + i; the excitation is seeded from K and i"
        + ("" if model else "; K is also train's --seed"),
    )
    t.add_argument(
        "--tolerance",
        type=_positive(float),
        default=_CMP.tolerance,
        help="|theta error| [rad] beyond which the two trajectories have parted",
    )
    if model:
        t.add_argument(
            "--open-loop",
            action="store_true",
            help="replay the true env's applied voltages (info['voltage']) into the surrogate instead of "
            "running the policy on it: the model alone, with no controller to hold it. The plant is "
            "unstable, so any model drifts away within a second or two: hence the 50-step default horizon",
        )
    t.add_argument("--no-plot", action="store_true", help="skip the PNGs (no matplotlib needed)")
    t.add_argument("--no-progress", action="store_true", help="no progress bars")
    _trust_pickle_argument(t)


def _trust_pickle_argument(t: argparse.ArgumentParser) -> None:
    t.add_argument(
        "--trust-pickle",
        action="store_true",
        help="let a stable-baselines3 policy's files be unpickled (SB3's own loading; an earlier version's "
        "vecnormalize.pkl): unpickling RUNS ANY CODE the file's author put in it, so only for files you trust "
        "(default: nothing is unpickled)",
    )


def _hyperparam(text: str) -> tuple[str, object]:
    import ast

    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (e.g. learning_rate=1e-4), got {text!r}")
    try:
        return name.strip(), ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        return name.strip(), value.strip()  # a string, e.g. an activation's name


def _columns(text: str) -> list[str]:
    """``--input``/``--output``: comma-separated column names or 0-based indices."""
    values = [v.strip() for v in text.split(",")]
    if not values or not all(values):
        raise argparse.ArgumentTypeError(f"expected comma-separated column names or 0-based indices, got {text!r}")
    return values


def _int_tuples(text: str, size: int, what: str, full: bool = False) -> list[tuple]:
    """``A:B[:C],...``: tuples of ``size`` non-negative integers (``full``, read as None, allowed
    first when ``full``)."""
    out = []
    for item in text.split(","):
        parts = [p.strip() for p in item.split(":")]
        numbers = all(p.isdigit() or (full and k == 0 and p == "full") for k, p in enumerate(parts))
        if len(parts) != size or not numbers:
            raise argparse.ArgumentTypeError(f"expected {what}, got {item!r} in {text!r}")
        values = [None if p == "full" else int(p) for p in parts]
        out.append(tuple(values))
    return out


def _member_configs(text: str) -> list[tuple]:
    configs = _int_tuples(text, 3, "INPUT_LAGS:OUTPUT_LAGS:HIDDEN items, e.g. 5:3:3,4:4:5")
    if any(max(a, b) < 1 or h < 1 for a, b, h in configs):
        raise argparse.ArgumentTypeError(f"each configuration needs a lag >= 1 and hidden >= 1, got {text!r}")
    return configs


def _curriculum(text: str) -> list[tuple]:
    stages = _int_tuples(
        text, 2, "HORIZON:EPOCHS items (HORIZON a number of samples or 'full'), e.g. 10:20,full:300", True
    )
    if any(h is not None and h < 1 for h, _ in stages):
        raise argparse.ArgumentTypeError(f"horizons must be at least 1 sample, got {text!r}")
    return stages


def _lag_pair(text: str) -> list[int]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise argparse.ArgumentTypeError(
            f"expected INPUT_LAGS,OUTPUT_LAGS (non-negative integers, e.g. 6,6), got {text!r}"
        )
    return [int(p) for p in parts]
