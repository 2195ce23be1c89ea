"""An ensemble of NARX models with the :class:`~servo_pendulum.identify.NarxModel` interface.

:class:`NarxEnsemble` holds seeded members (possibly of different lags) and an optional output
bound ``(lo, hi)`` [output units]. Its free run is the step-wise median of the members' free
runs, each started from the last ``member.max_lag`` of the first ``max_lag`` rows of ``y_init``
(``max_lag`` the largest member's), so every run is aligned with ``y[max_lag:]``. With a bound,
each member's free run is clipped to it at every step and fed back clipped.
:func:`~servo_pendulum.identify.fit` builds one from logged data.

File format (``.npz``): ``format`` = ``"servo-pendulum-narx-ensemble"``, ``format_version`` 1,
``n_members``, ``member_<i>`` (uint8: the bytes of member i's NARX model file, as
:meth:`NarxModel.save` writes it), ``bound`` ((2, n_y) ``[lo; hi]``, or shape (0,) for none) and
``provenance`` (a JSON string), and ``checksum``: ``"sha256:"`` and the hex SHA-256 of the other
arrays (their names, dtypes, shapes and bytes; :func:`servo_pendulum.identify._files.checksum`),
which :meth:`NarxEnsemble.load` verifies (files written before it existed have none and still
load). A loaded ensemble's arrays are all checked (each member as a model file) before use.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from collections.abc import Sequence
from typing import Any

import numpy as np

from servo_pendulum.errors import ConfigError, DataError, ModelFormatError

from ._files import MAX_BYTES, Fields, atomic_write, declared_bytes, read_npz, with_checksum
from .narx import NarxModel
from .narx_options import _signal, output_bound_arrays

FORMAT_NAME = "servo-pendulum-narx-ensemble"
FORMAT_VERSION = 1


class NarxEnsemble:
    """Members (:class:`NarxModel`, same inputs and outputs) combined by the step-wise median.

    ``bound``: ``(lo, hi)`` [output units], each a number or one per output, or None. When set,
    every member's free run is clipped to it at every step (and fed back clipped), and one-step
    and k-step predictions are clipped to it. ``provenance``: what made the ensemble (for
    :func:`~servo_pendulum.identify.fit`, every choice of its recipe and why).
    """

    def __init__(
        self,
        members: Sequence[NarxModel],
        bound: tuple[Any, Any] | None = None,
        provenance: dict[str, Any] | None = None,
    ) -> None:
        members = list(members)
        if not members or not all(isinstance(m, NarxModel) for m in members):
            raise ConfigError("members must be a non-empty sequence of NarxModel", "members")
        first = members[0]
        for i, m in enumerate(members):
            if (m.n_inputs, m.n_outputs) != (first.n_inputs, first.n_outputs):
                raise ConfigError(
                    f"member {i} has {m.n_inputs} inputs and {m.n_outputs} outputs, member 0 "
                    f"{first.n_inputs} and {first.n_outputs}",
                    "members",
                )
        self.members = members
        self.bound: tuple[np.ndarray, np.ndarray] | None = (
            None if bound is None else output_bound_arrays(bound, first.n_outputs)
        )
        self.provenance: dict[str, Any] = dict(provenance or {})

    # Properties -------------------------------------------------------------------------------

    max_lag = property(lambda self: max(m.max_lag for m in self.members), doc="The largest member's lag L.")
    input_lags = property(lambda self: max(m.input_lags for m in self.members), doc="The largest input lag.")
    output_lags = property(
        lambda self: [max(v) for v in zip(*(m.output_lags for m in self.members))],
        doc="The largest feedback lag per output.",
    )
    n_inputs = property(lambda self: self.members[0].n_inputs)
    n_outputs = property(lambda self: self.members[0].n_outputs)
    n_members = property(lambda self: len(self.members))

    def __repr__(self) -> str:
        b = "" if self.bound is None else f", bound=({self.bound[0].tolist()}, {self.bound[1].tolist()})"
        return (
            f"NarxEnsemble({self.n_members} members, {self.n_inputs} in, {self.n_outputs} out, "
            f"max_lag={self.max_lag}{b})"
        )

    # Prediction -------------------------------------------------------------------------------

    def _signals(self, u, y, name: str, min_rows: int) -> tuple[np.ndarray, np.ndarray]:
        u = _signal("u", u, self.n_inputs)
        y = _signal(name, y, self.n_outputs)
        if len(y) < min_rows:
            raise DataError(f"{name} needs at least {min_rows} rows (the largest lag), got {len(y)}", name)
        return u, y

    def _clip(self, p: np.ndarray) -> np.ndarray:
        return p if self.bound is None else np.clip(p, self.bound[0], self.bound[1])

    def _member_run(self, m: NarxModel, u: np.ndarray, y_init: np.ndarray) -> np.ndarray:
        """Member ``m``'s free run aligned with ``y[L:]`` (L the ensemble's), clipped to the bound."""
        L, lag = self.max_lag, m.max_lag
        uu, yi = u[L - lag :], y_init[L - lag : L]
        return m.simulate(uu, yi, bound=self.bound)

    def to_torch(self, dtype: Any = None):
        """This ensemble as a differentiable ``torch.nn.Module``
        (:class:`~servo_pendulum.identify.torch_model.TorchNarxEnsemble`): the members' clipped
        free runs and their step-wise median, batched. Needs torch (the ``rl`` extra)."""
        import torch

        from .torch_model import TorchNarxEnsemble

        return TorchNarxEnsemble(self, torch.float64 if dtype is None else dtype)

    def simulate_members(self, u, y_init) -> np.ndarray:
        """Each member's free run, ``(n_members, T - L, n_y)``, aligned with ``y[L:]`` (clipped to the bound)."""
        u, y_init = self._signals(u, y_init, "y_init", self.max_lag)
        return np.stack([self._member_run(m, u, y_init) for m in self.members])

    def simulate(self, u, y_init, *, warmup: int = 0) -> np.ndarray:
        """Free run: the step-wise median of the members' free runs, predictions of ``y[L:len(u)]``
        from the first L rows of ``y_init`` (L = :attr:`max_lag`). ``warmup=W`` > 0: those rows
        are first re-estimated from the first ``L + W`` rows of ``y_init``, as
        :meth:`NarxModel.simulate` does, for the ensemble's free run."""
        if warmup:
            from .initial import estimate_initial

            u, y_full = self._signals(u, y_init, "y_init", self.max_lag)
            y_init = estimate_initial(self, u, y_full, warmup=warmup)
        return np.median(self.simulate_members(u, y_init), axis=0)

    def spread(self, u, y_init, q: tuple[float, float] = (0.1, 0.9)) -> np.ndarray:
        """The members' free-run quantile band, ``(len(q), T - L, n_y)`` (default the 10-90 % band)."""
        qs = np.asarray(q, dtype=np.float64)
        if qs.ndim != 1 or not np.all((qs >= 0) & (qs <= 1)):
            raise ConfigError(f"q must be quantiles in [0, 1], got {q!r}", "q")
        return np.quantile(self.simulate_members(u, y_init), qs, axis=0)

    def predict(self, u, y) -> np.ndarray:
        """One-step predictions of ``y[L:]``: the median of the members' (clipped to the bound)."""
        return self._clip(np.median(self._member_predictions(u, y), axis=0))

    def _member_predictions(self, u, y) -> np.ndarray:
        """Each member's one-step predictions of ``y[L:]``, (n_members, T - L, n_y), unclipped."""
        u, y = self._signals(u, y, "y", 0)
        if len(u) != len(y):
            raise DataError(f"u and y must have the same number of samples, got {len(u)} and {len(y)}", "y")
        L = self.max_lag
        return np.stack([m.predict(u[L - m.max_lag :], y[L - m.max_lag :]) for m in self.members])

    def disagreement(self, u, y) -> np.ndarray:
        """The members' one-step disagreement on ``y[L:]``, (T - L,): at each step the largest over
        the outputs of the members' standard deviation divided by that output's training span
        (member 0's). ``ServoPendulumSurrogate-v0`` reports this as ``info["uncertainty"]`` on
        its own history; here the history is the data's."""
        runs = self._member_predictions(u, y)
        ranges = self.members[0]._net.state()
        span = np.asarray(ranges["output_max"], dtype=np.float64) - np.asarray(ranges["output_min"], dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            spread = runs.std(axis=0) / span
        return np.nan_to_num(spread, nan=0.0).max(axis=1)

    def record_disagreement(self, episodes) -> dict[str, float] | None:
        """Measure :meth:`disagreement` on the training ``episodes`` (``(u, y)`` pairs) and keep
        its median, 99th percentile and largest value in ``provenance["disagreement"]``: what the
        surrogate env's default ``uncertainty_limit`` is a multiple of. None (nothing recorded)
        when no episode is longer than :attr:`max_lag`."""
        spreads = [self.disagreement(u, y) for u, y in episodes if len(y) > self.max_lag]
        if not spreads:
            return None
        spread = np.concatenate(spreads)
        record = {
            "median": float(np.median(spread)),
            "p99": float(np.percentile(spread, 99)),
            "max": float(spread.max()),
        }
        self.provenance["disagreement"] = record
        return record

    def k_step(self, u, y, k: int) -> np.ndarray:
        """k-step-ahead predictions of ``y[L + k - 1:]``: the median of the members'. The bound is
        applied to the results, not inside the k steps."""
        if int(k) != k or k < 1:
            raise ConfigError(f"k must be a positive integer, got {k}", "k")
        u, y = self._signals(u, y, "y", 0)
        L = self.max_lag
        runs = [m.k_step(u[L - m.max_lag :], y[L - m.max_lag :], int(k)) for m in self.members]
        return self._clip(np.median(np.stack(runs), axis=0))

    # Files ------------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write the ensemble as ``.npz`` (format in the module docstring)."""
        arrays: dict[str, np.ndarray] = {}
        with tempfile.TemporaryDirectory() as tmp:
            for i, m in enumerate(self.members):
                file = os.path.join(tmp, f"member_{i}.npz")
                m.save(file)
                with open(file, "rb") as f:
                    arrays[f"member_{i}"] = np.frombuffer(f.read(), dtype=np.uint8)
        bound = np.zeros(0) if self.bound is None else np.stack(self.bound)
        arrays.update(
            format=np.array(FORMAT_NAME),
            format_version=np.array(FORMAT_VERSION),
            n_members=np.array(len(self.members)),
            bound=bound,
            provenance=np.array(json.dumps(self.provenance)),
        )
        with atomic_write(path) as f:
            np.savez(f, **with_checksum(arrays))  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: str | os.PathLike, *, max_bytes: int = MAX_BYTES) -> NarxEnsemble:
        """Read an ensemble written by :meth:`save`; :class:`ModelFormatError` names the field at fault.
        ``max_bytes`` limits the arrays' total size (each member's too), checked before reading them."""
        what = "servo-pendulum NARX ensemble"
        fields = read_npz(
            path,
            format_name=FORMAT_NAME,
            version=FORMAT_VERSION,
            required={"n_members", "bound", "provenance"},
            what=what,
            error=ModelFormatError,
            max_bytes=max_bytes,
        )
        f = Fields(fields, path, ModelFormatError)
        n = f.integer("n_members", 1, 2**31 - 1)  # a missing member_<i> is named below
        provenance = f.json_object("provenance")
        members = []
        budget = max_bytes  # shared: members decompressed may not add up beyond it either
        for i in range(n):
            key = f"member_{i}"
            data = io.BytesIO(f.array(key, "u", 1, itemsize=1).tobytes())
            try:
                members.append(NarxModel.load(data, max_bytes=max(budget, 0)))  # type: ignore[arg-type]
            except ModelFormatError as e:
                raise ModelFormatError(f"{path}: {key}: {e}", key) from e
            budget -= declared_bytes(data)
        bound = f.array("bound", "f", fields["bound"].ndim, itemsize=8)
        if bound.size == 0 and bound.shape == (0,):
            pair = None
        elif bound.shape == (2, members[0].n_outputs):
            pair = (bound[0], bound[1])
        else:
            raise ModelFormatError(
                f"{path}: bound must have shape (2, {members[0].n_outputs}) or (0,), got {bound.shape}", "bound"
            )
        try:
            return cls(members, pair, provenance)
        except ConfigError as e:
            raise ModelFormatError(f"{path}: {e}", e.field) from e


def load_model(path: str | os.PathLike, *, max_bytes: int = MAX_BYTES) -> NarxModel | NarxEnsemble:
    """The model saved at ``path``: a :class:`NarxModel` or a :class:`NarxEnsemble`, told apart
    by the file's ``format`` field. Anything else is the :class:`ModelFormatError` of
    :meth:`NarxModel.load`, naming what is wrong."""
    try:
        return NarxModel.load(path, max_bytes=max_bytes)
    except ModelFormatError as e:
        if e.field != "format":
            raise
        try:
            return NarxEnsemble.load(path, max_bytes=max_bytes)
        except ModelFormatError as e2:
            if e2.field == "format":
                raise e from None  # neither kind: the model's error names what it expected
            raise
