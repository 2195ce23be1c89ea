"""The sizes an argument may ask for, checked before anything is allocated.

A request beyond these raises :class:`~servo_pendulum.errors.ResourceLimitError` (a
``ValueError`` and a ``MemoryError``) naming the argument and the estimate, instead of letting
the allocator abort the interpreter (Rust aborts on a failed allocation: no exception to catch).

- :data:`MEMORY_BUDGET_BYTES`: what one call may allocate, 8 GiB unless the environment
  variable ``SERVO_PENDULUM_MEMORY_BUDGET`` gives another figure in bytes (read at each check,
  so a test or a large machine can change it).
- :data:`MAX_THREADS`: worker threads per call (``threads`` of the vector envs and of ``fit``).

The estimates (bytes per sub-env, per sample, per Jacobian entry) are the arrays the Rust core
allocates, counted from its code; the figures in ``docs/usage.md`` ("What is refused") were
measured against them.
"""

from __future__ import annotations

import operator
import os
from typing import TypeGuard

import numpy as np

from servo_pendulum.errors import ConfigError, DataError, ResourceLimitError

#: One call's allocation limit [bytes] unless ``SERVO_PENDULUM_MEMORY_BUDGET`` says otherwise.
MEMORY_BUDGET_BYTES = 8 * 2**30

#: Worker threads a call may start (a thread costs its stack; more than cores gains nothing).
MAX_THREADS = 256


def memory_budget() -> int:
    """The budget in force [bytes]: ``SERVO_PENDULUM_MEMORY_BUDGET`` if set, else :data:`MEMORY_BUDGET_BYTES`."""
    given = os.environ.get("SERVO_PENDULUM_MEMORY_BUDGET")
    if given is None:
        return MEMORY_BUDGET_BYTES
    try:
        budget = int(given)
    except ValueError:
        raise ConfigError(
            f"SERVO_PENDULUM_MEMORY_BUDGET must be a whole number of bytes, got {given!r}",
            "SERVO_PENDULUM_MEMORY_BUDGET",
        ) from None
    if budget <= 0:
        raise ConfigError(
            f"SERVO_PENDULUM_MEMORY_BUDGET must be positive, got {budget}", "SERVO_PENDULUM_MEMORY_BUDGET"
        )
    return budget


def check_memory(field: str, estimate_bytes: int, what: str) -> None:
    """Refuse a call whose ``estimate_bytes`` (``what`` it is made of) exceeds the budget,
    naming ``field``, the argument that sets the size."""
    budget = memory_budget()
    if estimate_bytes > budget:
        # Python ints do not wrap, but a float of one beyond 1e308 overflows.
        gib = estimate_bytes / 2**30 if estimate_bytes < 2**1000 else float("inf")
        raise ResourceLimitError(
            f"{field} asks for about {gib:.3g} GiB ({what}), more than the memory budget of "
            f"{budget / 2**30:.3g} GiB (servo_pendulum.limits; SERVO_PENDULUM_MEMORY_BUDGET raises it)",
            field,
        )


def whole(value: object) -> TypeGuard[float]:
    """``value`` is a whole number: a Python or numpy int (not a bool) or a float with no
    fraction. False, never an exception, for NaN, infinities, strings and anything else, so
    ``if not whole(n) or n < 1: raise ConfigError(...)`` names the argument for every input."""
    if isinstance(value, bool):
        return False
    if isinstance(value, float):
        return value.is_integer()
    try:
        operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        return isinstance(value, np.floating) and bool(np.isfinite(value)) and float(value).is_integer()
    return True


def integer(field: str, value: object, *, least: int = 0, most: int = 2**64 - 1) -> int:
    """``value`` as an int if it is an integer (a Python or numpy int, not a bool, not a float
    with a fraction) in ``[least, most]`` (the Rust field's range: ``u64`` by default); otherwise
    a ConfigError naming ``field``."""
    if isinstance(value, bool):
        raise ConfigError(f"{field} must be an integer, got {value!r}", field)
    try:
        n = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        if isinstance(value, float) and value.is_integer():
            n = int(value)
        else:
            raise ConfigError(f"{field} must be an integer, got {value!r}", field) from None
    if not least <= n <= most:
        raise ConfigError(f"{field} must be an integer in [{least}, {most}], got {n}", field)
    return n


def float32_bound(field: str, value: float, unit: str) -> float:
    """``value`` if it is infinite or representable in float32 (a space's bound: Gymnasium's
    ``Box`` refuses a finite one beyond float32's range with a bare ValueError)."""
    big = float(np.finfo(np.float32).max)
    if np.isfinite(value) and abs(value) > big:
        raise ConfigError(
            f"{field} ({unit}) must be inf or at most {big:.4g} (the spaces are float32), got {value}", field
        )
    return value


def real(field: str, value: object, *, positive: bool = False, unit: str = "") -> float:
    """``value`` as a float if it is a real number (not a string, bytes, bool or complex, which
    ``float()`` would read or reject with a bare error), and, with ``positive``, greater than 0
    (infinity allowed, NaN not); otherwise a ConfigError naming ``field``."""
    if isinstance(value, (str, bytes, bool, complex)):
        raise ConfigError(f"{field} must be a real number, got {value!r}", field)
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"{field} must be a real number, got {value!r:.80}", field) from None
    if positive and not v > 0:
        # Worded as servo_env's own check (`EnvConfig::validate`) words it.
        shown = "NaN" if v != v else str(int(v)) if v.is_integer() else repr(v)
        where = f" ({unit})" if unit else ""
        raise ConfigError(f"{field}{where} must be positive, got {shown}", field)
    return v


def real_array(field: str, value: object) -> np.ndarray:
    """``value`` as a float64 array, or a DataError naming ``field`` for what numpy cannot read as
    real numbers (strings, complex, ragged lists, None), where ``np.asarray`` would raise a bare
    TypeError or ValueError. Shape and finiteness are the caller's to check."""
    if isinstance(value, (str, bytes)) or value is None:
        raise DataError(f"{field} must be real numbers, got {value!r:.80}", field)
    try:
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            raise TypeError(arr.dtype)
        return np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{field} must be real numbers, got {value!r:.80}", field) from None


def volts_from_unit(field: str, action: object, max_voltage: float) -> np.ndarray:
    """A normalised action in ``[-1, 1]`` as volts, ``action * max_voltage`` [V] (float64), for
    the envs' ``normalize_actions``. Refused with a DataError naming ``field`` as the volts path
    refuses them: anything but real numbers (strings, bytes, booleans, complex, objects, masked
    arrays) and non-finite values. Shape checks are the core's."""
    if isinstance(action, np.ma.MaskedArray):
        raise DataError(f"{field} must be real numbers in [-1, 1], got a masked array (pass its .filled())", field)
    arr = real_array(field, action)
    if np.asarray(action).dtype.kind == "b":
        raise DataError(f"{field} must be real numbers in [-1, 1], got booleans", field)
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{field} must be finite numbers in [-1, 1], got {action!r:.80}", field)
    return arr * max_voltage


def threads(value: object, field: str = "threads") -> int:
    """A ``threads`` argument: 0 (one per core) up to :data:`MAX_THREADS`."""
    n = integer(field, value)
    if n > MAX_THREADS:
        raise ResourceLimitError(f"{field} must be at most {MAX_THREADS} (0: one per core), got {n}", field)
    return n
