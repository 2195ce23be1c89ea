"""The ``servo-pendulum`` command line.

    servo-pendulum collect --duration 60 --out runs/paper    # closed-loop data + plot
    servo-pendulum train --out runs/train                     # surrogate: candidates compared, best chosen
    servo-pendulum sweep --out runs/sweep                     # hidden sizes 10..100 (Table 2)
    servo-pendulum compare --model runs/train/model.npz       # surrogate env against true env
    servo-pendulum demo --out runs/demo                       # train, compare, one report
    servo-pendulum identify --data log.csv --input u --output y --dt 0.1 --out runs/id   # logged data
    servo-pendulum presets                                    # parameters with units
    servo-pendulum rl train --env surrogate --model runs/train/model.npz --out runs/rl/a   # RL policy
    servo-pendulum rl eval --policy runs/rl/a --env true      # seeded episodes on the plant

Every subcommand has ``--help``; ``servo-pendulum --version`` prints the version. This module
only maps the arguments (parsed by :mod:`.cli_parser`) onto the configs of
:mod:`.workflow_config` and calls :mod:`.workflow`, which does the work and writes the run folder. ``main(argv)`` returns the exit code, so tests call it directly: 0 done, 1 the work failed, 2 a bad
argument or input (an error is one line on stderr, never a traceback; docs/cli.md has the mapping).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from typing import Any

from .cli_parser import _parser
from .errors import (
    ConfigError,
    ControlDesignError,
    DataError,
    DatasetFormatError,
    EnvStateError,
    ModelFormatError,
    ParameterError,
    TrainingError,
)
from .workflow_config import (
    CalibrateConfig,
    CollectConfig,
    CompareConfig,
    DemoConfig,
    IdentifyConfig,
    RlEvalConfig,
    RlTrainConfig,
    SweepConfig,
    TrainConfig,
)

#: Config fields whose option has another name (``--param``, ``--hp``, repeatable).
_RENAMED = {"params": "param", "hyperparams": "hp"}


def _config(cls, args: argparse.Namespace):
    """``cls`` from the parsed options of its fields' names: ``--no-X`` gives ``X = False``,
    repeated or comma-separated options (lists) become tuples; fields without an option keep
    their default. Adding an option is then one field in the config and one line in the parser."""
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name = _RENAMED.get(f.name, f.name)
        if hasattr(args, f"no_{name}"):
            values[f.name] = not getattr(args, f"no_{name}")
        elif hasattr(args, name):
            value = getattr(args, name)
            values[f.name] = tuple(value) if isinstance(value, list) else value
    return cls(**values)


def collect_config(args: argparse.Namespace) -> CollectConfig:
    return _config(CollectConfig, args)


def train_config(args: argparse.Namespace) -> TrainConfig:
    return _config(TrainConfig, args)


def sweep_config(args: argparse.Namespace) -> SweepConfig:
    return _config(SweepConfig, args)


def compare_config(args: argparse.Namespace) -> CompareConfig:
    return _config(CompareConfig, args)


def demo_config(args: argparse.Namespace) -> DemoConfig:
    return _config(DemoConfig, args)


def identify_config(args: argparse.Namespace) -> IdentifyConfig:
    return _config(IdentifyConfig, args)


def calibrate_config(args: argparse.Namespace) -> CalibrateConfig:
    return _config(CalibrateConfig, args)


def rl_train_config(args: argparse.Namespace) -> RlTrainConfig:
    return _config(RlTrainConfig, args)


def rl_eval_config(args: argparse.Namespace) -> RlEvalConfig:
    return _config(RlEvalConfig, args)


def _collect(args: argparse.Namespace) -> int:
    from . import workflow

    run = workflow.collect_data(collect_config(args))
    for w in run.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(run.summary())
    return 0


def _train(args: argparse.Namespace) -> int:
    from . import workflow

    config = train_config(args)
    if config.rig is not None:
        from .workflow_rig import train_rig

        rig_run = train_rig(config)
        print()
        print(rig_run.table)
        print(f"wall time {rig_run.wall_seconds:.1f} s; wrote {rig_run.out}/ (the surrogate: {rig_run.model_path})")
        return 0
    run = workflow.train_surrogate(config)
    print()
    print(run.table)
    print(f"chosen: {run.chosen} ({run.n_params} parameters); wall time {run.wall_seconds:.1f} s; wrote {run.out}/")
    return 0


def _study(args: argparse.Namespace) -> int:
    from . import workflow

    run = workflow.sweep(sweep_config(args))
    print()
    print(run.table)
    print(f"wall time {run.wall_seconds:.1f} s; wrote {run.out}/")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from . import workflow

    result = workflow.compare_surrogate(compare_config(args))
    print(result.text())
    print(f"wall time {result.wall_seconds:.1f} s; wrote {args.out}/")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from . import workflow

    run = workflow.demo(demo_config(args))
    walls = run.walls
    print()
    print(run.train.table)
    print(run.comparison.text())
    print(
        f"demo wall time {walls['total']:.1f} s (train {walls['train']:.1f} s, compare {walls['compare']:.1f} s); "
        f"wrote {run.out / 'report.md'}"
    )
    return 0


def _identify(args: argparse.Namespace) -> int:
    from . import workflow_identify

    run = workflow_identify.identify_data(identify_config(args))
    print()
    print(workflow_identify.results_table(run.report))
    print(f"wall time {run.wall_seconds:.1f} s; wrote {run.out}/")
    return 0


def _presets(args: argparse.Namespace) -> int:
    from servo_pendulum.plant import PARAMETERS, PRESETS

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


def _calibrate(args: argparse.Namespace) -> int:
    from . import workflow

    print(workflow.calibrate_log(calibrate_config(args)).summary())
    return 0


def _rl(args: argparse.Namespace) -> int:
    from . import workflow

    if args.rl_command == "train":
        workflow.rl_train(rl_train_config(args))
    else:
        workflow.rl_eval(rl_eval_config(args))
    return 0


_COMMANDS = {
    "collect": _collect,
    "train": _train,
    "sweep": _study,
    "compare": _compare,
    "demo": _demo,
    "identify": _identify,
    "calibrate": _calibrate,
    "rl": _rl,
    "presets": _presets,
}

#: Exit codes (docs/cli.md): 0 done, 1 the work failed, 2 the command or its input is wrong
#: (argparse exits 2 for bad arguments itself), 130 interrupted.
EXIT_RUNTIME, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130

# The errors about what the user handed in: options, parameters, data and files. TrainingError
# (training could not run) and EnvStateError (a simulation went somewhere it cannot continue
# from) are failures of the work, exit 1.
_USAGE_ERRORS = (ConfigError, ParameterError, ControlDesignError, DataError, DatasetFormatError, ModelFormatError)


def _named(error: BaseException, name: str) -> bool:
    return any(c.__name__ == name for c in type(error).__mro__)


def _exit_code(error: BaseException) -> int | None:
    """The exit code for ``error``, None for what must propagate (SystemExit and the like)."""
    if isinstance(error, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if _named(error, "PanicException"):  # pyo3's, a BaseException: a bug in the native code
        return EXIT_RUNTIME
    if not isinstance(error, Exception):
        return None
    if isinstance(error, (TrainingError, EnvStateError)):
        return EXIT_RUNTIME
    # A missing extra (Gymnasium's DependencyNotInstalled, an ImportError) is fixed by installing it.
    if isinstance(error, _USAGE_ERRORS + (ImportError,)) or _named(error, "DependencyNotInstalled"):
        return EXIT_USAGE
    # A path that is missing, or a file where a folder belongs (or the reverse), is the user's to
    # fix; any other OS error (no permission, a full disk, a file-size limit) is the run failing.
    if isinstance(error, (FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError)):
        return EXIT_USAGE
    if isinstance(error, OSError):
        return EXIT_RUNTIME
    if isinstance(error, ValueError):  # a ValueError of numpy or the standard library on bad input
        return EXIT_USAGE
    return EXIT_RUNTIME


def _message(error: BaseException) -> str:
    """One line for ``error``."""
    if isinstance(error, KeyboardInterrupt):
        return "interrupted"
    if _named(error, "PanicException"):
        return f"internal error in the native code (please report it): {error}"
    if isinstance(error, OSError) and error.strerror:
        where = f"{error.filename}" + (f" -> {error.filename2}" if error.filename2 else "")
        return f"{error.strerror}: {where}" if error.filename else error.strerror
    if isinstance(error, (ValueError, ImportError, OSError)) or _named(error, "DependencyNotInstalled"):
        text = str(error)
    else:
        text = f"{type(error).__name__}: {error}"
    return " ".join(text.split()) or type(error).__name__


def _skip_plots_without_matplotlib(args: argparse.Namespace, command: str) -> None:
    """Plots are extras: without matplotlib the command does its work and says it left them out."""
    if getattr(args, "no_plot", True):
        return
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print(
            f'servo-pendulum {command}: matplotlib is not installed, plots skipped (pip install "servo-pendulum[plot]")',
            file=sys.stderr,
        )
        args.no_plot = True


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command of ``argv`` and return its exit code: 0 done, 1 the work failed (training,
    writing a file, an internal error), 2 a bad argument, option, input file or missing extra,
    130 interrupted; the error as one line on stderr, never a traceback (set
    ``SERVO_PENDULUM_TRACEBACK=1`` to see one). argparse's own usage errors exit 2 through ``SystemExit``."""
    import os

    parser = _parser()
    args = parser.parse_args(argv)
    command = args.command + (f" {args.rl_command}" if args.command == "rl" else "")
    try:
        _skip_plots_without_matplotlib(args, command)
        return _COMMANDS[args.command](args)
    except BaseException as e:
        code = _exit_code(e)
        if code is None or os.environ.get("SERVO_PENDULUM_TRACEBACK"):
            raise
        print(f"servo-pendulum {command}: error: {_message(e)}", file=sys.stderr)
        return code


if __name__ == "__main__":
    raise SystemExit(main())
