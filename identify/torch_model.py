"""A NARX surrogate as a differentiable ``torch.nn.Module`` (``NarxModel.to_torch()``).

The Rust model is the reference: this module computes the same one-step map (mapminmax scaling,
tapped delay lines in the toolbox's regressor order, tansig hidden layer, linear outputs, the
optional parallel linear term and increment form) in torch, so gradients reach the weights, the
inputs, the starting history and a feedback gain. In float64 its predictions, free runs and
closed-loop runs equal the Rust ones to rounding (``tests/test_torch_model.py``: 1e-12 over 200
steps); float32 is available for speed with the accuracy that implies.

torch is imported only here (it comes with stable-baselines3, the ``rl`` extra); the rest of the
identification package does not need it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from servo_pendulum.errors import ConfigError, DataError

if TYPE_CHECKING:
    from .ensemble import NarxEnsemble
    from .narx import NarxModel


def _scaling(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """mapminmax's ``(gain, offset)`` per channel, ``x_norm = gain x + offset``, as servo-narx
    computes them (a constant or unbounded channel passes unchanged)."""
    span = hi - lo
    ok = (span > 0) & np.isfinite(span)
    gain = np.where(ok, 2.0 / np.where(ok, span, 1.0), 1.0)
    return gain, np.where(ok, -1.0 - gain * lo, 0.0)


class TorchNarx(torch.nn.Module):
    """One NARX model in torch. Weights are parameters (``W1`` (S, r), ``b1`` (S,), ``W2`` (O, S),
    ``b2`` (O,), ``L`` (O, r) with the linear term); the scalings and regressor layout are buffers.

    Histories are chronological: ``u_hist[..., -1, :]`` is the input at ``k - 1``. Shapes: a
    leading batch dimension ``B`` everywhere; ``n_u`` inputs [V for the pendulum], ``n_y``
    outputs [m, m/s, rad, rad/s for the pendulum].
    """

    # Buffers (register_buffer), declared for the type checker.
    input_gain: torch.Tensor
    input_offset: torch.Tensor
    output_gain: torch.Tensor
    output_offset: torch.Tensor
    _u_rows: torch.Tensor
    _u_cols: torch.Tensor
    _y_rows: torch.Tensor
    _y_cols: torch.Tensor

    def __init__(self, model: NarxModel, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        st = model._net.state()
        r = int(st["input_lags"]) * int(st["n_inputs"]) + int(sum(int(v) for v in st["output_lags"]))
        s, o = int(st["hidden"]), len(st["output_min"])
        w = np.asarray(st["weights"], dtype=np.float64)
        linear = bool(st["linear"])
        width = s + 1 + (r if linear else 0)
        hidden = w[: s * (r + 1)].reshape(s, r + 1)
        out = w[s * (r + 1) :].reshape(o, width)
        self.n_inputs, self.n_outputs, self.hidden = int(st["n_inputs"]), o, s
        self.input_lags = int(st["input_lags"])
        self.output_lags = [int(v) for v in st["output_lags"]]
        self.max_lag = max([self.input_lags, *self.output_lags])
        self.linear, self.increment = linear, bool(st["increment"])

        def param(a: np.ndarray) -> torch.nn.Parameter:
            return torch.nn.Parameter(torch.tensor(np.ascontiguousarray(a), dtype=dtype))

        self.W1, self.b1 = param(hidden[:, :r]), param(hidden[:, r])
        self.W2, self.b2 = param(out[:, :s]), param(out[:, s])
        self.L = param(out[:, s + 1 :]) if linear else None
        for name, (lo, hi) in (
            ("input", (st["input_min"], st["input_max"])),
            ("output", (st["output_min"], st["output_max"])),
        ):
            g, off = _scaling(np.asarray(lo, np.float64), np.asarray(hi, np.float64))
            self.register_buffer(f"{name}_gain", torch.tensor(g, dtype=dtype))
            self.register_buffer(f"{name}_offset", torch.tensor(off, dtype=dtype))
        # Regressor order (servo-narx `Lags::sources`): inputs at k-1 (all channels), k-2, ...;
        # then the fed-back outputs at k-1 (those with a lag), k-2, ...
        u_idx = [(self.max_lag - d, c) for d in range(1, self.input_lags + 1) for c in range(self.n_inputs)]
        y_idx = [
            (self.max_lag - d, c)
            for d in range(1, max(self.output_lags, default=0) + 1)
            for c, lag in enumerate(self.output_lags)
            if lag >= d
        ]
        for name, idx in (("u", u_idx), ("y", y_idx)):
            rows = torch.tensor([i for i, _ in idx], dtype=torch.long)
            cols = torch.tensor([c for _, c in idx], dtype=torch.long)
            self.register_buffer(f"_{name}_rows", rows)
            self.register_buffer(f"_{name}_cols", cols)

    # The one-step map --------------------------------------------------------------------------

    def network(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised regressors (B, r) to normalised outputs (B, O)."""
        y = torch.tanh(x @ self.W1.T + self.b1) @ self.W2.T + self.b2
        return y + x @ self.L.T if self.L is not None else y

    def step_normalised(self, un_hist: torch.Tensor, yn_hist: torch.Tensor) -> torch.Tensor:
        """Normalised histories (B, L, n_u), (B, L, n_y), the last L samples, to y[k] normalised."""
        x = torch.cat([un_hist[:, self._u_rows, self._u_cols], yn_hist[:, self._y_rows, self._y_cols]], dim=1)
        y = self.network(x)
        return y + yn_hist[:, -1, :] if self.increment else y

    def forward(self, u_hist: torch.Tensor, y_hist: torch.Tensor) -> torch.Tensor:
        """The one-step prediction y[k] (B, n_y) in physical units from the last L inputs and
        outputs (B, L, n_u), (B, L, n_y), physical units."""
        un = u_hist * self.input_gain + self.input_offset
        yn = y_hist * self.output_gain + self.output_offset
        return (self.step_normalised(un, yn) - self.output_offset) / self.output_gain

    # Rollouts ----------------------------------------------------------------------------------

    def simulate(
        self, u: torch.Tensor, y_init: torch.Tensor, bound: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> torch.Tensor:
        """Free run, as ``NarxModel.simulate`` for each of B rollouts: ``u`` (B, T, n_u), the first
        L rows of ``y_init`` (B, >=L, n_y) to start from; returns the predictions of y[L:T]
        (B, T - L, n_y). ``bound=(lo, hi)`` (n_y,) each: every prediction clipped before it is fed
        back, as ``NarxModel.simulate(bound=...)``."""
        u, y_init = _batched(u, self.n_inputs, "u"), _batched(y_init, self.n_outputs, "y_init")
        L, T = self.max_lag, u.shape[1]
        if y_init.shape[1] < L:
            raise DataError(f"y_init needs at least {L} rows (the largest lag), got {y_init.shape[1]}", "y_init")
        un_all = u * self.input_gain + self.input_offset
        yn = y_init[:, :L] * self.output_gain + self.output_offset
        out = []
        for k in range(L, T):
            step = self.step_normalised(un_all[:, k - L : k], yn)
            if bound is not None:  # clipped in physical units, the clipped value fed back
                y = torch.minimum(torch.maximum((step - self.output_offset) / self.output_gain, bound[0]), bound[1])
                step = y * self.output_gain + self.output_offset
            out.append(step)
            yn = torch.cat([yn[:, 1:], step[:, None]], dim=1)
        if not out:
            return u.new_zeros((u.shape[0], 0, self.n_outputs))
        return (torch.stack(out, dim=1) - self.output_offset) / self.output_gain

    def closed_loop(
        self,
        w: torch.Tensor,
        y_init: torch.Tensor,
        u_init: torch.Tensor,
        gain: torch.Tensor,
        max_voltage: float = float("inf"),
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Closed-loop free run, as ``NarxModel.simulate_closed_loop``: ``u[k] = clamp(w[k] - K
        y_hat[k], +-max_voltage)`` fed back. ``w`` (B, T, n_u) the excitation [V], ``y_init``/
        ``u_init`` (B, >=L, ·) the starting history, ``gain`` K (n_u, n_y) or (B, n_u, n_y), a
        tensor that may require grad. Returns ``(y, u)`` for samples L..T-1, (B, T - L, ·) each.
        The clamp's gradient is zero where it saturates."""
        return _closed_loop(self, self.max_lag, self.n_inputs, self.n_outputs, w, y_init, u_init, gain, max_voltage)


class TorchNarxEnsemble(torch.nn.Module):
    """A :class:`NarxEnsemble` in torch: each member a :class:`TorchNarx`, the free run the
    step-wise median of the members' runs, each clipped to the ensemble's bound (as the
    ensemble does). The median passes gradients to the member(s) it selects at each step."""

    lo: torch.Tensor | None
    hi: torch.Tensor | None

    def __init__(self, ensemble: NarxEnsemble, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.members = torch.nn.ModuleList(TorchNarx(m, dtype) for m in ensemble.members)
        self.max_lag = ensemble.max_lag
        lo, hi = ensemble.bound if ensemble.bound is not None else (None, None)
        self.register_buffer("lo", None if lo is None else torch.tensor(np.asarray(lo), dtype=dtype))
        self.register_buffer("hi", None if hi is None else torch.tensor(np.asarray(hi), dtype=dtype))

    def _members(self) -> list[TorchNarx]:
        return [m for m in self.members if isinstance(m, TorchNarx)]  # typed: a ModuleList holds Modules

    def _clip(self, y: torch.Tensor) -> torch.Tensor:
        if self.lo is None or self.hi is None:
            return y
        return torch.minimum(torch.maximum(y, self.lo), self.hi)

    def forward(self, u_hist: torch.Tensor, y_hist: torch.Tensor) -> torch.Tensor:
        """The one-step prediction (B, n_y), as ``NarxEnsemble.predict``: the median of the
        members' predictions from the last L samples (B, L, ·; each member reads its own last
        lags), clipped to the bound."""
        L = self.max_lag
        preds = [m(u_hist[:, L - m.max_lag :], y_hist[:, L - m.max_lag :]) for m in self._members()]
        return self._clip(torch.quantile(torch.stack(preds), 0.5, dim=0))

    def closed_loop(
        self,
        w: torch.Tensor,
        y_init: torch.Tensor,
        u_init: torch.Tensor,
        gain: torch.Tensor,
        max_voltage: float = float("inf"),
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A closed-loop run of the ensemble's one-step map: at each step the clipped median of
        the members' predictions from the shared history is fed back, and ``u = clamp(w - K
        y_hat)``. (The ensemble's free run, :meth:`simulate`, is the median of independent member
        runs instead; a feedback loop needs one state to act on.) Shapes as
        :meth:`TorchNarx.closed_loop`."""
        m = self._members()[0]
        return _closed_loop(self, self.max_lag, m.n_inputs, m.n_outputs, w, y_init, u_init, gain, max_voltage)

    def simulate(self, u: torch.Tensor, y_init: torch.Tensor) -> torch.Tensor:
        """The ensemble's free run (B, T - L, n_y): ``NarxEnsemble.simulate`` for each rollout.
        Members with smaller lags start later in the history, as the ensemble starts them."""
        members = self._members()
        u, y_init = _batched(u, members[0].n_inputs, "u"), _batched(y_init, members[0].n_outputs, "y_init")
        L = self.max_lag
        bound = None if self.lo is None or self.hi is None else (self.lo, self.hi)
        runs = [m.simulate(u[:, L - m.max_lag :], y_init[:, L - m.max_lag :], bound) for m in members]
        return torch.quantile(torch.stack(runs), 0.5, dim=0)  # np.median's: the middle two averaged


def _closed_loop(
    one_step: Any,
    L: int,
    n_u: int,
    n_y: int,
    w: torch.Tensor,
    y_init: torch.Tensor,
    u_init: torch.Tensor,
    gain: torch.Tensor,
    max_voltage: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The closed loop of a physical one-step map ``one_step(u_hist, y_hist) -> y`` over the last
    ``L`` samples: ``u[k] = clamp(w[k] - K y_hat[k], +-max_voltage)`` fed back with ``y_hat``.
    Returns ``(y, u)`` for samples L..T-1, (B, T - L, ·) each."""
    w, y_init, u_init = _batched(w, n_u, "w"), _batched(y_init, n_y, "y_init"), _batched(u_init, n_u, "u_init")
    if y_init.shape[1] < L or u_init.shape[1] < L:
        raise DataError(f"y_init and u_init need at least {L} rows (the largest lag)", "y_init")
    k_gain = gain if gain.dim() == 3 else gain.expand(w.shape[0], *gain.shape)
    if k_gain.shape[1:] != (n_u, n_y):
        raise DataError(f"gain must be ({n_u}, {n_y}), got {tuple(gain.shape)}", "gain")
    y_hist, u_hist = y_init[:, :L], u_init[:, :L]
    ys, us = [], []
    for k in range(L, w.shape[1]):
        y = one_step(u_hist, y_hist)
        v = w[:, k] - torch.einsum("bij,bj->bi", k_gain, y)
        v = torch.clamp(v, -max_voltage, max_voltage) if np.isfinite(max_voltage) else v
        ys.append(y)
        us.append(v)
        y_hist = torch.cat([y_hist[:, 1:], y[:, None]], dim=1)
        u_hist = torch.cat([u_hist[:, 1:], v[:, None]], dim=1)
    if not ys:
        return w.new_zeros((w.shape[0], 0, n_y)), w.new_zeros((w.shape[0], 0, n_u))
    return torch.stack(ys, dim=1), torch.stack(us, dim=1)


def _batched(a: Any, cols: int, name: str) -> torch.Tensor:
    """``a`` as a (B, T, cols) tensor: a (T, cols) one gets B = 1."""
    if not isinstance(a, torch.Tensor):
        raise ConfigError(f"{name} must be a torch tensor, got {type(a).__name__}", name)
    if a.dim() == 2:
        a = a[None]
    if a.dim() != 3 or a.shape[2] != cols:
        raise DataError(f"{name} must have shape (B, T, {cols}) or (T, {cols}), got {tuple(a.shape)}", name)
    return a
