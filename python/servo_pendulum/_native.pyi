"""Type stubs for the Rust extension module ``servo_pendulum._native``.

Checked against the compiled module by ``python -m mypy.stubtest servo_pendulum._native`` in the
test suite. Parameter dicts map the short names of ``servo_pendulum.envs.PARAMETERS`` to SI values.
"""

from typing import Any, Callable, Mapping, Sequence, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "START_HALF_WIDTH",
    "EnvCore",
    "NarxNet",
    "SurrogateCore",
    "VectorCore",
    "__version__",
    "_narx_from_state",
    "collect",
    "derivative",
    "derived",
    "energy",
    "linearize",
    "lqr_gain",
    "least_squares",
    "param_info",
    "place_poles",
    "presets",
    "resolve_params",
]

__version__: str
START_HALF_WIDTH: float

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
    measurement_noise_std: Sequence[float] = ...,
    quantization: Sequence[float] = ...,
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
        portable_trig: bool = False,
    ) -> EnvCore: ...
    def reset(self, state: Sequence[float]) -> npt.NDArray[np.float32]: ...
    def reset_random(self, rng_state: int, rng_inc: int) -> tuple[npt.NDArray[np.float32], int]: ...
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
    @property
    def portable_trig(self) -> bool: ...
    def __reduce__(self) -> tuple[Any, tuple[Any, ...], tuple[Any, ...]]: ...
    def __setstate__(self, state: tuple[Sequence[float], float, bool]) -> None: ...

@final
class SurrogateCore:
    """The native core of ``ServoPendulumSurrogate-v0``: a NARX model in free run with the env's rules."""

    def __new__(
        cls,
        net: NarxNet,
        dt: float = 0.01,
        max_voltage: float = 24.0,
        x_limit: float = 0.5,
        theta_limit: float = 0.21,
        gain: Sequence[float] | None = None,
        reward: str = "alive",
        domain_margin: float = 0.1,
        portable_trig: bool = False,
    ) -> SurrogateCore: ...
    def reset(self, state: Sequence[float]) -> npt.NDArray[np.float32]: ...
    def reset_random(self, rng_state: int, rng_inc: int) -> tuple[npt.NDArray[np.float32], int]: ...
    def reset_history(
        self, y: npt.NDArray[np.float64], u: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float32]: ...
    def step(
        self, action: Any
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]: ...
    def applied_voltage(self, action: Any) -> float: ...
    @property
    def state(self) -> npt.NDArray[np.float64]: ...
    @property
    def delay_lines(self) -> npt.NDArray[np.float64]: ...
    @property
    def time(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def needs_reset(self) -> bool: ...
    @property
    def history_len(self) -> int: ...
    @property
    def domain(self) -> dict[str, Any]: ...
    @property
    def portable_trig(self) -> bool: ...
    def __reduce__(self) -> tuple[Any, tuple[Any, ...], tuple[Any, ...]]: ...
    def __setstate__(self, state: tuple[Sequence[float], float, bool]) -> None: ...

def least_squares(
    fun: Callable[[npt.NDArray[np.float64]], Any],
    x0: Sequence[float],
    jac: Callable[[npt.NDArray[np.float64]], Any] | None = None,
    mu: float = 0.001,
    mu_dec: float = 0.1,
    mu_inc: float = 10.0,
    mu_max: float = 10000000000.0,
    max_iter: int = 1000,
    min_grad: float = 1e-07,
    goal: float = 0.0,
    solver: str = "cholesky",
) -> dict[str, Any]: ...

_Array2 = npt.NDArray[np.float64]
_Array3 = npt.NDArray[np.float64]

@final
class NarxNet:
    """A trained NARX network (the Rust ``servo_narx::NarxModel``). Immutable; pickles by state."""

    @staticmethod
    def fit(
        episodes: Sequence[tuple[_Array2, _Array2]],
        input_lags: int,
        output_lags: Sequence[int],
        hidden: int,
        seed: int,
        division: str,
        normalization: str,
        ratios: Sequence[float],
        epochs: int,
        goal: float,
        max_fail: int,
        min_grad: float,
        mu: float,
        mu_dec: float,
        mu_inc: float,
        mu_max: float,
        time: float,
        solver: str,
        progress: Callable[..., Any] | None = None,
        threads: int = 0,
        structure: str = "paper",
        increment: bool = False,
    ) -> tuple[NarxNet, dict[str, Any]]: ...
    def refine(
        self,
        episodes: Sequence[tuple[_Array2, _Array2, tuple[_Array2, float, _Array2] | None]],
        horizon: int,
        stride: int,
        validation_fraction: float,
        seed: int,
        normalization: str,
        epochs: int,
        goal: float,
        max_fail: int,
        min_grad: float,
        mu: float,
        mu_dec: float,
        mu_inc: float,
        mu_max: float,
        time: float,
        solver: str,
        progress: Callable[..., Any] | None = None,
        threads: int = 0,
    ) -> tuple[NarxNet, dict[str, Any]]: ...
    def regressor_jacobian(self, x: Sequence[float]) -> _Array2: ...
    @staticmethod
    def from_parts(
        input_lags: int,
        output_lags: Sequence[int],
        n_inputs: int,
        hidden: int,
        weights: npt.NDArray[np.float64],
        input_min: Sequence[float],
        input_max: Sequence[float],
        output_min: Sequence[float],
        output_max: Sequence[float],
        linear: bool = False,
        increment: bool = False,
    ) -> NarxNet: ...
    def state(self) -> dict[str, Any]: ...
    def __reduce__(self) -> tuple[Any, tuple[dict[str, Any]]]: ...
    def predict(self, u: _Array2, y: _Array2) -> _Array2: ...
    def simulate(self, u: _Array2, y_init: _Array2) -> _Array2: ...
    def k_step(self, u: _Array2, y: _Array2, k: int) -> _Array2: ...
    def simulate_closed_loop(
        self, w: _Array2, y_init: _Array2, u_init: _Array2, gain: _Array2, max_input: float, teacher: _Array2 | None = None
    ) -> tuple[_Array2, _Array2]: ...
    def simulate_many(self, u: _Array3, y_init: _Array3, tanh: str = "portable") -> _Array3: ...
    def simulate_closed_loop_many(
        self, w: _Array3, y_init: _Array3, u_init: _Array3, gain: _Array2, max_input: float, tanh: str = "portable"
    ) -> tuple[_Array3, _Array3]: ...
    @property
    def n_params(self) -> int: ...
    @property
    def hidden(self) -> int: ...
    @property
    def linear(self) -> bool: ...
    @property
    def increment(self) -> bool: ...
    @property
    def input_lags(self) -> int: ...
    @property
    def output_lags(self) -> list[int]: ...
    @property
    def max_lag(self) -> int: ...
    @property
    def n_inputs(self) -> int: ...
    @property
    def n_outputs(self) -> int: ...

def _narx_from_state(state: Mapping[str, Any]) -> NarxNet: ...

_F32x4 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_Bool = npt.NDArray[np.bool_]

@final
class VectorCore:
    """The native batch behind ``ServoPendulumVectorEnv``: ``n`` sub-envs stepped in one call.

    ``params`` is (n, 14) in ``param_info()`` order; ``randomize`` lists ``(name, "range", lo, hi)``
    or ``(name, "relative", spread, 0.0)``; ``autoreset`` is ``"next_step"``, ``"same_step"`` or
    ``"disabled"``.
    """

    def __new__(
        cls,
        params: _F64,
        dt: float = 0.01,
        substeps: int = 2,
        max_voltage: float = 24.0,
        x_limit: float = 0.5,
        theta_limit: float = 0.21,
        gains: _F64 | None = None,
        reward: str = "alive",
        max_episode_steps: int | None = ...,
        autoreset: str = "next_step",
        randomize: Sequence[tuple[str, str, float, float]] = ...,
        seed: int = 0,
        threads: int = 0,
    ) -> VectorCore: ...
    def reset(
        self,
        seeds: Sequence[int | None] | None = None,
        states: _F64 | None = None,
        mask: _Bool | None = None,
    ) -> _F32x4: ...
    def step(
        self, actions: Any
    ) -> tuple[_F32x4, _F64, _Bool, _Bool, _F64, _F64, _F32x4 | None, _F64 | None, _F64 | None]: ...
    def observations(self) -> _F32x4: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def states(self) -> _F64: ...
    @property
    def params(self) -> _F64 | None: ...
    @property
    def nominal_params(self) -> _F64 | None: ...
    @property
    def is_surrogate(self) -> bool: ...
    def out_of_domain(self) -> list[tuple[int, str]] | None: ...
    @staticmethod
    def surrogate(
        net: NarxNet,
        num_envs: int,
        dt: float = 0.01,
        max_voltage: float = 24.0,
        x_limit: float = 0.5,
        theta_limit: float = 0.21,
        gain: Sequence[float] | None = None,
        reward: str = "alive",
        max_episode_steps: int | None = ...,
        autoreset: str = "next_step",
        seed: int = 0,
        threads: int = 0,
        domain_margin: float = 0.1,
    ) -> VectorCore: ...
    @property
    def times(self) -> _F64: ...
    @property
    def steps(self) -> npt.NDArray[np.uint64]: ...
    @property
    def last_voltages(self) -> _F64: ...
    @property
    def ended(self) -> _Bool: ...
    @property
    def needs_reset(self) -> _Bool: ...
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
    def reward(self) -> str: ...
    @property
    def gains(self) -> _F64 | None: ...
    @property
    def autoreset(self) -> str: ...
    @property
    def max_episode_steps(self) -> int | None: ...
    @property
    def randomize(self) -> list[tuple[str, str, float, float]]: ...
    @property
    def threads(self) -> int: ...
    @threads.setter
    def threads(self, threads: int) -> None: ...
    @property
    def parallel_min(self) -> int: ...
    @parallel_min.setter
    def parallel_min(self, n: int) -> None: ...
    def __reduce__(self) -> tuple[Any, tuple[Any, ...], dict[str, Any]]: ...
    def __setstate__(self, state: Mapping[str, Any]) -> None: ...
