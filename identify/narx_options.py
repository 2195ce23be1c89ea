"""What :class:`~servo_pendulum.identify.NarxModel` checks and reports around the native
training: trainlm's keyword options (defaults from ``servo_lm::Options``), the conversion of
arrays and episodes, the regressors' rank, and the epoch progress bar."""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError, DataError, TrainingError

#: trainlm's defaults (the toolbox's), from Rust: ``servo_lm::Options::default()``.
TRAINLM_DEFAULTS = _native.TrainlmOptions()
#: The trainlm options :meth:`NarxModel.fit` and :meth:`NarxModel.refine` take as keywords
#: (``epochs`` is their ``max_epochs``), in the order the provenance records them.
TRAINLM_OPTIONS = ("goal", "max_fail", "min_grad", "mu", "mu_dec", "mu_inc", "mu_max", "time", "solver")


#: The network structures ``NarxModel.fit`` offers.
STRUCTURES = ("paper", "linear+tansig")


def with_defaults(given: dict[str, Any]) -> dict[str, Any]:
    """The trainlm keywords given, checked by name, over the defaults."""
    unknown = set(given) - set(TRAINLM_OPTIONS)
    if unknown:
        raise TypeError(f"unknown trainlm option(s) {sorted(unknown)}; known: {sorted(TRAINLM_OPTIONS)}")
    opts = {k: getattr(TRAINLM_DEFAULTS, k) for k in TRAINLM_OPTIONS}
    opts.update(given)
    return opts


def trainlm(opts: dict[str, Any], epochs: int) -> _native.TrainlmOptions:
    """The native options of :func:`with_defaults`' dict and an epoch limit."""
    return _native.TrainlmOptions(
        epochs=limits.integer("max_epochs", epochs),
        goal=limits.real("goal", opts["goal"]),
        max_fail=limits.integer("max_fail", opts["max_fail"]),
        min_grad=limits.real("min_grad", opts["min_grad"]),
        mu=limits.real("mu", opts["mu"]),
        mu_dec=limits.real("mu_dec", opts["mu_dec"]),
        mu_inc=limits.real("mu_inc", opts["mu_inc"]),
        mu_max=limits.real("mu_max", opts["mu_max"]),
        time=limits.real("time", opts["time"]),
        solver=str(opts["solver"]),
    )


def recorded(opts: dict[str, Any]) -> dict[str, Any]:
    """The trainlm options as the provenance records them (numbers as floats)."""
    return {k: (v if isinstance(v, str) else float(v)) for k, v in opts.items()}


def sample_period(dt, metadata: dict[str, Any] | None) -> dict[str, Any]:
    """The provenance's ``"dataset"`` record: ``metadata`` with the sample period ``dt`` [s] when
    given (a positive finite number, else :class:`ConfigError` naming ``dt``)."""
    record = dict(metadata or {})
    if dt is None:
        return record
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise ConfigError(f"dt must be a positive sample period in seconds, got {dt!r}", "dt") from None
    if not (np.isfinite(value) and value > 0):
        raise ConfigError(f"dt must be a positive, finite sample period in seconds, got {dt!r}", "dt")
    if "dt" in record and float(record["dt"]) != value:
        raise ConfigError(f"dt={value} disagrees with the metadata's dt={record['dt']}", "dt")
    record["dt"] = value
    return record


def _signal(name: str, a, cols: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DataError(f"{name} must have shape (T,) or (T, n), got {arr.shape}", name)
    if cols is not None and arr.shape[1] != cols:
        raise DataError(f"{name} must have {cols} column(s), got shape {arr.shape}", name)
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name} contains NaN or infinite values", name)
    return np.ascontiguousarray(arr)


def _batch(name: str, a, cols: int, *, rollouts: int | None = None, min_rows: int = 0) -> np.ndarray:
    """``a`` as a C-contiguous float64 (B, T, cols) array, checked; (B, T) is taken as (B, T, 1)
    when ``cols`` is 1."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 2 and cols == 1:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        shapes = "(B, T, n)" + (" or (B, T)" if cols == 1 else "")
        raise DataError(f"{name} must have shape {shapes} (rollouts, samples, channels), got {arr.shape}", name)
    if arr.shape[2] != cols:
        raise DataError(f"{name} must have {cols} channel(s) (last axis), got shape {arr.shape}", name)
    if rollouts is not None and arr.shape[0] != rollouts:
        raise DataError(
            f"{name} has {arr.shape[0]} rollouts (first axis) but the inputs have {rollouts}, got shape {arr.shape}",
            name,
        )
    if arr.shape[1] < min_rows:
        raise DataError(
            f"{name} needs at least {min_rows} rows per rollout (the largest lag), got shape {arr.shape}", name
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        b, t, _ = np.argwhere(bad)[0]
        raise DataError(f"{name} contains NaN or infinite values (first at rollout {b}, sample {t})", name)
    return np.ascontiguousarray(arr)


def _split_episodes(u: np.ndarray, y: np.ndarray, episode) -> list[tuple[np.ndarray, np.ndarray]]:
    if episode is None:
        return [(u, y)]
    episode = np.asarray(episode)
    if episode.shape != (len(u),):
        raise DataError(f"episode must have shape ({len(u)},), got {episode.shape}", "episode")
    cuts = np.flatnonzero(np.diff(episode)) + 1
    edges = [0, *cuts.tolist(), len(u)]
    return [(u[a:b], y[a:b]) for a, b in zip(edges[:-1], edges[1:])]


class _ProgressBar:
    """Epoch progress on stderr (tqdm when installed)."""

    def __init__(self, total: int, desc: str) -> None:
        try:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=total, desc=desc, unit="epoch", file=sys.stderr, dynamic_ncols=True)
        except ImportError:
            self._bar = None
        self._last = 0

    def __call__(self, epoch, perf, vperf, mu, gradient, val_fail):
        text = f"perf={perf:.3e} vperf={vperf:.3e} mu={mu:.0e} grad={gradient:.2e} fail={val_fail}"
        if self._bar is not None:
            self._bar.update(epoch - self._last)
            self._bar.set_postfix_str(text, refresh=False)
        else:
            print(f"\repoch {epoch} {text}", end="", file=sys.stderr, flush=True)
        self._last = epoch
        return True

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        else:
            print(file=sys.stderr)


def _mark_interrupted(training: dict[str, Any]) -> None:
    """Name a stop by Ctrl-C (or a progress callback returning False) in the training record."""
    if training["interrupted"]:
        training["stop_reason"] = "interrupted"
        training["message"] = "Interrupted (Ctrl-C): the best model so far was kept."


def _progress(progress, total: int, desc: str):
    """``(bar to close or None, callback or None)`` for a ``progress`` argument."""
    if progress is True:
        bar = _ProgressBar(total, desc)
        return bar, bar
    return None, (progress if callable(progress) else None)


class NoValidationWarning(RuntimeWarning):
    """A refinement asked for validation windows (``validation_fraction > 0``) but got none, so
    trainlm's validation stop was off: it ran to its epoch limit or another stop."""


def output_bound_arrays(bound, n_outputs: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` [output units], each a number or one per output, as two (n_outputs,) arrays;
    a :class:`~servo_pendulum.errors.ConfigError` (field ``bound``) unless finite with lo < hi."""
    try:
        lo, hi = (np.broadcast_to(np.asarray(b, dtype=np.float64), (n_outputs,)).copy() for b in bound)
    except (TypeError, ValueError) as e:
        raise ConfigError(
            f"bound must be (lo, hi), numbers or one per output ({n_outputs}), got {bound!r}", "bound"
        ) from e
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ConfigError(f"bound must be finite (lo, hi) with lo < hi, got {bound!r}", "bound")
    return lo, hi


#: ``horizon="full"``: one window per episode over all of it.
FULL = "full"


def curriculum(horizon, max_epochs) -> list[tuple[int | str, int]]:
    """``(horizon, max_epochs)`` per stage of :meth:`NarxModel.refine`: ``horizon`` one count,
    ``"full"``, or an increasing sequence of counts ending, optionally, with ``"full"``;
    ``max_epochs`` one count for every stage or one per stage."""
    seq = isinstance(horizon, Iterable) and not isinstance(horizon, (str, bytes))
    stages = list(horizon) if seq else [horizon]
    counts = stages[:-1] if stages and stages[-1] == FULL else stages
    if (
        not stages
        or any(isinstance(h, str) or not limits.whole(h) or h < 1 for h in counts)
        or counts != sorted(counts)
    ):
        raise ConfigError(
            'horizon must be a positive integer, "full", or an increasing sequence of integers '
            f'(optionally ending with "full"), got {horizon!r}',
            "horizon",
        )
    if isinstance(max_epochs, Iterable) and not isinstance(max_epochs, (str, bytes)):
        epochs = list(max_epochs)
        if len(epochs) != len(stages):
            raise ConfigError(
                f"max_epochs must be one count or one per horizon stage ({len(stages)}), got {max_epochs!r}",
                "max_epochs",
            )
    else:
        epochs = [max_epochs] * len(stages)
    for e in epochs:
        if not limits.whole(e) or e < 0:
            raise ConfigError(f"max_epochs must be non-negative integers, got {max_epochs!r}", "max_epochs")
    return [(h if h == FULL else int(h), int(e)) for h, e in zip(stages, epochs)]


def validation_record(windows: list[int], validation_fraction: float, horizon, *, stacklevel: int = 3):
    """What ``provenance["refinement"]["validation"]`` records: the number of validation windows,
    or ``"off"``; warns (:class:`NoValidationWarning`) when validation was asked for and none was
    left (every episode too short to hold out its tail)."""
    if windows[1] > 0:
        return int(windows[1])
    if validation_fraction > 0:
        warnings.warn(
            f"refine(horizon={horizon!r}) has windows {list(windows)} (training, validation): "
            f"validation_fraction={validation_fraction:g} left no validation window (no episode has room for "
            "a held-out tail), so the validation stop is off and the last epochs may overfit. Use longer "
            "episodes, or pass validation_fraction=0 to train without validation on purpose.",
            NoValidationWarning,
            stacklevel=stacklevel,
        )
    return "off"


def diverging_start(error: BaseException, horizon, earlier: Sequence = ()) -> TrainingError:
    """The :class:`TrainingError` (field ``horizon``) of a refinement whose starting model's free
    run is not finite over the windows, saying what to do; ``earlier``: the curriculum's stages
    already run."""
    if horizon == FULL:
        short = [10, 50]
    else:
        short = [h for h in (10, 50) if h < horizon] or ([max(1, horizon // 4)] if horizon > 1 else [])
    if earlier:
        first = (
            f"The curriculum's earlier stages (horizons {list(earlier)}) did not bring it there: give them "
            "more epochs (max_epochs one per stage, e.g. 20 for each short stage) or add intermediate "
            "horizons, or start"
        )
    elif short:
        first = f"Refine with a curriculum of shorter horizons first, e.g. horizon={(*short, horizon)!r}, or start"
    else:
        first = "Start"
    over = "whole episodes" if horizon == FULL else f"windows of {horizon} steps"
    return TrainingError(
        f"{error}: the starting model's free run over {over} overflows. {first} "
        "from ARX (NarxModel.fit(..., structure='linear+tansig'), which begins at least squares; "
        "ArxModel.fit for ARX alone).",
        "horizon",
    )


class RedundantRegressorWarning(UserWarning):
    """The regressor matrix is numerically rank-deficient: some lags add no information."""


#: Singular values of the range-scaled regressor matrix (with a bias column) below this fraction
#: of the largest count as zero. Measured: this plant's noise-free closed-loop data with lags 2
#: give ratios of 1e-13..1e-6 (three or four of them), lags 1 0.03..0.08, and 1e-3 relative
#: noise on the states 2e-4; the Cascaded Tanks estimation record (one noisy output, 1019 rows)
#: gives 1.2e-5 at lags 5/5 and a floor of 3e-6..5e-6 at lags 8-15, where ARX's free run on a
#: hold-out of that record still improves with the lags (0.80 V at lags 4, 0.74 V at 8). A
#: ratio of 1e-6 is a direction resolved to about 20 bits of the range: an (almost) exact
#: dependence, not a measurement's noise.
RANK_TOLERANCE = 1e-6


#: Rows of the regressor matrix reduced per QR in :func:`_triangular_factor`.
_QR_ROWS = 256


def _triangular_factor(x: np.ndarray) -> np.ndarray:
    """``R`` of ``x = Q R`` (n x n for x with n columns, fewer rows if x has fewer), which has
    x's singular values and right singular vectors. Reduced a few hundred rows at a time: one
    LAPACK call on the whole tall matrix wakes OpenBLAS's threads, which then spin for about
    0.1 s after it returns, taking a core from the training that follows (measured: 7-10 % of a
    hidden-10 fit on this 2-core machine); calls this small run on the calling thread."""
    n = x.shape[1]
    if len(x) <= _QR_ROWS + n:
        return x
    # mode="r" returns the array R alone (numpy's stubs type every mode as the QR pair).
    r: np.ndarray = np.linalg.qr(x[:_QR_ROWS], mode="r")  # type: ignore[assignment]
    for start in range(_QR_ROWS, len(x), _QR_ROWS):
        r = np.linalg.qr(np.vstack([r, x[start : start + _QR_ROWS]]), mode="r")  # type: ignore[assignment]
    return r


def check_regressor_rank(episodes, input_lags: int, output_lags: list[int], *, stacklevel: int = 3) -> int:
    """Warn (:class:`RedundantRegressorWarning`) when the pooled regressor matrix is rank-deficient.

    Returns the number of near-zero singular values (0 when the regressors are independent). The
    advice depends on the case: several outputs fed back with lags above 1 look like a noise-free
    full state (``y(k-1)`` a function of ``y(k-2)``, ``u(k-2)``); otherwise the lags exceed what
    the data resolve, in the delayed inputs or outputs, whichever the near-null directions lie on.
    """
    from .arx import regressor_matrix

    lag = max([input_lags, *output_lags])
    parts = [regressor_matrix(u, y, input_lags, output_lags)[0] for u, y in episodes if len(u) > lag]
    if not parts:
        return 0
    x = np.vstack(parts)
    if x.shape[1] == 0:
        return 0
    lo, hi = x.min(axis=0), x.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    scaled = np.hstack([2.0 * (x - lo) / span - 1.0, np.ones((len(x), 1))])
    _, sv, vt = np.linalg.svd(_triangular_factor(scaled), full_matrices=False)
    null = sv < RANK_TOLERANCE * sv[0]
    small = int(np.sum(null))
    if small:
        n_u = input_lags * (episodes[0][0].shape[1] if np.ndim(episodes[0][0]) == 2 else 1)
        weight = vt[null] ** 2
        on_inputs = float(weight[:, :n_u].sum() / weight[:, :-1].sum()) if weight[:, :-1].sum() > 0 else 0.0
        found = (
            f"the regressor matrix (input_lags={input_lags}, output_lags={output_lags}, {len(x)} rows) has "
            f"{small} singular value(s) below {RANK_TOLERANCE:g} of the largest (smallest ratio "
            f"{sv[-1] / sv[0]:.1e}): some delayed values are (nearly) exact functions of the others, which "
            "leaves the network unconstrained in those directions and its free run prone to diverge. "
        )
        if len(output_lags) > 1 and max(output_lags) > 1 and on_inputs < 0.5:
            advice = "With full-state, noise-free outputs use output_lags=1, or train on noisy measurements."
        else:
            where = "delayed inputs" if on_inputs >= 0.5 else "delayed outputs"
            advice = (
                f"Those directions lie mostly on the {where} ({on_inputs:.0%} on the inputs): the lags exceed "
                "what the data resolve. Use fewer lags, or longer and richer excitation (more samples, a "
                "wider band)."
            )
        warnings.warn(found + advice, RedundantRegressorWarning, stacklevel=stacklevel)
    return small


def closed_loop_controls(
    w, gain, max_voltage, u, y, episode, n_episodes: int, n_inputs: int, n_outputs: int
) -> list[Any]:
    """Per episode, what a closed-loop refinement window runs with: ``(K (n_u, n_y), max_voltage
    [V], w piece)`` when the excitation ``w`` is given (``gain`` (n_y,), (n_u, n_y), or one row per
    episode), else None (open loop); every argument checked and named."""
    controls: list[Any] = [None] * n_episodes
    if w is not None:
        w = _signal("w", w, n_inputs)
        if len(w) != len(u):
            raise DataError(f"w must have one row per sample ({len(u)}), got {len(w)}", "w")
        if gain is None:
            raise ConfigError("closed-loop refinement (w given) needs the controller gain", "gain")
        k = np.asarray(gain, dtype=np.float64)
        if k.ndim == 1:
            k = k[None, :]
        if k.shape == (n_inputs, n_outputs):
            gains = [k] * n_episodes
        elif k.shape == (n_episodes, n_outputs) and n_inputs == 1:
            gains = [row[None, :] for row in k]
        else:
            raise DataError(
                f"gain must have shape ({n_outputs},), ({n_inputs}, {n_outputs}) or "
                f"({n_episodes}, {n_outputs}) (one per episode), got {np.shape(gain)}",
                "gain",
            )
        if not np.all(np.isfinite(k)):
            raise DataError("gain contains NaN or infinite values", "gain")
        if not limits.real("max_voltage", max_voltage) > 0:
            raise ConfigError(f"max_voltage must be a positive number of volts, got {max_voltage}", "max_voltage")
        w_pieces = [pw for pw, _ in _split_episodes(w, y, episode)]
        controls = [(np.ascontiguousarray(g), float(max_voltage), pw) for g, pw in zip(gains, w_pieces)]
    elif gain is not None:
        raise ConfigError("gain was given without w: closed-loop refinement needs the excitation w too", "w")
    return controls


def check_fit_options(
    n_out: int, input_lags, output_lags, hidden, structure: str, increment, max_epochs, seed
) -> list[int]:
    """``NarxModel.fit``'s structural options checked, each a ConfigError naming it; returns the
    output lags as one count per output."""
    # One count for all outputs or one per output (isinstance rather than np.isscalar, whose
    # TypeGuard retypes an int as numpy's scalar union).
    if isinstance(output_lags, Iterable) and not isinstance(output_lags, (str, bytes)):
        lags = [limits.integer("output_lags", v) for v in output_lags]
    else:
        lags = [limits.integer("output_lags", output_lags)] * n_out
    if len(lags) != n_out:
        raise ConfigError(
            f"output_lags must be one count or {n_out} counts (one per output), got {output_lags!r}", "output_lags"
        )
    for name, v in [("input_lags", input_lags), *[(f"output_lags[{i}]", v) for i, v in enumerate(lags)]]:
        if not limits.whole(v) or v < 0:
            raise ConfigError(f"{name} must be a non-negative integer, got {v}", name.partition("[")[0])
    if input_lags == 0 and not any(lags):
        # No delayed value at all: the network would have no regressor (found by tests/test_fuzz.py).
        raise ConfigError("input_lags and output_lags are all 0: the model would have no regressor", "input_lags")
    if structure not in STRUCTURES:
        raise ConfigError(f"structure must be one of {STRUCTURES}, got {structure!r}", "structure")
    least_hidden = 0 if structure == "linear+tansig" else 1
    if not limits.whole(hidden) or hidden < least_hidden:
        what = "a non-negative" if least_hidden == 0 else "a positive"
        raise ConfigError(f"hidden must be {what} integer for structure {structure!r}, got {hidden}", "hidden")
    if increment and min(lags, default=0) < 1:
        raise ConfigError(f"increment=True needs every output fed back (all output_lags >= 1), got {lags}", "increment")
    if not limits.whole(max_epochs) or max_epochs < 0:
        raise ConfigError(f"max_epochs must be a non-negative integer, got {max_epochs}", "max_epochs")
    if not limits.whole(seed) or not (0 <= seed < 2**64):
        raise ConfigError(f"seed must be an integer in [0, 2**64), got {seed}", "seed")
    return lags


def fit_memory_bytes(n_samples: int, n_regressors: int, hidden: int, n_out: int, linear: bool, workers: int) -> int:
    """What ``NarxModel.fit`` allocates [bytes], as servo-narx and servo-lm do (exact Python
    integers, so no size wraps): the normal equations (p x p for p weights: the sum, its scaled
    copy, the damped copy and its factor), each worker's sufficient statistics (packed
    hidden-pair products ``S(S+1)/2`` by the regressor pairs) of each piece of the samples
    (``n_pieces`` in ``rust/narx/src/problem.rs``), each worker's columns (those products for a
    block of samples) and the regressor, target and activation arrays."""
    r, s, o = n_regressors, hidden, n_out
    p = s * (r + 1) + o * (s + 1 + (r if linear else 0))
    ps, px, ph, width = s * (s + 1) // 2, (r + 1) * (r + 2) // 2, s * (r + 1), s + 1 + (r if linear else 0)
    block = min(max((1 << 20) // max(ps, 1), 256), 4096)
    most = max(-(-n_samples // 512), 1)
    pieces = min(max(workers, 1), most) if 8 * ps * px > (4 << 20) else min(8, most)
    sums = ps * px + ph * width + width * width + p
    columns = block * (ps + px + ph + width)
    data = n_samples * (r + 2 * o + s)
    return 8 * (4 * p * p + pieces * sums + min(max(workers, 1), pieces) * columns + data)


def check_fit_memory(n_samples: int, n_regressors: int, hidden: int, n_out: int, linear: bool, threads: int) -> None:
    """Refuse a fit beyond the memory budget (:mod:`servo_pendulum.limits`), naming ``hidden``."""
    workers = threads if threads > 0 else (os.cpu_count() or 1)
    need = fit_memory_bytes(n_samples, n_regressors, hidden, n_out, linear, workers)
    p = hidden * (n_regressors + 1) + n_out * (hidden + 1 + (n_regressors if linear else 0))

    def count(n: int) -> str:  # a hidden=10**300 would print 300 digits
        return str(n) if n < 10**12 else f"~1e{len(str(n)) - 1}"

    limits.check_memory(
        "hidden",
        need,
        f"{count(p)} weights: {count(p)}x{count(p)} normal equations and {workers} worker(s)' products of "
        f"{count(hidden)} hidden neurons, {n_samples} samples",
    )


#: Windows per Jacobian block in servo-narx's refine (``RefineProblem::windows_per_block``).
REFINE_WINDOWS_PER_BLOCK = 8


def refine_memory_bytes(
    n_params: int, n_outputs: int, n_inputs: int, max_lag: int, span: int, windows: int, workers: int
) -> int:
    """What ``NarxModel.refine`` allocates [bytes], as servo-narx does: the normal equations (p x p,
    the sum and the LM's three copies) and per worker its own p x p sum, the forward sensitivities
    of one window (``(max_lag + span) (n_y + n_u)`` rows of p) and a block of Jacobian rows
    (``REFINE_WINDOWS_PER_BLOCK`` of the ``windows`` windows of ``span`` steps, ``n_y`` rows each)."""
    p = n_params
    block = min(REFINE_WINDOWS_PER_BLOCK, max(windows, 1)) * span * n_outputs * p
    per_worker = p * p + (max_lag + span) * (n_outputs + n_inputs) * p + block
    return 8 * (4 * p * p + workers * per_worker)


def check_refine_memory(
    n_params: int, n_outputs: int, n_inputs: int, max_lag: int, span: int, windows: int, threads: int, horizon: object
) -> None:
    """Refuse a refine beyond the memory budget (:mod:`servo_pendulum.limits`), naming ``horizon``
    (the window length is what grows it: a ``"full"`` window is a whole episode)."""
    workers = threads if threads > 0 else (os.cpu_count() or 1)
    need = refine_memory_bytes(n_params, n_outputs, n_inputs, max_lag, span, windows, workers)
    limits.check_memory(
        "horizon",
        need,
        f"windows of {span} steps (horizon={horizon!r}) of a {n_params}-weight model's forward sensitivities, "
        f"{workers} worker(s)",
    )


def shared_gain(gain, max_voltage, n_inputs: int, n_outputs: int) -> np.ndarray:
    """The closed-loop free runs' gain K as a C-contiguous (n_u, n_y) array, checked with the
    saturation ``max_voltage`` [V] (>= 0, may be inf): a DataError or ConfigError naming it."""
    k = np.atleast_2d(np.asarray(gain, dtype=np.float64))
    if k.shape != (n_inputs, n_outputs):
        raise DataError(
            f"gain must have shape ({n_outputs},) or ({n_inputs}, {n_outputs}), got {np.shape(gain)}", "gain"
        )
    if not np.all(np.isfinite(k)):
        raise DataError("gain contains NaN or infinite values", "gain")
    max_voltage = limits.real("max_voltage", max_voltage)
    if np.isnan(max_voltage) or max_voltage < 0:
        raise ConfigError(f"max_voltage must be >= 0 (may be inf), got {max_voltage}", "max_voltage")
    return np.ascontiguousarray(k)
