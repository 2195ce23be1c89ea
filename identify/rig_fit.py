"""A surrogate of a rig from its log alone: ``fit_rig``, the black-box recipe for closed-loop rig
data (issue 12; docs/rig.md has the measurements behind every choice).

What the model predicts: the rig's observation, the signals its controller sees (measured
positions and the velocities its estimator computed from them), not positions alone. Why: the
LSVF acts on exactly these, so the closed loop can be simulated, and trained on, with the model's
own outputs (``NarxModel.simulate_closed_loop``, ``refine(w=..., gain=...)``) with nothing else in
the loop; and the estimated velocities are filtered, smooth targets, where positions alone would
leave the network to rebuild the estimator from lagged counts. The estimator's own dynamics are
linear, within reach of the network's linear term.

The recipe: least-squares ARX at :data:`LAGS` input and output lags, a tansig layer of
:data:`HIDDEN` neurons beside it trained one step ahead for :data:`ONE_STEP_EPOCHS` epochs
(standardised errors), then ``refine`` on the closed-loop free-run error, the LSVF acting on the
predictions, over the :data:`CURRICULUM` of window lengths.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError, DataError

from .dataset import Dataset
from .ensemble import NarxEnsemble
from .fit import MAX_MEMBERS
from .narx import NarxModel

#: Input and output lags (at 500 Hz: 12 ms of history). Chosen on validation records of the IP02
#: experiment (seeds 201-203, never the test records), closed-loop fit x / theta averaged: lags 4
#: and 10 hidden 95.2 / 95.6 %, lags 4 and 20 hidden 97.1 / 97.3 %, lags 6 and 10 hidden
#: 97.2 / 97.5 % (in 168 s), lags 6 and 20 hidden 97.1 / 97.3 % (in 496 s).
LAGS = 6
HIDDEN = 10
ONE_STEP_EPOCHS = 50
#: (window length [samples], epochs) of the closed-loop refinement stages: 20 ms to 2 s at 500 Hz
#: (on the validation records the 200- and 1000-sample stages add little once the 50-sample one
#: has run; they are kept for rigs whose errors grow more slowly).
CURRICULUM: tuple[tuple[int, int], ...] = ((10, 20), (50, 20), (200, 50), (1000, 50))


def excitation(data: Dataset, gain: Sequence[float] | np.ndarray) -> np.ndarray:
    """The excitation (T, 1) [V] added to the LSVF's voltage: ``data.w`` when the log has it, else
    rebuilt as ``u + K y`` (exact wherever the amplifier did not saturate)."""
    if data.w is not None:
        return data.w
    k = np.asarray(gain, dtype=np.float64).reshape(1, -1)
    return data.u + data.y @ k.T


def fit_rig(
    data: Dataset,
    gain: Sequence[float] | np.ndarray,
    *,
    max_voltage: float | None = None,
    lags: int = LAGS,
    hidden: int = HIDDEN,
    curriculum: Sequence[tuple[int, int]] = CURRICULUM,
    seed: int = 0,
    members: int = 1,
    progress: bool = False,
) -> NarxModel | NarxEnsemble:
    """A :class:`NarxModel` of a rig from its closed-loop log (module docstring).

    ``data``: ``u`` (T, 1) the commands [V], ``y`` (T, 4) the observations [m, m/s, rad, rad/s]
    (what the controller saw), ``w`` the excitation if known (else rebuilt, :func:`excitation`);
    episodes as stored. ``gain``: the LSVF that ran, ``u = sat(w - K y)``; ``max_voltage`` [V]
    its saturation (default ``data.metadata["max_voltage"]`` or the env's). The model's
    ``simulate_closed_loop(w, ..., gain)`` is then the rig's closed loop.

    ``members`` > 1: a :class:`NarxEnsemble` of that many models, seeds ``seed``, ``seed + 1``,
    ... (the same recipe; they differ by their hidden layers' starts), for the surrogate env's
    uncertainty (``info["uncertainty"]``, ``uncertainty_limit``). Its provenance records the
    members' one-step disagreement on the log (``"disagreement"``: median, 99th percentile and
    largest, fractions of the training span), the env's reference for what the data look like.
    """
    count = limits.integer("members", members, least=1, most=MAX_MEMBERS)
    if count > 1:
        fitted = [_fit_one(data, gain, max_voltage, lags, hidden, curriculum, seed + i, progress) for i in range(count)]
        ensemble = NarxEnsemble(fitted, provenance={"recipe": "fit_rig", "seeds": [seed + i for i in range(count)]})
        ensemble.record_disagreement([(ep.u, ep.y) for ep in data.episodes()])
        return ensemble
    return _fit_one(data, gain, max_voltage, lags, hidden, curriculum, seed, progress)


def _fit_one(
    data: Dataset,
    gain: Sequence[float] | np.ndarray,
    max_voltage: float | None,
    lags: int,
    hidden: int,
    curriculum: Sequence[tuple[int, int]],
    seed: int,
    progress: bool,
) -> NarxModel:
    """One model of :func:`fit_rig`'s recipe."""
    if not isinstance(data, Dataset):
        raise DataError(f"data must be a Dataset, got {type(data).__name__}", "data")
    if data.u.shape[1] != 1 or data.y.shape[1] != 4:
        raise DataError(f"data needs u (T, 1) and y (T, 4), got u {data.u.shape}, y {data.y.shape}", "y")
    k = np.asarray(gain, dtype=np.float64)
    if k.shape != (4,) or not np.all(np.isfinite(k)):
        raise ConfigError(f"gain must be 4 finite numbers [V/m, V s/m, V/rad, V s/rad], got {gain!r}", "gain")
    vmax = (
        float(data.metadata.get("max_voltage") or _native.EnvConfig().max_voltage)
        if max_voltage is None
        else max_voltage
    )
    w = excitation(data, k)
    with warnings.catch_warnings():
        # Encoder counts make the regressors exactly collinear now and then; the refinement is
        # what the model is judged by.
        warnings.simplefilter("ignore")
        model = NarxModel.fit(
            data.u,
            data.y,
            episode=data.episode,
            input_lags=lags,
            output_lags=lags,
            hidden=hidden,
            structure="linear+tansig",
            normalization="standard",
            max_epochs=ONE_STEP_EPOCHS if hidden else 0,
            seed=seed,
            dt=data.dt,
            progress=progress,
        )
        # A stage longer than the longest episode (less refine's validation tail) runs at that
        # length: a short log has no 2 s windows.
        tail = _native.RefineOptions().validation_fraction
        longest = int(max(len(ep) for ep in data.episodes()) * (1.0 - tail)) - lags - 1
        stages: list[tuple[int, int]] = []
        for horizon, epochs in curriculum:
            h = min(int(horizon), longest)
            if h >= 1 and (not stages or stages[-1][0] != h):
                stages.append((h, int(epochs)))
        for horizon, epochs in stages:
            model = model.refine(
                data.u,
                data.y,
                episode=data.episode,
                w=w,
                gain=k,
                max_voltage=vmax,
                horizon=int(horizon),
                stride=int(horizon),
                max_epochs=int(epochs),
                progress=progress,
            )
    return model
