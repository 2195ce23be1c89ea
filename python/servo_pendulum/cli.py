"""The ``servo-pendulum`` command line.

    servo-pendulum collect --duration 60 --out runs/paper    # closed-loop data + plot
    servo-pendulum train --out runs/train                     # surrogate: candidates compared, best chosen
    servo-pendulum sweep --out runs/sweep                     # hidden sizes 10..100 (Table 2)
    servo-pendulum compare --model runs/train/model.npz       # surrogate env against true env
    servo-pendulum demo --out runs/demo                       # train, compare, one report
    servo-pendulum presets                                    # parameters with units
    servo-pendulum rl train --env surrogate --model runs/train/model.npz --out runs/rl/a   # RL policy
    servo-pendulum rl eval --policy runs/rl/a --env true      # seeded episodes on the plant

Every subcommand has ``--help``. ``main(argv)`` returns the exit code, so tests call it directly.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np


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
    from servo_pendulum import _native  # the Rust defaults (a compiled module: no startup cost)

    t.add_argument("--input-lags", type=int, default=2, help=f"{whose}delays on the voltage")
    t.add_argument("--output-lags", type=int, default=2, help=f"{whose}feedback delays on each state")
    t.add_argument("--division", choices=["random", "block", "none"], default="random", help="train/validation/test split of the one-step fits")
    t.add_argument("--normalization", choices=["none", "standard"], default="none", help=f"{whose}error units: target or mapminmax")
    t.add_argument("--epochs", type=int, default=_native.FitOptions().train.epochs, help="maximum trainlm epochs of the one-step fits")
    t.add_argument("--model-seed", type=int, default=0, help="Nguyen-Widrow, division and window seed")
    t.add_argument("--solver", choices=["cholesky", "qr"], default=_native.TrainlmOptions().solver, help="damped-step solve")
    t.add_argument("--no-progress", action="store_true", help="no progress bars")


def _compare_arguments(t: argparse.ArgumentParser, *, model: bool, episodes: int = 10) -> None:
    """The options of ``compare``, shared by ``demo`` (which trains the model instead of taking one)."""
    if model:
        t.add_argument("--model", type=Path, required=True,
                       help="surrogate model (.npz from 'train'); its training data's preset, parameter overrides "
                       "and limits set up the true env")
    t.add_argument(
        "--policy",
        default="lsvf",
        metavar="lsvf|zero|random|PATH",
        help="lsvf: V = -K obs + w, K the pole-placement LSVF of the rig; zero: V = w; random: uniform over "
        "+-max_voltage (the same draws for both envs) + w; or the path of a saved stable-baselines3 model (PPO, "
        "SAC, TD3, A2C or DDPG; deterministic; a [-1, 1] action box is scaled to volts) + w",
    )
    t.add_argument("--episodes", type=_positive(int), default=episodes, help="episodes")
    t.add_argument("--steps", type=_positive(int), default=None,
                   help="steps per episode at most (default: 1000, the env's time limit; 50 with --open-loop)")
    t.add_argument("--noise-std", type=_non_negative(float), default=None,
                   help="std [V] of the Gaussian excitation w added to the policy's action, one value per sample "
                   "(default: 5 V on the paper rig, 1 V on quanser-ip02, as train's test data)")
    t.add_argument("--seed", type=_non_negative(int), default=0,
                   help="episode i starts from the true env's reset with seed K + i; the excitation is seeded from K and i"
                   + ("" if model else "; K is also train's --seed"))
    t.add_argument("--tolerance", type=_positive(float), default=0.01,
                   help="|theta error| [rad] beyond which the two trajectories have parted")
    if model:
        t.add_argument("--open-loop", action="store_true",
                       help="replay the true env's applied voltages (info['voltage']) into the surrogate instead of "
                       "running the policy on it: the model alone, with no controller to hold it. The plant is "
                       "unstable, so any model drifts away within a second or two: hence the 50-step default horizon")
    t.add_argument("--no-plot", action="store_true", help="skip the PNGs (no matplotlib needed)")
    t.add_argument("--no-progress", action="store_true", help="no progress bars")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="servo-pendulum",
        description=(
            "Simulate the DC-servo-driven inverted pendulum of Sutradhar, Sengupta and Challa, "
            "collect closed-loop identification data (LSVF-stabilised, band-limited white noise on "
            "the motor voltage), identify the plant with NARX networks trained by trainlm-faithful "
            "Levenberg-Marquardt, run the trained surrogate as a Gymnasium env beside the true one, "
            "and train RL policies on either. Start with 'servo-pendulum demo'."
        ),
        epilog="Run 'servo-pendulum COMMAND --help' for a command's options.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    c = sub.add_parser(
        "collect",
        help="collect closed-loop data and plot it",
        description=(
            "Run the paper's identification experiment: the plant stabilised by the pole-placement "
            "LSVF (poles -2+-2j, -6, -8 1/s), excited by Gaussian noise added to the controller's "
            "voltage. With --wide, collect instead the mixture that covers where an RL agent goes "
            "(nominal and random LSVF gains, larger and held excitation, uncontrolled falls: angles up "
            "to the limit, saturated voltages; see docs/collection.md). Writes DIR/dataset.npz (see "
            "servo_pendulum.identify.Dataset) and DIR/collect.png (states and voltage against time), "
            "and prints a summary."
        ),
        formatter_class=_DefaultsHelp,
    )
    c.add_argument(
        "--wide",
        action="store_true",
        help="collect_wide's recipe instead of the paper's: LSVF episodes with the nominal and random gains at "
        "2-15 V std excitation (white, or held 0.05-0.2 s) plus uncontrolled falls, merged into one dataset",
    )
    c.add_argument(
        "--duration",
        type=_positive(float),
        default=None,
        help="length of each episode [s] (default: 60); with --wide, the total length of data [s] (default: 120)",
    )
    c.add_argument(
        "--episodes",
        type=_positive(int),
        default=None,
        help="number of episodes, each from rest (default: 1); with --wide, the number of LSVF episodes (default: 12)",
    )
    c.add_argument("--preset", default="paper", help="rig: paper (Table 1) or quanser-ip02")
    c.add_argument(
        "--noise-std", type=float, default=None, help="excitation standard deviation [V] (default: 5; not with --wide)"
    )
    c.add_argument(
        "--noise-hold",
        type=_positive(float),
        default=None,
        help="hold time of each noise value [s] (default: 0.01; not with --wide)",
    )
    _sensor_arguments(c, "")
    c.add_argument("--dt", type=_positive(float), default=0.01, help="sample period [s]")
    c.add_argument(
        "--max-voltage", type=_positive(float), default=None, help="amplifier limit [V] (default: the preset's, 24 V)"
    )
    c.add_argument("--seed", type=int, default=0, help="noise seed")
    c.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a physical parameter, e.g. --param Bm=0.06 (repeatable; see 'presets')",
    )
    c.add_argument("--out", type=Path, default=Path("runs/collect"), help="output folder")
    c.add_argument("--no-plot", action="store_true", help="skip the PNG (no matplotlib needed)")

    t = sub.add_parser(
        "train",
        help="train surrogates side by side and keep the one that wins in closed-loop free run",
        description=(
            "Identify a surrogate of the plant. Collects training data (default: the wide-range recipe, "
            "angles to the termination limit and saturated voltages), trains the candidates - ARX "
            "(least squares, lags 1), the paper's NARX network (lags 2, trainlm, errors in target "
            "units), a linear+tansig network (a linear term beside the tansig layer, lags 1, "
            "standardised errors) and that network refined on the free-run error over windows of "
            "--refine-steps steps - and evaluates each on data of seeds of their own: closed-loop "
            "free run with the LSVF on the model's own states (validation: the selection criterion; "
            "test: the reported fit at the paper's 5 V excitation), k-step-ahead errors on wide-range "
            "test data, and the spectral radius of the model's closed loop at upright beside the "
            "plant's. Writes DIR/model.npz (the chosen surrogate), DIR/models/NAME.npz (every "
            "candidate), DIR/table.md and .json, DIR/regression.png (Fig. 4 style), "
            "DIR/validation.png (Fig. 5 style) and DIR/kstep.png (error growth with horizon)."
        ),
        formatter_class=_DefaultsHelp,
    )
    t.add_argument(
        "--structure",
        choices=["auto", "paper", "linear+tansig", "arx"],
        default="auto",
        help="auto: train ARX, the paper's network, linear+tansig and its refinement, and keep the best on "
        "closed-loop free-run validation; paper: ARX, the paper's network and its closed-loop refinement "
        "over a horizon curriculum (slower: about 20 s more), keeping the better of the two; linear+tansig or arx: "
        "ARX and the named structure (refined too), keeping the named one",
    )
    t.add_argument("--hidden", type=_positive(int), default=10, help="hidden neurons of the networks")
    t.add_argument(
        "--refine-steps",
        type=int,
        default=50,
        metavar="H",
        help="free-run window of the multi-step refinement [samples]; 0: no refined candidate",
    )
    t.add_argument("--refine-epochs", type=int, default=100, help="maximum trainlm epochs of the refinement")
    t.add_argument(
        "--refine-closed-loop",
        action="store_true",
        help="refine on closed-loop windows (LSVF on the predictions, the data's recorded excitation) "
        "instead of open-loop ones (measured voltages)",
    )
    t.add_argument(
        "--recipe",
        choices=["wide", "paper"],
        default="wide",
        help="training data when --data is not given: wide (collect_wide: random gains, large and held "
        "excitation, uncontrolled falls) or paper (one LSVF episode at --noise-std)",
    )
    t.add_argument("--preset", default="paper", help="rig to collect from: paper (Table 1) or quanser-ip02")
    _sensor_arguments(t, " (training and validation data only: the test data stays the true state, to judge the surrogate against the plant)")
    t.add_argument("--data", type=Path, default=None, help="training dataset (.npz from 'collect')")
    t.add_argument("--duration", type=_positive(float), default=None, help="seconds of training data to collect (default: 120 wide, 60 paper)")
    t.add_argument("--noise-std", type=float, default=5.0, help="excitation std [V] of the paper recipe")
    t.add_argument("--seed", type=int, default=0, help="seed of the collected training data (validation: +500, test: +1000)")
    t.add_argument("--validation", type=Path, default=None, help="validation dataset for the selection (default: collected with the training recipe)")
    t.add_argument("--validation-duration", type=_positive(float), default=60.0, help="seconds of validation data to collect")
    t.add_argument("--heldout", type=Path, default=None, help="test dataset for the closed-loop fit (default: the paper recipe at 5 V)")
    t.add_argument("--heldout-duration", type=_positive(float), default=20.0, help="seconds of closed-loop test data to collect")
    _paper_network_arguments(t, "the paper network's ")
    t.add_argument("--no-plot", action="store_true", help="skip the PNGs (no matplotlib needed)")
    t.add_argument("--out", type=Path, default=Path("runs/train"), help="output folder")

    t = sub.add_parser(
        "sweep",
        help="compare hidden sizes (the paper's Table 2)",
        description=(
            "Train one network per hidden size on the same data and tabulate parameters, epochs, stop "
            "reason, train/validation/test one-step MSE, closed-loop free-run fit per state on held-out "
            "data and the closed-loop spectral radius at upright, with a linear ARX baseline. Writes "
            "DIR/table.md and .json, DIR/sweep.png, DIR/models/narx_H.npz, and the Fig. 4/5-style plots "
            "of the network best on validation."
        ),
        formatter_class=_DefaultsHelp,
    )
    t.add_argument("--hidden", type=_int_list, default=list(range(10, 101, 10)), help="comma-separated hidden sizes")
    t.add_argument("--data", type=Path, default=None, help="training dataset (.npz from 'collect'); when omitted, --duration seconds are collected")
    t.add_argument("--duration", type=_positive(float), default=60.0, help="seconds to collect when --data is not given")
    t.add_argument("--noise-std", type=float, default=5.0, help="excitation std [V] when collecting")
    t.add_argument("--seed", type=int, default=0, help="seed of the collected training data")
    t.add_argument("--heldout", type=Path, default=None, help="held-out dataset; when omitted, collected like the training data with seed + 1000")
    t.add_argument("--heldout-duration", type=_positive(float), default=20.0, help="seconds of held-out data to collect")
    _paper_network_arguments(t, "")
    t.add_argument("--out", type=Path, default=Path("runs/sweep"), help="output folder")

    t = sub.add_parser(
        "compare",
        help="roll out a surrogate and the true env side by side",
        description=(
            "Run the surrogate env (ServoPendulumSurrogate-v0 on --model) and the true env "
            "(ServoPendulum-v0 with the preset, parameters and limits of the model's training data) from the "
            "same initial states (episode i: the true env reset with seed K + i, the surrogate started at that "
            "state), under the same policy and the same Gaussian excitation added to its action, the policy "
            "acting on each env's own observation. Reports per state RMSE and fit % over the steps both "
            "episodes are alive, the horizon at which the trajectories part, each episode's return and length in "
            "both envs, out-of-domain endings and each env's steps per second. Writes DIR/report.md, "
            "DIR/report.json, DIR/trajectories.png (true against surrogate, first episodes) and "
            "DIR/error_growth.png (absolute error per state against the step: median and 10-90 % band)."
        ),
        formatter_class=_DefaultsHelp,
    )
    _compare_arguments(t, model=True)
    t.add_argument("--out", type=Path, default=Path("runs/compare"), help="output folder")

    t = sub.add_parser(
        "demo",
        help="the main job: train the default surrogate, compare it with the true env, report",
        description=(
            "Collect closed-loop data and train the default surrogate (exactly 'servo-pendulum train' with "
            "its defaults, --preset and --seed passed on), then compare it with the true env (as "
            "'servo-pendulum compare': closed loop, the same starts, policy and excitation in both), and write "
            "DIR/train/ (train's outputs), DIR/compare/ (compare's) and DIR/report.md summarising both with "
            "links to the plots, and DIR/report.json with the wall times. 35-56 s measured on 2 shared cores."
        ),
        formatter_class=_DefaultsHelp,
    )
    t.add_argument("--preset", default="paper", help="rig: paper (Table 1) or quanser-ip02")
    _compare_arguments(t, model=False, episodes=20)
    t.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")

    p = sub.add_parser(
        "presets",
        help="list presets and physical parameters with units",
        description="Print every preset's physical parameters, amplifier limit and track limit.",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _add_rl_parser(sub)
    return parser


def _collect(args: argparse.Namespace) -> int:
    import warnings

    import numpy as np

    from servo_pendulum.identify import FallWarning, collect, collect_wide

    overrides = dict(args.param)
    sensor = dict(measurement_noise=args.measurement_noise, quantization=args.quantization)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FallWarning)
        if args.wide:
            for flag, value in (("--noise-std", args.noise_std), ("--noise-hold", args.noise_hold)):
                if value is not None:
                    raise ValueError(f"{flag} does not apply to --wide: its recipe sets the excitation")
            data = collect_wide(
                120.0 if args.duration is None else args.duration,
                preset=args.preset,
                dt=args.dt,
                max_voltage=args.max_voltage,
                episodes=12 if args.episodes is None else args.episodes,
                seed=args.seed,
                **sensor,
                **overrides,
            )
        else:
            data = collect(
                60.0 if args.duration is None else args.duration,
                preset=args.preset,
                dt=args.dt,
                noise_std=5.0 if args.noise_std is None else args.noise_std,
                noise_hold=0.01 if args.noise_hold is None else args.noise_hold,
                max_voltage=args.max_voltage,
                episodes=1 if args.episodes is None else args.episodes,
                seed=args.seed,
                **sensor,
                **overrides,
            )
    elapsed = time.perf_counter() - start
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    data.save(args.out / "dataset.npz")
    meta = data.metadata
    print(f"collected {len(data)} samples ({len(data) * data.dt:.1f} s simulated) in {elapsed * 1e3:.1f} ms")
    if args.wide:
        cov = meta["coverage"]
        per_part = ", ".join(f"{p} {n}" for p, n in cov["samples_per_part"].items())
        print(f"nominal gain K = {np.array2string(np.asarray(meta['nominal_gain']), precision=2)} (V = -K y)")
        print(f"{data.n_episodes} episodes; samples per part: {per_part}; {len(meta['falls'])} falls")
        print(
            f"coverage: max |theta| = {cov['max_abs_theta_over_limit']:.3f} x theta_limit, "
            f"{100 * cov['saturated_fraction']:.1f} % of samples at +-{meta['max_voltage']:g} V"
        )
    else:
        print(f"gain K = {np.array2string(np.asarray(meta['gain']), precision=2)} (V = -K y)")
    if any(meta["measurement_noise"]) or any(meta["quantization"]):
        print(f"sensor: noise std {meta['measurement_noise']}, quantisation {meta['quantization']} ({_STATE_UNITS})")
    names = data.metadata["output_names"]
    units = data.metadata["output_units"]
    print(f"{'signal':>10} {'unit':>6} {'std':>10} {'max |.|':>10}")
    for i, (name, unit) in enumerate(zip(names, units)):
        print(f"{name:>10} {unit:>6} {data.y[:, i].std():10.4g} {np.abs(data.y[:, i]).max():10.4g}")
    print(f"{'V':>10} {'V':>6} {data.u.std():10.4g} {np.abs(data.u).max():10.4g}")
    print(f"wrote {args.out / 'dataset.npz'}")
    if not args.no_plot:
        from servo_pendulum.plots import plot_dataset

        plot_dataset(data, args.out / "collect.png")
        print(f"wrote {args.out / 'collect.png'}")
    return 0


def _study_data(args: argparse.Namespace):
    from servo_pendulum.identify import Dataset, collect

    if args.data is not None:
        data = Dataset.load(args.data)
    else:
        print(f"collecting {args.duration:g} s of closed-loop data (noise {args.noise_std:g} V, seed {args.seed})")
        data = collect(args.duration, noise_std=args.noise_std, seed=args.seed)
    if args.heldout is not None:
        heldout = Dataset.load(args.heldout)
    else:
        meta = data.metadata
        if "gain" not in meta or "preset" not in meta:
            raise ValueError("--heldout is needed: the training data carries no preset/gain to collect held-out data with")
        heldout = collect(
            args.heldout_duration,
            preset=meta["preset"],
            noise_std=meta.get("noise_std", 5.0),
            noise_hold=meta.get("noise_hold", 0.01),
            gain=meta["gain"],
            dt=data.dt,
            max_voltage=meta.get("max_voltage"),
            seed=int(meta.get("seed", 0)) + 1000,
            **meta.get("overrides", {}),
        )
    if "gain" not in heldout.metadata:
        raise ValueError("the held-out dataset needs metadata['gain'] (the LSVF) for the closed-loop free run")
    return data, heldout


def _train_data(args: argparse.Namespace):
    """Training, validation, closed-loop test and wide-range test data for ``train``."""
    import warnings

    from servo_pendulum.identify import Dataset, FallWarning, collect

    sensor = dict(measurement_noise=args.measurement_noise, quantization=args.quantization)

    def gather(recipe: str, duration: float, seed: int, preset: str, overrides=None, measured: bool = True):
        extra = dict(sensor if measured else {}, **(overrides or {}))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FallWarning)  # falls are reported in the metadata
            if recipe == "wide":
                from servo_pendulum.identify import collect_wide

                return collect_wide(duration, preset=preset, seed=seed, **extra)
            return collect(duration, preset=preset, noise_std=args.noise_std, seed=seed, **extra)

    if args.data is not None:
        data = Dataset.load(args.data)
        recipe = None
    else:
        recipe = args.recipe
        duration = args.duration or (120.0 if recipe == "wide" else 60.0)
        print(f"collecting {duration:g} s of training data ({recipe} recipe, seed {args.seed})", file=sys.stderr)
        data = gather(recipe, duration, args.seed, args.preset)
    meta = data.metadata
    preset = meta.get("preset", "paper")
    overrides = meta.get("overrides", {})
    can_collect = args.data is None or "preset" in meta
    if args.validation is not None:
        validation = Dataset.load(args.validation)
    elif can_collect:
        validation = gather(recipe or "wide", args.validation_duration, args.seed + 500, preset, overrides)
    else:
        raise ValueError("--validation is needed: the training data carries no preset to collect validation data with")
    if args.heldout is not None:
        test = Dataset.load(args.heldout)
    elif can_collect:
        from servo_pendulum.identify.collection import WIDE_NOISE_SCALE

        # The paper's 5 V on the paper rig; the same fraction of what the rig's LSVF tolerates elsewhere.
        volts = 5.0 * WIDE_NOISE_SCALE.get(preset, 1.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FallWarning)
            test = collect(args.heldout_duration, preset=preset, noise_std=volts, seed=args.seed + 1000, **overrides)
    else:
        raise ValueError("--heldout is needed: the training data carries no preset to collect test data with")
    if "gain" not in test.metadata:
        raise ValueError("the test dataset needs metadata['gain'] (the LSVF) for the closed-loop free run")
    wide = gather("wide", args.validation_duration, args.seed + 1000, preset, overrides, False) if can_collect else None
    return data, validation, test, wide, preset, overrides


@dataclass
class _TrainRun:
    """What ``train`` produced: the chosen candidate's name and parameter count, the table (Markdown),
    the wall time of training and evaluation [s], and the output folder."""

    chosen: str
    n_params: int
    table: str
    wall_seconds: float
    out: Path

    @property
    def model_path(self) -> Path:
        return self.out / "model.npz"


def _train_surrogate(args: argparse.Namespace) -> _TrainRun:
    """The work of ``train`` (and of ``demo``'s training stage): data, candidates, evaluation, choice,
    and every file written to ``args.out``."""
    from servo_pendulum.identify import surrogate
    from servo_pendulum.identify.study import plot_regression, plot_validation

    for flag in ("epochs", "refine_steps", "refine_epochs"):
        if getattr(args, flag) < 0:
            raise ValueError(f"--{flag.replace('_', '-')} must be non-negative, got {getattr(args, flag)}")
    data, validation, test, wide, preset, overrides = _train_data(args)
    names = {
        "auto": list(surrogate.AUTO_CANDIDATES),
        "paper": ["arx", "paper", "paper+refined"],
        "linear+tansig": ["arx", "linear+tansig", "linear+tansig+refined"],
        "arx": ["arx"],
    }[args.structure]
    if args.refine_steps == 0:
        names = [n for n in names if not n.endswith("+refined")]
    start = time.perf_counter()
    candidates = surrogate.train_candidates(
        data, names=names, hidden=args.hidden, epochs=args.epochs, refine_steps=args.refine_steps or 1,
        refine_epochs=args.refine_epochs, refine_closed_loop=args.refine_closed_loop, seed=args.model_seed,
        progress=not args.no_progress,
        paper_options={"input_lags": args.input_lags, "output_lags": args.output_lags, "division": args.division,
                       "normalization": args.normalization, "solver": args.solver},
    )
    plant_rho = surrogate.evaluate(candidates, validation=validation, test_closed_loop=test, test_wide=wide,
                                   preset=preset, overrides=overrides)
    wall = time.perf_counter() - start
    if args.structure == "auto":
        chosen = surrogate.select(candidates)
    else:
        wanted = {"paper": "paper", "linear+tansig": "linear+tansig", "arx": "arx"}[args.structure]
        pool = [c for c in candidates if c.name.startswith(wanted)]
        chosen = surrogate.select(pool)
    out = args.out
    (out / "models").mkdir(parents=True, exist_ok=True)
    for c in candidates:
        c.model.save(out / "models" / f"{c.name}.npz")
    chosen.model.save(out / "model.npz")
    seconds = {"validation": len(validation) * validation.dt, "test": len(test) * test.dt,
               "wide": 0.0 if wide is None else len(wide) * wide.dt}
    table = surrogate.table_markdown(candidates, chosen.name, plant_rho, seconds,
                                     float(test.metadata.get("noise_std", float("nan"))))
    (out / "table.md").write_text(table)
    payload = {
        "chosen": chosen.name,
        "plant_spectral_radius": plant_rho,
        "candidates": {c.name: c.report for c in candidates},
        "wall_seconds": wall,
        "data": data.metadata,
        "n_samples": len(data),
        "seconds": seconds,
    }
    (out / "table.json").write_text(json.dumps(payload, indent=2, default=float))
    if not args.no_plot:
        arx = next((c.model for c in candidates if c.name == "arx"), None)
        plot_regression(chosen.model, data, out / "regression.png")
        plot_validation(chosen.model, arx if chosen.name != "arx" else None, test, out / "validation.png",
                        label=chosen.name)
        if wide is not None:
            surrogate.plot_k_step(candidates, wide, out / "kstep.png")
    return _TrainRun(chosen.name, chosen.n_params, table, wall, out)


def _train(args: argparse.Namespace) -> int:
    run = _train_surrogate(args)
    print()
    print(run.table)
    print(f"chosen: {run.chosen} ({run.n_params} parameters); wall time {run.wall_seconds:.1f} s; wrote {run.out}/")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from servo_pendulum.identify.compare import compare

    result = compare(
        args.model, policy=args.policy, episodes=args.episodes, steps=args.steps, noise_std=args.noise_std,
        seed=args.seed, open_loop=args.open_loop, tolerance=args.tolerance, progress=not args.no_progress,
    )
    result.write(args.out, plots=not args.no_plot)
    print(result.text())
    print(f"wall time {result.wall_seconds:.1f} s; wrote {args.out}/")
    return 0


def _demo(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401  (registers the envs)
    from servo_pendulum.identify import compare as cmp

    start = time.perf_counter()
    # Fail now rather than after training.
    cmp.check_policy(args.policy)
    if cmp.SURROGATE_ID not in gym.registry:
        raise ValueError(f"{cmp.SURROGATE_ID} is not registered in this installation")
    argv = ["train", "--preset", args.preset, "--seed", str(args.seed), "--out", str(args.out / "train")]
    argv += ["--no-plot"] * args.no_plot + ["--no-progress"] * args.no_progress
    print(f"[1/2] servo-pendulum {' '.join(argv)}", file=sys.stderr)
    run = _train_surrogate(_parser().parse_args(argv))
    train_wall = time.perf_counter() - start
    print(f"[2/2] compare {run.chosen} with the true env: {args.episodes} episodes, policy {args.policy}",
          file=sys.stderr)
    result = cmp.compare(
        run.model_path, policy=args.policy, episodes=args.episodes, steps=args.steps, noise_std=args.noise_std,
        seed=args.seed, tolerance=args.tolerance, progress=not args.no_progress,
    )
    result.write(args.out / "compare", plots=not args.no_plot)
    wall = time.perf_counter() - start
    walls = {"total": wall, "train": train_wall, "compare": wall - train_wall}
    (args.out / "report.md").write_text(_demo_report(argv, run, result, walls, plots=not args.no_plot))
    payload = {"wall_seconds": walls, "train": {"chosen": run.chosen, "n_params": run.n_params,
                                                "table": "train/table.json", "model": "train/model.npz"},
               "compare": {"report": "compare/report.json", **{k: v for k, v in result.to_dict().items()
                                                               if k not in ("episodes", "format", "format_version")}}}
    (args.out / "report.json").write_text(json.dumps(payload, indent=2))
    print()
    print(run.table)
    print(result.text())
    print(f"demo wall time {wall:.1f} s (train {train_wall:.1f} s, compare {wall - train_wall:.1f} s); "
          f"wrote {args.out / 'report.md'}")
    return 0


def _demo_report(train_argv: list[str], run: _TrainRun, result, walls: dict[str, float], *, plots: bool) -> str:
    """DIR/report.md of ``demo``: both stages, linking each stage's own report and plots."""
    lines = [
        "# servo-pendulum demo: a surrogate trained, then checked against the plant", "",
        f"Wall time {walls['total']:.1f} s: training {walls['train']:.1f} s, comparison {walls['compare']:.1f} s.", "",
        "## 1. Training", "",
        f"`servo-pendulum {' '.join(train_argv)}` (train's defaults): candidates trained side by side, the one "
        f"best in closed-loop free run on validation data kept. Chosen: **{run.chosen}** ({run.n_params} parameters), "
        "saved as [train/model.npz](train/model.npz); the full table is [train/table.md](train/table.md).", "",
        run.table.rstrip(), "",
    ]
    if plots:
        lines += ["Plots: [one-step regression](train/regression.png), [closed-loop free run on test data]"
                  "(train/validation.png), [k-step error growth](train/kstep.png).", ""]
    lines += ["## 2. Surrogate env against true env", "",
              "The full report, with every episode, is [compare/report.md](compare/report.md).", "",
              result.summary_markdown().rstrip(), ""]
    if plots:
        lines += ["![true against surrogate](compare/trajectories.png)", "",
                  "![error growth with horizon](compare/error_growth.png)", ""]
    return "\n".join(lines)


def _study(args: argparse.Namespace) -> int:
    from servo_pendulum.identify import study

    if args.epochs < 0:
        raise ValueError(f"--epochs must be non-negative, got {args.epochs}")
    data, heldout = _study_data(args)
    sizes = args.hidden
    start = time.perf_counter()
    rows, models, arx = study.run(
        data, heldout, sizes, input_lags=args.input_lags, output_lags=args.output_lags, seed=args.model_seed,
        progress=not args.no_progress, division=args.division, normalization=args.normalization,
        max_epochs=args.epochs, solver=args.solver,
    )
    wall = time.perf_counter() - start
    heldout_s = len(heldout) * heldout.dt
    out = args.out
    from servo_pendulum.identify import stability

    meta = heldout.metadata
    plant_rho = stability.plant_spectral_radius(meta.get("preset", "paper"), heldout.episode_gains()[0], heldout.dt,
                                                **meta.get("overrides", {}))
    extra = {"wall_seconds": wall, "data": data.metadata, "heldout_seconds": heldout_s, "n_samples": len(data),
             "plant_spectral_radius": plant_rho}
    study.write(rows, out, heldout_s, extra, plant_rho)
    narx_rows = [r for r in rows if r.hidden is not None]
    best = min(narx_rows, key=lambda r: r.mse_validation if np.isfinite(r.mse_validation) else r.mse_train)
    best_model = models[best.hidden]
    (out / "models").mkdir(exist_ok=True)
    for h, m in models.items():
        m.save(out / "models" / f"narx_{h}.npz")
    study.plot_sweep(rows, out / "sweep.png")
    study.plot_regression(best_model, data, out / "regression.png")
    study.plot_validation(best_model, arx, heldout, out / "validation.png")
    print()
    print(study.table_markdown(rows, heldout_s, plant_rho))
    print(f"wall time {wall:.1f} s; wrote {out}/")
    return 0


def _presets(args: argparse.Namespace) -> int:
    from servo_pendulum.envs import PARAMETERS, PRESETS

    if args.json:
        out = {
            name: {"params": dict(p.params), "max_voltage": p.max_voltage, "x_limit": p.x_limit}
            for name, p in PRESETS.items()
        }
        print(json.dumps(out, indent=2))
        return 0
    names = list(PRESETS)
    print(f"{'param':>6} {'unit':>10}  " + "".join(f"{n:>14}" for n in names) + "  meaning")
    for name, info in PARAMETERS.items():
        values = "".join(f"{PRESETS[n].params[name]:14.6g}" for n in names)
        print(f"{name:>6} {info.unit:>10}  {values}  {info.description}")
    print(f"{'Vmax':>6} {'V':>10}  " + "".join(f"{PRESETS[n].max_voltage:14.6g}" for n in names) + "  amplifier limit")
    print(f"{'xlim':>6} {'m':>10}  " + "".join(f"{PRESETS[n].x_limit:14.6g}" for n in names) + "  track limit")
    return 0


# servo-pendulum rl train / rl eval ----------------------------------------------------------------


def _hyperparam(text: str) -> tuple[str, object]:
    import ast

    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (e.g. learning_rate=1e-4), got {text!r}")
    try:
        return name.strip(), ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        return name.strip(), value.strip()  # a string, e.g. an activation's name


def _add_rl_parser(sub) -> None:
    from servo_pendulum import rl

    r = sub.add_parser(
        "rl",
        help="train and evaluate RL policies on the plant or on a surrogate",
        description=(
            "Reinforcement learning with stable-baselines3 (pip install \"servo-pendulum[rl]\"): 'rl train' "
            "trains a PPO or SAC policy on the true env (ServoPendulum-v0) or on a learned surrogate "
            "(ServoPendulumSurrogate-v0), 'rl eval' runs seeded episodes of a policy, or of the LSVF "
            "reference controller, on either. Actions are in [-1, 1], times the amplifier limit "
            "(24 V on the paper rig). See docs/rl.md."
        ),
        epilog="Run 'servo-pendulum rl ACTION --help' for an action's options.",
    )
    actions = r.add_subparsers(dest="rl_command", metavar="ACTION", required=True)

    t = actions.add_parser(
        "train",
        help="train a policy",
        description=(
            "Train an MlpPolicy with PPO or SAC for --steps env steps on --env: 'true' (the simulated "
            "plant, stepped as one native batch) or 'surrogate' (the NARX model of --model in place of the "
            "plant; an episode is cut when the model leaves its training domain). Observations are "
            "normalised by running statistics (VecNormalize). Shows a progress bar and writes "
            "DIR/policy.zip, DIR/vecnormalize.pkl, DIR/progress.csv (timesteps, episodes, mean return and "
            "length of the episodes ended since the previous row, wall time [s]), DIR/sb3/progress.csv "
            "(SB3's losses), DIR/run.json (settings and wall time) and DIR/returns.png; then evaluates the "
            "policy (--eval-episodes seeded episodes) on its training env and, when that was the "
            "surrogate, on the true plant."
        ),
        formatter_class=_DefaultsHelp,
    )
    t.add_argument("--env", choices=rl.KINDS, required=True, help="train on the true plant or on a surrogate")
    t.add_argument("--model", type=Path, default=None, help="surrogate model (.npz from 'servo-pendulum train'); required with --env surrogate")
    t.add_argument("--algo", choices=rl.ALGOS, default="ppo", help="stable-baselines3 algorithm")
    t.add_argument("--steps", type=_positive(int), default=500_000, help="env steps to train for (all sub-envs together)")
    t.add_argument("--n-envs", type=_positive(int), default=None, help="parallel sub-envs (default: 8 for PPO, 1 for SAC)")
    t.add_argument("--reward", choices=["quadratic", "alive"], default=rl.DEFAULT_REWARD,
                   help="quadratic: 1 - weighted squares of x, theta and V per step, in [0, 1]; alive: 1 per step")
    t.add_argument("--seed", type=int, default=0, help="seed of SB3 (torch, numpy) and of the sub-envs' starts")
    t.add_argument("--hp", type=_hyperparam, action="append", default=[], metavar="NAME=VALUE",
                   help="override a hyperparameter of the algorithm, e.g. --hp learning_rate=1e-4 (repeatable; "
                   "defaults in servo_pendulum.rl.DEFAULT_HYPERPARAMS)")
    t.add_argument("--no-normalize-obs", action="store_true", help="feed the raw observations to the policy")
    t.add_argument("--eval-episodes", type=int, default=20, help="seeded evaluation episodes after training; 0: none")
    t.add_argument("--eval-seed", type=int, default=1000, help="seed of the first evaluation episode (episode i: seed + i)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--no-plot", action="store_true", help="skip the PNGs (no matplotlib needed)")
    t.add_argument("--out", type=Path, default=Path("runs/rl"), help="output folder")

    e = actions.add_parser(
        "eval",
        help="evaluate a policy or the LSVF",
        description=(
            "Run --episodes episodes of a trained policy (deterministic actions) or of the LSVF "
            "(--policy lsvf: V = -K s, pole placement at -2+-2j, -6, -8 1/s, saturated at the amplifier "
            "limit) on --env; episode i starts from a reset seeded --seed + i, so the same command "
            "repeats exactly. Prints mean +- std episode length [steps] and return, the fraction held "
            "for the full 1000 steps (10 s) and, on the surrogate, how many episodes were cut out of domain "
            "(the model left the range of its training data). Writes DIR/eval-ENV.json (per-episode returns and lengths) and DIR/eval-ENV.png."
        ),
        formatter_class=_DefaultsHelp,
    )
    e.add_argument("--policy", required=True, metavar="P", help="a folder written by 'rl train', its policy.zip, or 'lsvf'")
    e.add_argument("--env", choices=rl.KINDS, required=True, help="evaluate on the true plant or on a surrogate")
    e.add_argument("--model", type=Path, default=None,
                   help="surrogate model (.npz) for --env surrogate (default: the one the policy was trained on, if any)")
    e.add_argument("--episodes", type=_positive(int), default=20, help="number of seeded episodes")
    e.add_argument("--seed", type=int, default=0, help="seed of the first episode (episode i: seed + i)")
    e.add_argument("--reward", choices=["quadratic", "alive"], default=None,
                   help=f"reward to report (default: the policy's training reward; {rl.DEFAULT_REWARD} for the LSVF)")
    e.add_argument("--no-plot", action="store_true", help="skip the PNG (no matplotlib needed)")
    e.add_argument("--out", type=Path, default=None,
                   help="output folder (default: the policy's folder; runs/rl/lsvf for the LSVF)")


def _rl_write_eval(evaluation, out: Path, plot: bool) -> None:
    from servo_pendulum import rl

    out.mkdir(parents=True, exist_ok=True)
    stem = f"eval-{evaluation.kind}"
    (out / f"{stem}.json").write_text(json.dumps(evaluation.to_json(), indent=2) + "\n")
    if plot:
        rl.plot_evaluations([evaluation], out / f"{stem}.png")
    print(f"wrote {out / (stem + '.json')}" + (f" and {stem}.png" if plot else ""))


def _rl_train(args: argparse.Namespace) -> int:
    from servo_pendulum import rl

    if args.env == "surrogate" and args.model is None:
        raise ValueError("--env surrogate needs --model (the surrogate's .npz, e.g. runs/train/model.npz from 'servo-pendulum train')")
    if args.env == "true" and args.model is not None:
        raise ValueError("--model applies to --env surrogate only")
    if args.model is not None and not args.model.exists():
        raise FileNotFoundError(f"no surrogate model at {args.model} (write one with 'servo-pendulum train --out DIR')")
    if args.eval_episodes < 0:
        raise ValueError(f"--eval-episodes must be non-negative, got {args.eval_episodes}")
    print(f"training {args.algo.upper()} for {args.steps} steps on the {args.env} env ({args.reward} reward)", file=sys.stderr)
    result = rl.train(
        args.env, out=args.out, algo=args.algo, steps=args.steps, model=args.model, seed=args.seed,
        reward=args.reward, n_envs=args.n_envs, hyperparams=dict(args.hp), normalize_obs=not args.no_normalize_obs,
        progress=not args.no_progress, plot=not args.no_plot,
    )
    run = result.run
    print(f"trained in {run['wall_s']:.1f} s ({run['steps_per_s']:.0f} steps/s); wrote {args.out}/")
    if args.eval_episodes:
        evaluations = [rl.evaluate(result.policy_path, args.env, args.eval_episodes, args.eval_seed, model=args.model)]
        if args.env == "surrogate":
            evaluations.append(rl.evaluate(result.policy_path, "true", args.eval_episodes, args.eval_seed))
        print()
        print(rl.markdown_table(evaluations))
        for ev in evaluations:
            _rl_write_eval(ev, args.out, not args.no_plot)
    return 0


def _rl_eval(args: argparse.Namespace) -> int:
    from servo_pendulum import rl

    if args.env == "true" and args.model is not None:
        raise ValueError("--model applies to --env surrogate only")
    policy = rl.lsvf_policy() if args.policy == "lsvf" else rl.load_policy(args.policy)
    model = args.model
    if args.env == "surrogate" and model is None:
        if policy.model is None:
            raise ValueError("--env surrogate needs --model (the surrogate's .npz): the policy was not trained on one")
        model = Path(policy.model)
        print(f"on the surrogate the policy was trained on: {model}", file=sys.stderr)
    if model is not None and not Path(model).exists():
        raise FileNotFoundError(f"no surrogate model at {model}")
    evaluation = rl.evaluate(policy, args.env, args.episodes, args.seed, model=model, reward=args.reward)
    print(rl.markdown_table([evaluation]))
    if args.out is not None:
        out = args.out
    elif args.policy == "lsvf":
        out = Path("runs/rl/lsvf")
    else:
        out = Path(args.policy) if Path(args.policy).is_dir() else Path(args.policy).parent
    _rl_write_eval(evaluation, out, not args.no_plot)
    return 0


def _rl(args: argparse.Namespace) -> int:
    import gymnasium as gym

    try:
        return _rl_train(args) if args.rl_command == "train" else _rl_eval(args)
    except (ValueError, FileNotFoundError, gym.error.DependencyNotInstalled) as e:
        print(f"servo-pendulum rl {args.rl_command}: error: {e}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "collect":
            return _collect(args)
        if args.command == "train":
            return _train(args)
        if args.command == "sweep":
            return _study(args)
        if args.command == "compare":
            return _compare(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "rl":
            return _rl(args)
        return _presets(args)
    except (ValueError, FileNotFoundError) as e:  # bad parameter, preset, file...
        print(f"servo-pendulum {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
