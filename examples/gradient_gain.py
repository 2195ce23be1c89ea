"""Tune a linear state-feedback gain by gradient descent through the learned surrogate, then
test it on the true plant beside the LSVF gain it started from.

    python examples/gradient_gain.py [--model MODEL.npz] [--iterations 60]

Without ``--model`` a surrogate is trained first (60 s of wide-range closed-loop data and a
linear+tansig network, 10 hidden neurons, lags 1: about half a minute). The cost over a 2 s
rollout from 64 seeded starts is ``sum_k x^2 + theta^2 + 0.01 (x_dot^2 + theta_dot^2) + 1e-4 V^2``
(SI units), each step past the env's termination limits (|theta| > 0.21 rad or |x| > 0.5 m, on the
surrogate's prediction too) costing the limits' value instead (a fallen pendulum: the surrogate has
no data there), differentiated through ``NarxModel.to_torch().closed_loop`` with respect to the gain
K [V/m, V s/m, V/rad, V s/rad] (``u = -K s``). The same cost is then measured on
``ServoPendulum-v0`` from 64 other starts for the LSVF gain and the tuned one.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from servo_pendulum import control
from servo_pendulum.identify import NarxModel, collect_wide

STEPS = 200  # 2 s at dt = 0.01 s
WEIGHTS = np.array([1.0, 0.01, 1.0, 0.01])  # x, x_dot, theta, theta_dot
VOLTAGE_WEIGHT = 1e-4
X_LIMIT, THETA_LIMIT = 0.5, 0.21  # the paper preset's termination limits [m, rad]
FALLEN = WEIGHTS[0] * X_LIMIT**2 + WEIGHTS[2] * THETA_LIMIT**2  # a step's cost once fallen


def starts(n: int, seed: int) -> np.ndarray:
    """Starts like the env's resets: each state uniform in +-0.05 (SI units)."""
    return np.random.default_rng(seed).uniform(-0.05, 0.05, (n, 4))


def surrogate_cost(net, gain: torch.Tensor, s0: torch.Tensor, max_voltage: float) -> torch.Tensor:
    n = s0.shape[0]
    w = torch.zeros((n, STEPS + 1, 1), dtype=s0.dtype)
    u0 = -(s0 @ gain.T)  # the first voltage, from the measured start
    y, u = net.closed_loop(w, s0[:, None, :], torch.clamp(u0, -max_voltage, max_voltage)[:, None, :], gain, max_voltage)
    weights = torch.tensor(WEIGHTS, dtype=s0.dtype)
    step = (y**2 * weights).sum(dim=2) + VOLTAGE_WEIGHT * (u**2).sum(dim=2)
    inside = (y[:, :, 0].abs() <= X_LIMIT) & (y[:, :, 2].abs() <= THETA_LIMIT)
    alive = torch.cumprod(inside.to(s0.dtype), dim=1).detach()  # 0 from the first step out on
    return (alive * step + (1 - alive) * FALLEN).sum(dim=1).mean()


def plant_cost(gain: np.ndarray, s0: np.ndarray, preset: str = "paper") -> tuple[float, int]:
    """The same cost on the true plant (``ServoPendulum-v0``), and how many starts fell."""
    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401

    env = gym.make("ServoPendulum-v0", preset=preset, disable_env_checker=True)
    max_v = env.unwrapped.max_voltage
    total, fell = 0.0, 0
    for s in s0:
        state, _ = env.reset(options={"state": s})
        volts = float(np.clip(-gain @ state, -max_v, max_v))
        cost = 0.0
        for k in range(STEPS):
            state, _, terminated, _, _ = env.step(np.array([volts], np.float32))
            volts = float(np.clip(-gain @ np.asarray(env.unwrapped.state), -max_v, max_v))
            cost += float(np.sum(WEIGHTS * np.asarray(env.unwrapped.state) ** 2) + VOLTAGE_WEIGHT * volts**2)
            if terminated:
                fell += 1
                cost += FALLEN * (STEPS - 1 - k)  # the steps left, as the surrogate cost counts them
                break
        total += cost
    return total / len(s0), fell


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", help="a surrogate model.npz (default: train one, about half a minute)")
    parser.add_argument("--iterations", type=int, default=60, help="Adam steps (default 60)")
    args = parser.parse_args()
    if args.model:
        model = NarxModel.load(args.model)
    else:
        data = collect_wide(60.0, seed=0)
        model = NarxModel.fit_dataset(
            data,
            input_lags=1,
            output_lags=1,
            hidden=10,
            structure="linear+tansig",
            normalization="standard",
            max_epochs=100,
            min_grad=0.0,
            seed=0,
        )
        model = model.refine_dataset(data, horizon=50, max_epochs=20, seed=0, min_grad=0.0)
    max_v = 24.0
    lsvf = control.lsvf_gain("paper")
    net = model.to_torch()
    for p in net.parameters():
        p.requires_grad_(False)  # only the gain is tuned
    gain = torch.tensor(lsvf[None, :], dtype=torch.float64, requires_grad=True)
    s_train = torch.tensor(starts(64, seed=1))
    opt = torch.optim.Adam([gain], lr=0.05 * float(np.abs(lsvf).mean()))
    first = None
    for i in range(args.iterations):
        opt.zero_grad()
        cost = surrogate_cost(net, gain, s_train, max_v)
        cost.backward()
        opt.step()
        first = float(cost.detach()) if first is None else first
        if i % 25 == 0 or i == args.iterations - 1:
            print(f"iteration {i:4d}: surrogate cost {float(cost.detach()):.5f}")
    tuned = gain.detach().numpy()[0]
    s_test = starts(64, seed=2)
    print(f"LSVF gain  K = {np.array2string(lsvf, precision=3)}")
    print(f"tuned gain K = {np.array2string(tuned, precision=3)}")
    print(
        f"surrogate cost, train starts: LSVF {first:.5f}, tuned {float(surrogate_cost(net, gain, s_train, max_v)):.5f}"
    )
    for name, k in (("LSVF", lsvf), ("tuned", tuned)):
        cost, fell = plant_cost(k, s_test)
        print(f"true plant, 64 test starts, {name:5s}: cost {cost:.5f}, fell {fell}")


if __name__ == "__main__":
    main()
