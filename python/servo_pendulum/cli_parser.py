"""The ``servo-pendulum`` argument parser, one builder per subcommand. Imports neither the envs,
Gymnasium nor stable-baselines3, so ``--help`` and ``--version`` stay fast."""

from __future__ import annotations

import argparse
from pathlib import Path

from .cli_args import (
    _columns,
    _compare_arguments,
    _curriculum,
    _DefaultsHelp,
    _hyperparam,
    _int_list,
    _lag_pair,
    _member_configs,
    _paper_network_arguments,
    _param,
    _positive,
    _sensor_arguments,
    _trust_pickle_argument,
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

# The defaults of every option: the configs' (one spelling, see workflow_config).
_C, _T, _S, _D, _R, _E = CollectConfig(), TrainConfig(), SweepConfig(), DemoConfig(), RlTrainConfig(), RlEvalConfig()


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
    from servo_pendulum import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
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
    c.add_argument("--preset", default=_C.preset, help="rig: paper (Table 1) or quanser-ip02")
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
    c.add_argument(
        "--rig",
        default=None,
        help='a realistic rig around the plant: "ip02" (Quanser IP02-like encoders, 10 Hz velocity estimator, one '
        "sample of delay, dry friction) or a JSON file of RigConfig keywords (docs/rig.md); the LSVF then acts on "
        "the rig's observation, which is recorded, and the true state is kept apart (Dataset.truth); use --dt 0.002",
    )
    c.add_argument("--dt", type=_positive(float), default=_C.dt, help="sample period [s]")
    c.add_argument(
        "--max-voltage", type=_positive(float), default=None, help="amplifier limit [V] (default: the preset's, 24 V)"
    )
    c.add_argument("--seed", type=int, default=_C.seed, help="noise seed")
    c.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a physical parameter, e.g. --param Bm=0.06 (repeatable; see 'presets')",
    )
    c.add_argument("--out", type=Path, default=_C.out, help="output folder")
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
        default=_T.structure,
        help="auto: train ARX, the paper's network, linear+tansig and its refinement, and keep the best on "
        "closed-loop free-run validation; paper: ARX, the paper's network and its closed-loop refinement "
        "over a horizon curriculum (slower: about 20 s more), keeping the better of the two; linear+tansig or arx: "
        "ARX and the named structure (refined too), keeping the named one",
    )
    t.add_argument("--hidden", type=_positive(int), default=_T.hidden, help="hidden neurons of the networks")
    t.add_argument(
        "--refine-steps",
        type=int,
        default=_T.refine_steps,
        metavar="H",
        help="free-run window of the multi-step refinement [samples]; 0: no refined candidate",
    )
    t.add_argument(
        "--refine-epochs", type=int, default=_T.refine_epochs, help="maximum trainlm epochs of the refinement"
    )
    t.add_argument(
        "--refine-closed-loop",
        action="store_true",
        help="refine on closed-loop windows (LSVF on the predictions, the data's recorded excitation) "
        "instead of open-loop ones (measured voltages)",
    )
    t.add_argument(
        "--recipe",
        choices=["wide", "paper"],
        default=_T.recipe,
        help="training data when --data is not given: wide (collect_wide: random gains, large and held "
        "excitation, uncontrolled falls) or paper (one LSVF episode at --noise-std)",
    )
    t.add_argument("--preset", default=_T.preset, help="rig to collect from: paper (Table 1) or quanser-ip02")
    _sensor_arguments(
        t,
        " (training and validation data only: the test data stays the true state, to judge the surrogate against the plant)",
    )
    t.add_argument("--data", type=Path, default=None, help="training dataset (.npz from 'collect')")
    t.add_argument(
        "--duration",
        type=_positive(float),
        default=None,
        help="seconds of training data to collect (default: 120 wide, 60 paper)",
    )
    t.add_argument("--noise-std", type=float, default=_T.noise_std, help="excitation std [V] of the paper recipe")
    t.add_argument(
        "--seed", type=int, default=_T.seed, help="seed of the collected training data (validation: +500, test: +1000)"
    )
    t.add_argument(
        "--validation",
        type=Path,
        default=None,
        help="validation dataset for the selection (default: collected with the training recipe)",
    )
    t.add_argument(
        "--validation-duration",
        type=_positive(float),
        default=_T.validation_duration,
        help="seconds of validation data to collect",
    )
    t.add_argument(
        "--heldout",
        type=Path,
        default=None,
        help="test dataset for the closed-loop fit (default: the paper recipe at 5 V)",
    )
    t.add_argument(
        "--heldout-duration",
        type=_positive(float),
        default=_T.heldout_duration,
        help="seconds of closed-loop test data to collect",
    )
    _paper_network_arguments(t, "the paper network's ")
    t.add_argument(
        "--rig",
        default=None,
        help='identify a rig from what it measures instead (identify.fit_rig, docs/rig.md): "ip02" or a JSON file '
        "of RigConfig keywords to log a simulated rig (--preset, --duration default 180 s as 3 episodes, --dt "
        'default 0.002, --noise-std); or "log" with --data, a rig log with the commands, observations, excitation '
        "and LSVF gain (its own rig record). Judged in closed loop on held-out records (collected, or --heldout) "
        "beside ARX at the same lags, the datasheet simulator and, for a simulated rig, the ceiling. Writes "
        "DIR/model.npz (use it as ServoPendulumSurrogate-v0 with controller='lsvf'), DIR/models/arx.npz, "
        "DIR/table.md and .json, DIR/validation.png",
    )
    t.add_argument(
        "--members",
        type=_positive(int),
        default=_T.members,
        help="with --rig: models in the ensemble (> 1: "
        "the surrogate env reports their disagreement, info['uncertainty'])",
    )
    t.add_argument(
        "--dt", type=_positive(float), default=None, help="with --rig: sample period of the log [s] (default: 0.002)"
    )
    t.add_argument("--no-plot", action="store_true", help="skip the PNGs (no matplotlib needed)")
    t.add_argument("--out", type=Path, default=_T.out, help="output folder")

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
    t.add_argument("--hidden", type=_int_list, default=list(_S.hidden), help="comma-separated hidden sizes")
    t.add_argument(
        "--data",
        type=Path,
        default=None,
        help="training dataset (.npz from 'collect'); when omitted, --duration seconds are collected",
    )
    t.add_argument(
        "--duration", type=_positive(float), default=_S.duration, help="seconds to collect when --data is not given"
    )
    t.add_argument("--noise-std", type=float, default=_S.noise_std, help="excitation std [V] when collecting")
    t.add_argument("--seed", type=int, default=_S.seed, help="seed of the collected training data")
    t.add_argument(
        "--heldout",
        type=Path,
        default=None,
        help="held-out dataset; when omitted, collected like the training data with seed + 1000",
    )
    t.add_argument(
        "--heldout-duration",
        type=_positive(float),
        default=_S.heldout_duration,
        help="seconds of held-out data to collect",
    )
    _paper_network_arguments(t, "")
    t.add_argument("--no-plot", action="store_true", help="skip the PNGs (no matplotlib needed)")
    t.add_argument("--out", type=Path, default=_S.out, help="output folder")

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
    t.add_argument("--out", type=Path, default=CompareConfig.out, help="output folder")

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
    t.add_argument("--preset", default=_D.preset, help="rig: paper (Table 1) or quanser-ip02")
    _compare_arguments(t, model=False, episodes=_D.episodes)
    t.add_argument("--out", type=Path, default=_D.out, help="output folder")

    _add_identify_parser(sub)
    _add_calibrate_parser(sub)

    p = sub.add_parser(
        "presets",
        help="list presets and physical parameters with units",
        description="Print every preset's physical parameters, amplifier limit and track limit.",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _add_rl_parser(sub)
    return parser


def _add_calibrate_parser(sub) -> None:
    from servo_pendulum.identify.calibrate import STRIDE_S, WINDOW_S

    k = sub.add_parser(
        "calibrate",
        help="fit a preset's physics, friction, delay and encoder zero to a rig log",
        description=(
            "Gray-box calibration (servo_pendulum.identify.calibrate): the preset's identifiable combinations "
            "(drive per volt, damping, friction and the pendulum terms over their inertias), the actuation delay "
            "and the pendulum encoder's zero, fitted to a rig log by Levenberg-Marquardt on the simulation error "
            "over short windows, each from its own estimated start state (multiple shooting). Writes "
            "DIR/calibration.json (the combinations with standard errors, and params and rig that reproduce "
            "them: use them with collect, the envs and the vector env), DIR/report.md and DIR/manifest.json. "
            "Example: servo-pendulum collect --rig ip02 --dt 0.002 --preset quanser-ip02 --out runs/rig, then "
            "servo-pendulum calibrate runs/rig/dataset.npz --out runs/cal."
        ),
        formatter_class=_DefaultsHelp,
    )
    k.add_argument("data", type=Path, help="the rig log: a Dataset .npz (u the commands [V], y the observations)")
    k.add_argument("--preset", default=None, help="the datasheet to start from (default: quanser-ip02)")
    k.add_argument(
        "--rig",
        default=None,
        help='what is known of the rig (its encoders and estimator): "ip02" or a JSON file of RigConfig keywords '
        "(default: the log's own metadata, else ip02)",
    )
    k.add_argument("--window", type=_positive(float), default=None, help=f"window length [s] (default: {WINDOW_S})")
    k.add_argument("--stride", type=_positive(float), default=None, help=f"window spacing [s] (default: {STRIDE_S})")
    k.add_argument("--max-iter", type=_positive(int), default=None, help="LM iterations at most (default: 100)")
    k.add_argument("--out", type=Path, default=CalibrateConfig().out, help="output folder")


def _add_identify_parser(sub) -> None:
    # The recipe's constants, for the help text only (numpy and the compiled module: no Gymnasium).
    from servo_pendulum.identify.fit import CONFIGS, CURRICULUM, MEMBERS, WORKERS

    from .workflow_identify import QUICK

    def stages(curriculum) -> str:
        return ",".join(f"{'full' if h is None else h}:{e}" for h, e in curriculum)

    def kinds(configs) -> str:
        return ",".join(":".join(str(v) for v in c) for c in configs)

    _I = IdentifyConfig()
    t = sub.add_parser(
        "identify",
        help="identify a model from logged input/output data (a CSV file or a Dataset .npz)",
        description=(
            "Identify a NARX ensemble from logged data with servo_pendulum.identify.fit (recipe R3: members of "
            "four capacities trained on the free-run error over a horizon curriculum up to the whole record, an "
            "output bound from the data, median-combined; every choice made from the estimation record alone). "
            "--data is a CSV file with a header row (columns by name or 0-based index; trailing commas, empty "
            "columns and blank lines are ignored) or a Dataset .npz ('servo-pendulum collect'). The optional test "
            "record (--test, or other columns of the same file with --test-input/--test-output) is only scored. "
            "Writes DIR/model.npz (NarxEnsemble.save), DIR/report.md and DIR/report.json (one-step and free-run "
            "RMSE and fit % per output for the ensemble and a least-squares ARX beside it, on each record; the "
            "recipe's choices and why; wall time), DIR/free_run.png (free run against measured, with the "
            "members' 10-90 % band) and DIR/manifest.json. Example (Cascaded Tanks): servo-pendulum identify "
            "--data cascaded_tanks.csv --input uEst --output yEst --test-input uVal --test-output yVal --dt 4 "
            "--out runs/tanks"
        ),
        formatter_class=_DefaultsHelp,
    )
    t.add_argument(
        "--data", type=Path, required=True, help="estimation record: a CSV file with a header row, or a Dataset .npz"
    )
    t.add_argument(
        "--test",
        type=Path,
        default=None,
        help="test record, scored only, never used for a choice (default: none; the --data file when only "
        "--test-input/--test-output are given)",
    )
    t.add_argument(
        "--input",
        type=_columns,
        default=None,
        metavar="COLS",
        help="input columns: comma-separated names from the header, or 0-based indices (required for a CSV "
        "file; default for a Dataset: its u, names from its metadata)",
    )
    t.add_argument(
        "--output",
        type=_columns,
        default=None,
        metavar="COLS",
        help="output columns, as --input (default for a Dataset: its y)",
    )
    t.add_argument(
        "--test-input", type=_columns, default=None, metavar="COLS", help="the test record's inputs (default: --input)"
    )
    t.add_argument(
        "--test-output",
        type=_columns,
        default=None,
        metavar="COLS",
        help="the test record's outputs (default: --output)",
    )
    t.add_argument(
        "--dt",
        type=float,
        default=None,
        metavar="S",
        help="sample period [s], positive (required for a CSV file; default for a Dataset: its dt)",
    )
    t.add_argument("--seed", type=int, default=_I.seed, help="recipe seed: member i is seeded 1000 SEED + i")
    t.add_argument(
        "--members",
        type=_positive(int),
        default=None,
        help=f"seeded members per configuration (default: the recipe's, {MEMBERS})",
    )
    t.add_argument(
        "--configs",
        type=_member_configs,
        default=None,
        metavar="NU:NY:H,...",
        help="member configurations, input lags:output lags:hidden neurons, not capped to the data "
        f"(default: the recipe's, {kinds(CONFIGS)}, lags capped at a tenth of the record)",
    )
    t.add_argument(
        "--curriculum",
        type=_curriculum,
        default=None,
        metavar="H:EPOCHS,...",
        help="refine's stages: free-run horizon [samples] (or 'full', the whole record) and epochs "
        f"(default: the recipe's, {stages(CURRICULUM)})",
    )
    t.add_argument(
        "--workers",
        type=_positive(int),
        default=None,
        help=f"members trained at once; the result does not depend on it (default: {WORKERS})",
    )
    t.add_argument(
        "--quick",
        action="store_true",
        help=f"a shrunken recipe for a first look or a test: {QUICK['members']} members of "
        f"{kinds(QUICK['configs'])}, curriculum {stages(QUICK['curriculum'])} (options given explicitly win)",
    )
    t.add_argument(
        "--arx-lags",
        type=_lag_pair,
        default=None,
        metavar="NU,NY",
        help="input and output lags of the ARX reported beside the ensemble (default: the largest of the "
        "recipe's configurations)",
    )
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--no-plot", action="store_true", help="skip the PNG (no matplotlib needed)")
    t.add_argument("--out", type=Path, default=_I.out, help="output folder")


def _add_rl_parser(sub) -> None:
    from servo_pendulum import rl_envs as rl  # the constants only: no Gymnasium, no SB3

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
            "DIR/policy.zip, DIR/obs_normalization.npz, DIR/progress.csv (timesteps, episodes, mean return and "
            "length of the episodes ended since the previous row, wall time [s]), DIR/sb3/progress.csv "
            "(SB3's losses), DIR/run.json (settings and wall time) and DIR/returns.png; then evaluates the "
            "policy (--eval-episodes seeded episodes) on its training env and, when that was the "
            "surrogate, on the true plant."
        ),
        formatter_class=_DefaultsHelp,
    )
    t.add_argument("--env", choices=rl.KINDS, required=True, help="train on the true plant or on a surrogate")
    t.add_argument(
        "--model",
        type=Path,
        default=None,
        help="surrogate model (.npz from 'servo-pendulum train'); required with --env surrogate",
    )
    t.add_argument("--algo", choices=rl.ALGOS, default=_R.algo, help="stable-baselines3 algorithm")
    t.add_argument(
        "--steps", type=_positive(int), default=_R.steps, help="env steps to train for (all sub-envs together)"
    )
    t.add_argument(
        "--n-envs", type=_positive(int), default=None, help="parallel sub-envs (default: 8 for PPO, 1 for SAC)"
    )
    t.add_argument(
        "--reward",
        choices=["quadratic", "alive"],
        default=_R.reward,
        help="quadratic: 1 - weighted squares of x, theta and V per step, in [0, 1]; alive: 1 per step",
    )
    t.add_argument("--seed", type=int, default=_R.seed, help="seed of SB3 (torch, numpy) and of the sub-envs' starts")
    t.add_argument(
        "--hp",
        type=_hyperparam,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a hyperparameter of the algorithm, e.g. --hp learning_rate=1e-4 (repeatable; "
        "defaults in servo_pendulum.rl.DEFAULT_HYPERPARAMS)",
    )
    t.add_argument("--no-normalize-obs", action="store_true", help="feed the raw observations to the policy")
    t.add_argument(
        "--eval-episodes", type=int, default=_R.eval_episodes, help="seeded evaluation episodes after training; 0: none"
    )
    t.add_argument(
        "--eval-seed", type=int, default=_R.eval_seed, help="seed of the first evaluation episode (episode i: seed + i)"
    )
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--no-plot", action="store_true", help="skip the PNGs (no matplotlib needed)")
    t.add_argument("--out", type=Path, default=_R.out, help="output folder")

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
    e.add_argument(
        "--policy", required=True, metavar="P", help="a folder written by 'rl train', its policy.zip, or 'lsvf'"
    )
    e.add_argument("--env", choices=rl.KINDS, required=True, help="evaluate on the true plant or on a surrogate")
    e.add_argument(
        "--model",
        type=Path,
        default=None,
        help="surrogate model (.npz) for --env surrogate (default: the one the policy was trained on, if any)",
    )
    e.add_argument("--episodes", type=_positive(int), default=_E.episodes, help="number of seeded episodes")
    e.add_argument("--seed", type=int, default=_E.seed, help="seed of the first episode (episode i: seed + i)")
    e.add_argument(
        "--reward",
        choices=["quadratic", "alive"],
        default=None,
        help=f"reward to report (default: the policy's training reward; {rl.DEFAULT_REWARD} for the LSVF)",
    )
    e.add_argument("--no-plot", action="store_true", help="skip the PNG (no matplotlib needed)")
    e.add_argument(
        "--out", type=Path, default=None, help="output folder (default: the policy's folder; runs/rl/lsvf for the LSVF)"
    )
    _trust_pickle_argument(e)
