"""NARX networks as MATLAB's ``narxnet`` builds them, trained by ``trainlm`` (both in Rust).

``y(k) = f(u(k-1..k-nu), y(k-1..k-ny))`` with ``f`` one tansig hidden layer and linear outputs,
inputs and outputs mapped to [-1, 1] by ``mapminmax``, weights initialised by Nguyen-Widrow.
Training is series-parallel (measured past outputs are inputs); prediction is one-step,
free run (the model's own outputs fed back), k-step-ahead, or closed loop with the LSVF acting
on the model's predicted states.

Beyond the paper: ``structure="linear+tansig"`` adds a linear term over the same regressors in
parallel with the tansig layer (as MATLAB's ``nlarx`` sigmoid networks have), started from the
least-squares ARX fit, so training can only improve on ARX; ``increment=True`` predicts
``y(k) - y(k-1)``; :meth:`NarxModel.refine` retrains on the free-run error over windows of H
steps (open loop, or closed loop with the LSVF), which is what a learned-model environment needs.

Model file format (``.npz``): ``format`` = ``"servo-pendulum-narx"``, ``format_version``,
``weights`` (flat, layout in ``rust/narx/src/network.rs``), ``input_lags``, ``output_lags``,
``n_inputs``, ``hidden``, ``input_min``/``input_max``/``output_min``/``output_max`` (mapminmax
settings), the training record ``history_*``, and ``provenance``: a JSON string with the
dataset's metadata (with its sample period ``dt`` [s] when fitted on a Dataset), the training options,
stop reason and best epoch. Version 2 adds the
booleans ``linear`` and ``increment``; a paper network (neither) is still written as version 1,
so earlier releases read it. This release reads both.

Every file also holds ``checksum``: ``"sha256:"`` and the hex SHA-256 over the other arrays in
sorted name order, each as its name, ``dtype.str``, shape, data length and data (C order)
(:func:`servo_pendulum.identify._files.checksum`). :meth:`NarxModel.load` refuses a file whose
arrays do not match it; a file without one (written before it existed) still loads. Readers that
do not know the field ignore it, so the format version did not change. Either way every array's
dtype, shape, finiteness and range and the constraints between them (``*_min <= *_max``, lags
and sizes consistent with the weights' count) are checked before use, and the arrays' declared
total size against ``max_bytes`` (2 GiB by default) before any is read.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError, DataError, TrainingError

from . import narx_format

# The file format's names, importable from here as before the format had a module of its own.
from .narx_format import FORMAT_NAME, FORMAT_VERSION, READS_VERSIONS, ModelFormatError  # noqa: F401
from .narx_options import (  # noqa: F401 (RANK_TOLERANCE, check_regressor_rank: importable from here as before)
    FULL,
    RANK_TOLERANCE,
    STRUCTURES,
    NoValidationWarning,
    RedundantRegressorWarning,
    _batch,
    _mark_interrupted,
    _progress,
    _signal,
    _split_episodes,
    check_fit_memory,
    check_fit_options,
    check_refine_memory,
    check_regressor_rank,
    closed_loop_controls,
    curriculum,
    diverging_start,
    output_bound_arrays,
    recorded,
    sample_period,
    shared_gain,
    trainlm,
    validation_record,
    with_defaults,
)

#: The Rust defaults of training and refinement (``servo_narx::FitOptions``, ``RefineOptions``).
_FIT = _native.FitOptions()
_REFINE = _native.RefineOptions()


def _sources(input_lags: int, output_lags: list[int], n_inputs: int) -> list[tuple[str, int, int]]:
    """Each regressor as ``(kind "u"/"y", delay, channel)``, in the toolbox's order."""
    out = [("u", d, c) for d in range(1, input_lags + 1) for c in range(n_inputs)]
    for d in range(1, max(output_lags, default=0) + 1):
        out += [("y", d, c) for c, n in enumerate(output_lags) if n >= d]
    return out


class NarxModel:
    """A trained NARX network. Create with :meth:`fit` or :meth:`load`.

    Attributes: ``history`` (per-epoch arrays ``epoch``, ``perf``, ``vperf``, ``tperf``, ``mu``,
    ``gradient``, ``val_fail``), ``best_epoch``, ``stop_reason`` (``"validation"``, ``"min_grad"``,
    ``"mu_max"``, ``"epochs"``, ``"goal"``, ``"time"``, ``"interrupted"``), ``n_params``,
    ``input_lags``, ``output_lags``, ``hidden``, ``max_lag``, ``structure`` (``"paper"`` or
    ``"linear+tansig"``), ``linear``, ``increment``, ``regressor_sources``, ``provenance`` (with
    ``"refinement"`` after :meth:`refine`).
    """

    def __init__(self, net: _native.NarxNet, training: dict[str, Any], provenance: dict[str, Any]) -> None:
        self._net = net
        self.history = {k: np.asarray(v) for k, v in training.get("history", {}).items()}
        self.best_epoch = int(training.get("best_epoch", 0))
        self.stop_reason = str(training.get("stop_reason", "unknown"))
        self.message = str(training.get("message", ""))
        self.counts = list(training.get("counts", []))
        self.test_indices = np.asarray(training.get("test_indices", []), dtype=np.int64)
        self.validation_indices = np.asarray(training.get("validation_indices", []), dtype=np.int64)
        self.provenance = provenance

    # Training ---------------------------------------------------------------------------------

    @classmethod
    def fit(
        cls,
        u,
        y,
        *,
        input_lags: int = _FIT.input_lags,
        output_lags: int | list[int] = _FIT.output_lags[0],
        hidden: int = _FIT.hidden,
        seed: int = _FIT.seed,
        division: str = _FIT.division,
        normalization: str = _FIT.normalization,
        max_epochs: int = _FIT.train.epochs,
        progress: bool | Callable[..., Any] = False,
        episode=None,
        ratios: tuple[float, float, float] = tuple(_FIT.ratios),  # type: ignore[assignment]
        threads: int = 0,
        metadata: dict[str, Any] | None = None,
        structure: str = _FIT.structure,
        increment: bool = _FIT.increment,
        dt: float | None = None,
        **trainlm_options: Any,
    ) -> NarxModel:
        """Train by series-parallel Levenberg-Marquardt (trainlm), in Rust with the GIL released.

        ``u`` (T, n_u) inputs and ``y`` (T, n_y) outputs, one row per sample (``u[k]`` held over
        the period starting at ``y[k]``); ``episode`` (T,) marks episode boundaries, which no
        regressor crosses. ``output_lags`` is one count for all outputs or one per output.
        ``division``: ``"random"`` (narxnet's ``dividerand``, 70/15/15), ``"block"``
        (contiguous, ``divideblock``) or ``"none"``. ``normalization``: ``"none"`` (errors in
        target units, the toolbox default) or ``"standard"`` (mapminmax units).
        ``trainlm_options``: ``goal``, ``max_fail``, ``min_grad``, ``mu``, ``mu_dec``, ``mu_inc``,
        ``mu_max``, ``time`` [s], ``solver`` (``"cholesky"`` or ``"qr"``); their defaults are the
        toolbox's, ``_native.TrainlmOptions()`` (``servo_lm::Options::default()``).
        Every default here is ``_native.FitOptions()``'s (``servo_narx::FitOptions``).

        ``structure``: ``"paper"`` (narxnet's) or ``"linear+tansig"`` (a linear term in parallel,
        started at the least-squares ARX fit; ``hidden=0`` is then exactly ARX). ``increment``:
        predict ``y(k) - y(k-1)`` (every output must be fed back). ``dt``: the sample period [s],
        recorded as ``provenance["dataset"]["dt"]`` (a surrogate env steps at it).

        A :class:`RedundantRegressorWarning` is raised when the regressor matrix is numerically
        rank-deficient (with noise-free full-state outputs, lags of 2 make ``y(k-1)`` a function
        of ``y(k-2)`` and ``u(k-2)``): nothing then constrains the network in those directions,
        and its free run tends to diverge. Its advice fits the case: ``output_lags=1`` or noisy
        measurements for a full state, else fewer lags or richer excitation.

        ``progress=True`` shows a bar (epoch, perf, vperf, mu); a callable is called as
        ``progress(epoch, perf, vperf, mu, gradient, val_fail)`` and may return False to stop.
        Ctrl-C stops training cleanly: the best model so far is returned with
        ``stop_reason == "interrupted"``.
        """
        opts = with_defaults(trainlm_options)
        dataset = sample_period(dt, metadata)
        u = _signal("u", u)
        y = _signal("y", y)
        if len(u) != len(y):
            raise DataError(f"u and y must have the same number of samples, got {len(u)} and {len(y)}", "y")
        n_out = y.shape[1]
        lags = check_fit_options(n_out, input_lags, output_lags, hidden, structure, increment, max_epochs, seed)
        episodes = _split_episodes(u, y, episode)
        max_lag = max([int(input_lags), *lags])
        if all(len(eu) <= max_lag for eu, _ in episodes):
            raise DataError(
                f"the largest lag ({max_lag}) is not shorter than the data (longest episode {max(len(eu) for eu, _ in episodes)} samples)",
                "u",
            )
        check_regressor_rank(episodes, int(input_lags), lags)
        threads = limits.threads(threads)
        n_regressors = int(input_lags) * u.shape[1] + sum(lags)
        check_fit_memory(len(u), n_regressors, int(hidden), n_out, structure == "linear+tansig", threads)

        options = _native.FitOptions(
            input_lags=int(input_lags),
            output_lags=lags,
            hidden=int(hidden),
            seed=int(seed),
            division=division,
            ratios=[float(r) for r in ratios],
            normalization=normalization,
            structure=structure,
            increment=bool(increment),
            train=trainlm(opts, max_epochs),
            threads=int(threads),
        )
        bar, callback = _progress(progress, int(max_epochs), f"trainlm {hidden} hidden")
        try:
            net, training = _native.NarxNet.fit([(eu, ey) for eu, ey in episodes], options, callback)
        finally:
            if bar is not None:
                bar.close()
        _mark_interrupted(training)
        provenance = {
            "dataset": dataset,
            "n_samples": int(len(u)),
            "n_episodes": len(episodes),
            "training": {
                "input_lags": int(input_lags),
                "output_lags": lags,
                "hidden": int(hidden),
                "seed": int(seed),
                "division": division,
                "normalization": normalization,
                "max_epochs": int(max_epochs),
                "structure": structure,
                "increment": bool(increment),
                "ratios": [float(r) for r in ratios],
                **recorded(opts),
            },
            "stop_reason": training["stop_reason"],
            "best_epoch": int(training["best_epoch"]),
            "counts": list(training["counts"]),
        }
        from servo_pendulum import __version__

        provenance["version"] = __version__
        return cls(net, training, provenance)

    @classmethod
    def fit_dataset(cls, dataset, **kwargs) -> NarxModel:
        """:meth:`fit` on a :class:`~servo_pendulum.identify.Dataset`, episodes and metadata included."""
        # The sample period travels with the model: a surrogate env must step at it.
        return cls.fit(
            dataset.u, dataset.y, episode=dataset.episode, metadata=dataset.metadata, dt=dataset.dt, **kwargs
        )

    def refine(
        self,
        u,
        y,
        *,
        horizon: int | str | Sequence[int | str] = _REFINE.horizon,
        episode=None,
        w=None,
        gain=None,
        max_voltage: float = np.inf,
        stride: int = _REFINE.stride,
        validation_fraction: float = _REFINE.validation_fraction,
        holdout: str = _REFINE.holdout,
        regularization: float = _REFINE.regularization,
        seed: int = _REFINE.seed,
        normalization: str = _REFINE.normalization,
        max_epochs: int | Sequence[int] = _REFINE.train.epochs,
        progress: bool | Callable[..., Any] = False,
        threads: int = 0,
        **trainlm_options: Any,
    ) -> NarxModel:
        """A copy of this model retrained by trainlm on the free-run error over windows of ``horizon`` steps.

        Every window starts from measured history and runs ``horizon`` steps on the model's own
        predictions; the errors of all of them are minimised, with the Jacobian by forward
        sensitivities (in Rust, GIL released). Open loop (measured ``u``) by default; with ``w``
        (T, n_u) the excitation and ``gain`` K the windows run closed loop,
        ``u = sat(-K y_hat + w)`` with saturation ``max_voltage`` [V]: the LSVF acts on the
        predictions, as in :meth:`simulate_closed_loop`. ``gain`` is (n_y,) or (n_u, n_y) for all
        episodes, or (n_episodes, n_y) one per episode. Windows start every ``stride`` samples
        (0: ``horizon``, no overlap); ``horizon="full"``: one window per episode over all of it.
        ``validation_fraction`` drives trainlm's validation stop: with ``holdout="windows"`` that
        fraction of the windows (seeded), or, when it rounds to none (one window of the whole
        record, say), the last ``validation_fraction`` of every episode, a held-out stretch run
        free from the measured history before it; ``holdout="tail"`` always the stretch. The
        training windows then tile what is left (a ``"full"`` window stops where the tail starts).
        ``regularization`` r in [0, 1): weight decay as MATLAB's ``performParam.regularization``,
        trainlm minimises ``(1 - r) mse + r msw`` (``msw`` the mean squared weight, in the
        normalised units the network works in); validation stays the plain MSE. ``normalization`` as in :meth:`fit` (default ``"standard"``: every
        state counts alike). ``trainlm_options`` as in :meth:`fit`; ``progress`` and Ctrl-C too.

        ``horizon`` may be an increasing sequence, e.g. ``(5, 20, 50)``: a curriculum, each stage
        (up to ``max_epochs`` epochs, one count or one per stage: ``max_epochs=(20, 20, 300)``)
        starting from the last. A model whose closed loop is far from
        stable has free-run errors and gradients that explode over long windows; short windows
        first bring it to where the long ones can be trained (measured: the paper's network at
        spectral radius 4.6 stays diverged after ``horizon=50`` and reaches 0.978, the plant's
        value, after ``(5, 20, 50)``: ``experiments/curriculum.py``).

        The returned model's ``history`` is the last stage's; ``provenance["refinement"]``
        records the options and each stage's outcome beside the series-parallel training's, with
        ``"validation"`` the number of validation windows or ``"off"`` and ``"holdout"`` the
        hold-out used (``"windows"``, ``"tail"`` or None). Validation asked for
        (``validation_fraction > 0``) but left with no window (episodes too short for a tail)
        raises a :class:`NoValidationWarning`. A start whose free run overflows over the windows
        is a :class:`~servo_pendulum.errors.TrainingError` (field ``"horizon"``) that says what to do.
        """
        stages = curriculum(horizon, max_epochs)
        if len(stages) > 1:
            model = self
            done: list[dict[str, Any]] = []
            for h, epochs in stages:
                try:
                    model = model.refine(
                        u,
                        y,
                        horizon=h,
                        episode=episode,
                        w=w,
                        gain=gain,
                        max_voltage=max_voltage,
                        stride=stride,
                        validation_fraction=validation_fraction,
                        holdout=holdout,
                        regularization=regularization,
                        seed=seed,
                        normalization=normalization,
                        max_epochs=epochs,
                        progress=progress,
                        threads=threads,
                        **trainlm_options,
                    )
                except TrainingError as e:
                    if e.field != "horizon" or not done or e.__cause__ is None:
                        raise
                    raise diverging_start(e.__cause__, h, [s["horizon"] for s in done]) from e.__cause__
                done.append(model.provenance["refinement"])
                if model.stop_reason == "interrupted":
                    break
            model.provenance["refinement"] = {
                **done[-1],
                "horizon": [h for h, _ in stages],
                "max_epochs": [e for _, e in stages],
                "stages": done,
            }
            return model
        horizon, max_epochs = stages[0]
        opts = with_defaults(trainlm_options)
        whole = horizon == FULL
        checks = (("stride", stride, 0), ("max_epochs", max_epochs, 0))
        for name, v, least in ((("horizon", horizon, 1),) if not whole else ()) + checks:
            if not limits.whole(v) or v < least:
                raise ConfigError(f"{name} must be an integer >= {least}, got {v}", name)
        # Converted once here, so a value Rust cannot hold (1e308, a list, None) is a named error.
        if not whole:
            horizon = limits.integer("horizon", horizon, least=1)
        stride, max_epochs = limits.integer("stride", stride), limits.integer("max_epochs", max_epochs)
        seed = limits.integer("seed", seed)
        validation_fraction = limits.real("validation_fraction", validation_fraction)
        regularization = limits.real("regularization", regularization)
        if not (0.0 <= float(validation_fraction) < 1.0):
            raise ConfigError(
                f"validation_fraction must be in [0, 1), got {validation_fraction}", "validation_fraction"
            )
        u = _signal("u", u, self.n_inputs)
        y = _signal("y", y, self.n_outputs)
        if len(u) != len(y):
            raise DataError(f"u and y must have the same number of samples, got {len(u)} and {len(y)}", "y")
        pieces = _split_episodes(u, y, episode)
        controls = closed_loop_controls(w, gain, max_voltage, u, y, episode, len(pieces), self.n_inputs, self.n_outputs)
        if not (np.isfinite(float(regularization)) and 0.0 <= float(regularization) < 1.0):
            raise ConfigError(f"regularization must be in [0, 1), got {regularization}", "regularization")
        if holdout not in ("windows", "tail"):
            raise ConfigError(f'holdout must be "windows" or "tail", got {holdout!r}', "holdout")
        longest = max(len(pu) for pu, _ in pieces)
        n_params = len(self._net.state()["weights"])
        span = longest if whole else min(int(horizon), longest)
        windows = len(pieces) if whole else sum(len(pu) // span + 1 for pu, _ in pieces)  # at most this many
        threads = limits.threads(threads)
        check_refine_memory(n_params, self.n_outputs, self.n_inputs, self.max_lag, span, windows, threads, horizon)
        options = _native.RefineOptions(
            horizon=_REFINE.horizon if whole else int(horizon),
            whole_episodes=whole,
            stride=int(stride),
            validation_fraction=float(validation_fraction),
            holdout=holdout,
            regularization=float(regularization),
            seed=int(seed),
            normalization=normalization,
            train=trainlm(opts, max_epochs),
            threads=threads,
        )
        bar, callback = _progress(progress, int(max_epochs), f"refine H={horizon}")
        try:
            net, training = self._net.refine([(pu, py, c) for (pu, py), c in zip(pieces, controls)], options, callback)
        except TrainingError as e:
            if e.field != "x0":  # x0: the errors at the starting weights are not finite
                raise
            raise diverging_start(e, horizon) from e
        finally:
            if bar is not None:
                bar.close()
        _mark_interrupted(training)
        provenance = json.loads(json.dumps(self.provenance))
        provenance.pop("refinement", None)
        provenance["refinement"] = {
            "horizon": horizon if whole else int(horizon),
            "stride": int(stride),
            "closed_loop": w is not None,
            "validation_fraction": float(validation_fraction),
            "seed": int(seed),
            "normalization": normalization,
            "max_epochs": int(max_epochs),
            "windows": list(training["windows"]),
            "validation": validation_record(training["windows"], float(validation_fraction), horizon),
            "holdout": training["holdout"],
            "regularization": float(regularization),
            "stop_reason": training["stop_reason"],
            "best_epoch": int(training["best_epoch"]),
            "best_perf": float(training["best_perf"]),
            "best_vperf": float(training["best_vperf"]),
            **recorded(opts),
        }
        training.setdefault("counts", self.counts)
        return NarxModel(net, training, provenance)

    def refine_dataset(self, dataset, *, closed_loop: bool = False, **kwargs) -> NarxModel:
        """:meth:`refine` on a :class:`~servo_pendulum.identify.Dataset`; with ``closed_loop``, its
        recorded excitation ``w`` and per-episode LSVF gains drive closed-loop windows."""
        if closed_loop:
            w = getattr(dataset, "w", None)
            gains = dataset.episode_gains() if hasattr(dataset, "episode_gains") else None
            if w is None or gains is None:
                raise DataError(
                    "closed-loop refinement needs a dataset with its excitation w and LSVF gains recorded",
                    "w" if w is None else "gain",
                )
            kwargs.setdefault("max_voltage", float(dataset.metadata.get("max_voltage", np.inf)))
            return self.refine(dataset.u, dataset.y, episode=dataset.episode, w=w, gain=gains, **kwargs)
        return self.refine(dataset.u, dataset.y, episode=dataset.episode, **kwargs)

    def regressor_jacobian(self, x=None) -> np.ndarray:
        """``dy(k)/dx(k)`` of the one-step map in physical units, ``(n_outputs, n_regressors)``, at the
        regressor ``x`` (physical values in regressor order; default all zero: upright at rest)."""
        r = len(self.regressor_sources)
        x = np.zeros(r) if x is None else np.asarray(x, dtype=np.float64).ravel()
        return self._net.regressor_jacobian([float(v) for v in x])

    # Prediction -------------------------------------------------------------------------------

    def predict(self, u, y) -> np.ndarray:
        """One-step-ahead predictions of ``y[L:]`` (L = :attr:`max_lag`) from measured ``u``, ``y``."""
        u = _signal("u", u, self.n_inputs)
        y = _signal("y", y, self.n_outputs)
        if len(u) != len(y):
            raise DataError(f"u and y must have the same number of samples, got {len(u)} and {len(y)}", "y")
        return self._net.predict(u, y)

    def simulate(self, u, y_init, *, warmup: int = 0, bound=None) -> np.ndarray:
        """Free run: predictions of ``y[L:len(u)]`` fed back, driven by ``u``, from the first L rows of ``y_init``.

        ``warmup=W`` > 0: the L starting rows are first re-estimated from the first ``L + W`` rows
        of ``y_init`` (:func:`~servo_pendulum.identify.initial.estimate_initial`: less of the
        sensor's noise in the start), so ``y_init`` must hold at least ``L + W`` measured rows.
        ``bound=(lo, hi)`` [output units], each a number or one per output: every prediction is
        clamped to it before it is fed back (a tank that overflows, a saturating sensor)."""
        u = _signal("u", u, self.n_inputs)
        y_init = _signal("y_init", y_init, self.n_outputs)
        if len(y_init) < self.max_lag:
            raise DataError(f"y_init needs at least {self.max_lag} rows (the largest lag), got {len(y_init)}", "y_init")
        if warmup:
            from .initial import estimate_initial

            y_init = np.ascontiguousarray(estimate_initial(self, u, y_init, warmup=warmup, bound=bound))
        if bound is None:
            return self._net.simulate(u, y_init)
        lo, hi = output_bound_arrays(bound, self.n_outputs)
        return self._net.simulate(u, y_init, (lo.tolist(), hi.tolist()))

    def k_step(self, u, y, k: int) -> np.ndarray:
        """k-step-ahead predictions of ``y[L + k - 1:]``, restarted from measured data at every start."""
        if not limits.whole(k) or k < 1:
            raise ConfigError(f"k must be a positive integer, got {k}", "k")
        u = _signal("u", u, self.n_inputs)
        y = _signal("y", y, self.n_outputs)
        return self._net.k_step(u, y, int(k))

    def to_torch(self, dtype: Any = None):
        """This model as a differentiable ``torch.nn.Module``
        (:class:`~servo_pendulum.identify.torch_model.TorchNarx`): the same one-step map,
        free run and closed-loop run, batched, float64 by default (equal to this model's to
        rounding) or ``dtype=torch.float32``. Needs torch (the ``rl`` extra)."""
        import torch

        from .torch_model import TorchNarx

        return TorchNarx(self, torch.float64 if dtype is None else dtype)

    def simulate_closed_loop(self, w, y_init, u_init, gain, *, max_voltage: float = np.inf, teacher=None):
        """Closed-loop free run: ``u[k] = sat(-K y_hat[k] + w[k])`` with the model's own ``y_hat``.

        ``w`` (T,) or (T, n_u): the excitation sequence (for collected data, ``u + K y`` before
        saturation); ``y_init``, ``u_init``: at least L measured rows to start from; ``gain`` K
        (n_y,) or (n_u, n_y); ``max_voltage`` [V] the saturation. ``teacher`` (T, n_y): feed the
        measured states instead (teacher forcing), which reproduces :meth:`predict`.
        Returns ``(y_hat[L:], u[L:])``.
        """
        w = _signal("w", w, self.n_inputs)
        y_init = _signal("y_init", y_init, self.n_outputs)
        u_init = _signal("u_init", u_init, self.n_inputs)
        for name, arr in (("y_init", y_init), ("u_init", u_init)):
            if len(arr) < self.max_lag:
                raise DataError(f"{name} needs at least {self.max_lag} rows (the largest lag), got {len(arr)}", name)
        k = shared_gain(gain, max_voltage, self.n_inputs, self.n_outputs)
        t = None if teacher is None else _signal("teacher", teacher, self.n_outputs)
        return self._net.simulate_closed_loop(w, y_init, u_init, k, float(max_voltage), t)

    def simulate_many(self, u, y_init, *, tanh: str = "portable") -> np.ndarray:
        """Free runs of B rollouts at once, in Rust (the GIL released), each :meth:`simulate` of its own inputs.

        ``u`` (B, T, n_u) (or (B, T) with one input); ``y_init`` (B, >= L, n_y): the first L rows
        of each start its rollout. Returns ``y_hat[:, L:]``, shape (B, T - L, n_y) (T - L = 0
        when T <= L). The rollouts are stepped together, many per vector instruction, with a
        ``tanh`` in plain arithmetic (``tanh="portable"``): each agrees with :meth:`simulate` to
        about 1e-12 (relative); ``tanh="libm"`` repeats :meth:`simulate` bit for bit, about
        3.5 times slower (``docs/surrogates.md``, "Many free runs at once").
        """
        u = _batch("u", u, self.n_inputs)
        y_init = _batch("y_init", y_init, self.n_outputs, rollouts=len(u), min_rows=self.max_lag)
        return self._net.simulate_many(u, y_init, tanh)

    def simulate_closed_loop_many(
        self, w, y_init, u_init, gain, *, max_voltage: float = np.inf, tanh: str = "portable"
    ):
        """Closed-loop free runs of B rollouts at once: :meth:`simulate_closed_loop` (no teacher) of each.

        ``w`` (B, T, n_u) (or (B, T) with one input): each rollout's excitation; ``y_init``
        (B, >= L, n_y) and ``u_init`` (B, >= L, n_u): the rows each starts from; ``gain`` K
        (n_y,) or (n_u, n_y), shared; ``max_voltage`` [V] the saturation, ``u = sat(-K y_hat + w)``.
        Returns ``(y_hat[:, L:], u[:, L:])``, shapes (B, T - L, n_y) and (B, T - L, n_u).
        ``tanh`` as in :meth:`simulate_many`.
        """
        w = _batch("w", w, self.n_inputs)
        y_init = _batch("y_init", y_init, self.n_outputs, rollouts=len(w), min_rows=self.max_lag)
        u_init = _batch("u_init", u_init, self.n_inputs, rollouts=len(w), min_rows=self.max_lag)
        k = shared_gain(gain, max_voltage, self.n_inputs, self.n_outputs)
        return self._net.simulate_closed_loop_many(w, y_init, u_init, k, float(max_voltage), tanh)

    # Properties -------------------------------------------------------------------------------

    n_params = property(lambda self: self._net.n_params, doc="Number of weights and biases.")
    hidden = property(lambda self: self._net.hidden, doc="Hidden neurons.")
    linear = property(lambda self: self._net.linear, doc="A linear term runs in parallel with the tansig layer.")
    increment = property(lambda self: self._net.increment, doc="The network predicts y(k) - y(k-1).")
    structure = property(lambda self: "linear+tansig" if self._net.linear else "paper", doc="paper or linear+tansig.")
    regressor_sources = property(
        lambda self: _sources(self.input_lags, self.output_lags, self.n_inputs),
        doc='Each regressor as ("u" or "y", delay, channel), in regressor order.',
    )
    input_lags = property(lambda self: self._net.input_lags, doc="Delays on the inputs.")
    output_lags = property(lambda self: list(self._net.output_lags), doc="Feedback delays per output.")
    max_lag = property(lambda self: self._net.max_lag, doc="The largest lag L.")
    n_inputs = property(lambda self: self._net.n_inputs)
    n_outputs = property(lambda self: self._net.n_outputs)

    def __repr__(self) -> str:
        extra = (f", structure={self.structure!r}" if self.linear else "") + (
            ", increment=True" if self.increment else ""
        )
        return (
            f"NarxModel({self.n_inputs} in, {self.n_outputs} out, hidden={self.hidden}{extra}, "
            f"input_lags={self.input_lags}, output_lags={self.output_lags}, {self.n_params} params, "
            f"stop_reason={self.stop_reason!r}, best_epoch={self.best_epoch})"
        )

    # Files ------------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write the model as ``.npz`` (format in the module docstring)."""
        training = {
            "stop_reason": self.stop_reason,
            "message": self.message,
            "best_epoch": self.best_epoch,
            "counts": self.counts,
        }
        narx_format.save(path, self._net, self.history, self.provenance, training)

    @classmethod
    def load(cls, path: str | os.PathLike, *, max_bytes: int = narx_format.MAX_BYTES) -> NarxModel:
        """Read a model written by :meth:`save`; raises :class:`ModelFormatError` naming the field at
        fault. Every array is checked (dtype, shape, finiteness, range, agreement with the others)
        before the network is built, and a file with a ``checksum`` must match it. ``max_bytes``
        [bytes] limits the arrays' total size (default 2 GiB), checked before anything is read."""
        return cls(*narx_format.load(path, max_bytes))
