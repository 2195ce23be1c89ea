"""The ``servo-pendulum`` command line.

    servo-pendulum collect --duration 60 --out runs/paper    # closed-loop data + plot
    servo-pendulum presets                                    # parameters with units

Every subcommand has ``--help``. ``main(argv)`` returns the exit code, so tests call it directly.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence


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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="servo-pendulum",
        description=(
            "Simulate the DC-servo-driven inverted pendulum of Sutradhar, Sengupta and Challa and "
            "collect closed-loop identification data (LSVF-stabilised, band-limited white noise on "
            "the motor voltage)."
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
            "voltage. Writes DIR/dataset.npz (see servo_pendulum.identify.Dataset) and "
            "DIR/collect.png (states and voltage against time), and prints a summary."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    c.add_argument("--duration", type=_positive(float), default=60.0, help="length of each episode [s]")
    c.add_argument("--episodes", type=_positive(int), default=1, help="number of episodes, each from rest")
    c.add_argument("--preset", default="paper", help="rig: paper (Table 1) or quanser-ip02")
    c.add_argument("--noise-std", type=float, default=5.0, help="excitation standard deviation [V]")
    c.add_argument("--noise-hold", type=_positive(float), default=0.01, help="hold time of each noise value [s]")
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

    p = sub.add_parser(
        "presets",
        help="list presets and physical parameters with units",
        description="Print every preset's physical parameters, amplifier limit and track limit.",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return parser


def _collect(args: argparse.Namespace) -> int:
    import warnings

    import numpy as np

    from servo_pendulum.identify import FallWarning, collect

    overrides = dict(args.param)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FallWarning)
        data = collect(
            args.duration,
            preset=args.preset,
            dt=args.dt,
            noise_std=args.noise_std,
            noise_hold=args.noise_hold,
            max_voltage=args.max_voltage,
            episodes=args.episodes,
            seed=args.seed,
            **overrides,
        )
    elapsed = time.perf_counter() - start
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    data.save(args.out / "dataset.npz")
    print(f"collected {len(data)} samples ({len(data) * data.dt:.1f} s simulated) in {elapsed * 1e3:.1f} ms")
    print(f"gain K = {np.array2string(np.asarray(data.metadata['gain']), precision=2)} (V = -K s)")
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


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "collect":
            return _collect(args)
        return _presets(args)
    except ValueError as e:  # bad parameter, preset, noise settings...
        print(f"servo-pendulum {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
