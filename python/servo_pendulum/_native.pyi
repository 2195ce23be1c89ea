"""Type stubs for the Rust extension module ``servo_pendulum._native``.

Checked against the compiled module by ``python -m mypy.stubtest servo_pendulum._native`` in the
test suite. Parameter dicts map the short names of ``servo_pendulum.envs.PARAMETERS`` to SI values.
"""

from typing import Any, Mapping, Sequence, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "ControlDesignError",
    "EnvCore",
    "__version__",
    "ParameterError",
    "collect",
    "derivative",
    "derived",
    "energy",
    "linearize",
    "lqr_gain",
    "param_info",
    "place_poles",
    "presets",
    "resolve_params",
]

__version__: str

class ParameterError(ValueError):
    """A physical parameter is unknown or out of range; the message names it."""

class ControlDesignError(ValueError):
    """An LSVF gain could not be designed (bad poles or weights, uncontrollable plant)."""

def presets() -> dict[str, dict[str, Any]]: ...
def param_info() -> list[tuple[str, str, str, str]]: ...
def resolve_params(preset: str, overrides: Mapping[str, float] | None = None) -> dict[str, float]: ...
def derived(params: Mapping[str, float]) -> dict[str, float]: ...
def linearize(params: Mapping[str, float]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
def place_poles(params: Mapping[str, float], poles: Sequence[complex]) -> npt.NDArray[np.float64]: ...
def lqr_gain(params: Mapping[str, float], q: npt.NDArray[np.float64], r: float) -> npt.NDArray[np.float64]: ...
def derivative(params: Mapping[str, float], state: Sequence[float], voltage: float) -> npt.NDArray[np.float64]: ...
def energy(params: Mapping[str, float], state: Sequence[float]) -> float: ...
def collect(
    params: Mapping[str, float],
    duration_s: float,
    dt: float,
    substeps: int,
    noise_std: float,
    noise_hold_s: float,
    gain: Sequence[float],
    max_voltage: float,
    x_limit: float,
    theta_limit: float,
    episodes: int,
    initial_state: Sequence[float],
    seed: int,
) -> dict[str, Any]: ...

@final
class EnvCore:
    """The native core of ``ServoPendulum-v0``: one plant, its limits, and the current state."""

    def __new__(
        cls,
        params: Mapping[str, float],
        dt: float = 0.01,
        substeps: int = 2,
        max_voltage: float = 24.0,
        x_limit: float = 0.5,
        theta_limit: float = 0.21,
        gain: Sequence[float] | None = None,
        reward: str = "alive",
    ) -> EnvCore: ...
    def reset(self, state: Sequence[float]) -> npt.NDArray[np.float32]: ...
    def step(
        self, action: Any
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, float]]: ...
    def observation(self) -> npt.NDArray[np.float32]: ...
    def applied_voltage(self, action: Any) -> float: ...
    @property
    def state(self) -> npt.NDArray[np.float64]: ...
    @property
    def time(self) -> float: ...
    @property
    def needs_reset(self) -> bool: ...
    @property
    def params(self) -> dict[str, float]: ...
    @property
    def dt(self) -> float: ...
    @property
    def substeps(self) -> int: ...
    @property
    def max_voltage(self) -> float: ...
    @property
    def x_limit(self) -> float: ...
    @property
    def theta_limit(self) -> float: ...
    @property
    def gain(self) -> list[float] | None: ...
    @property
    def reward(self) -> str: ...
    def __reduce__(self) -> tuple[Any, tuple[Any, ...], tuple[Any, ...]]: ...
    def __setstate__(self, state: tuple[Sequence[float], float, bool]) -> None: ...
