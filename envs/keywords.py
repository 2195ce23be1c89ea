"""The envs' keyword arguments, declared once: name, default, meaning, and which envs take them.

``ServoPendulum-v0`` (:class:`ServoPendulumEnv`, kind ``"plant"``), its vector form
(:class:`ServoPendulumVectorEnv`, ``"vector"``), ``ServoPendulumSurrogate-v0``
(:class:`ServoPendulumSurrogateEnv`, ``"surrogate"``), the surrogate's vector form
(:class:`ServoPendulumSurrogateVectorEnv`, ``"surrogate_vector"``) and, through the vector
envs, the stable-baselines3 adapter all read their keywords from :data:`KEYWORDS`: the
constructors take them with :func:`take`, their signatures come from :func:`signature` and the
"Arguments" tables of their docstrings from :func:`table`. Adding a keyword is one row here
(and its use in the env). The episode rules' defaults are Rust's (``servo_env::EnvConfig``'s
``Default``), read through ``_native.EnvConfig()``; none is written here.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from gymnasium.vector import AutoresetMode

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError

#: The Rust defaults of the episode rules (sample period, substeps, limits, reward).
ENV_DEFAULTS = _native.EnvConfig()

PLANT, VECTOR, SURROGATE, SURROGATE_VECTOR = "plant", "vector", "surrogate", "surrogate_vector"
KINDS = (PLANT, VECTOR, SURROGATE, SURROGATE_VECTOR)
_SINGLE = frozenset({PLANT, SURROGATE})
_VECTORS = frozenset({VECTOR, SURROGATE_VECTOR})
_PLANTS = frozenset({PLANT, VECTOR})
_SURROGATES = frozenset({SURROGATE, SURROGATE_VECTOR})
_ALL = frozenset(KINDS)


class _Required:
    def __repr__(self) -> str:
        return "(required)"


#: The default of a keyword that must be given.
REQUIRED: Any = _Required()


@dataclass(frozen=True)
class Keyword:
    """One keyword: its ``name``, ``default``, the ``kinds`` of env that take it, ``doc`` (the
    "Meaning" column) and ``shown`` (the "Default" column, when the value alone would mislead)."""

    name: str
    default: Any
    kinds: frozenset[str]
    doc: str
    shown: str | None = None
    #: Another name accepted for this keyword (kept for existing callers).
    alias_of: str | None = None
    #: The value is a name (``str``, or ``None`` where the default is ``None``): checked here, so a
    #: number is a ConfigError naming the keyword, not the binding's TypeError.
    text: bool = False
    #: An environment variable that gives the value when the keyword is not passed (for clients
    #: that cannot pass env kwargs, e.g. CleanRL and rl-zoo3).
    from_env: str | None = None

    def display(self) -> str:
        if self.shown is not None:
            return self.shown
        if isinstance(self.default, str):
            return f'`"{self.default}"`'
        return "`None`" if self.default is None else repr(self.default)


#: The default ``uncertainty_limit`` of an ensemble surrogate is this many times the largest one-step
#: disagreement its members showed on their own training data (``provenance["disagreement"]["max"]``;
#: measured in docs/rig.md, "The ensemble's uncertainty").
UNCERTAINTY_FACTOR = 2.0

_PRESET_MAX_V = f"preset's ({ENV_DEFAULTS.max_voltage:g})"
_PRESET_X = f"preset's ({ENV_DEFAULTS.x_limit:g})"

KEYWORDS: tuple[Keyword, ...] = (
    Keyword(
        "model",
        REQUIRED,
        _SURROGATES,
        "a `NarxModel` or the path of a saved one (`.npz`); not passed: the path in `SERVO_PENDULUM_SURROGATE_MODEL`",
        from_env="SERVO_PENDULUM_SURROGATE_MODEL",
    ),
    Keyword("max_episode_steps", _native.DEFAULT_MAX_EPISODE_STEPS, _VECTORS, "truncation; `None`: never"),
    Keyword(
        "autoreset_mode",
        AutoresetMode.NEXT_STEP,
        _VECTORS,
        '`AutoresetMode.NEXT_STEP`, `SAME_STEP` or `DISABLED` (or `"next_step"`, ...)',
        shown="`NEXT_STEP`",
    ),
    Keyword(
        "randomize",
        None,
        frozenset({VECTOR}),
        "`{name: (lo, hi)}` (uniform, in the parameter's unit) or `{name: s}` (uniform within +-s relative to "
        "each sub-env's value), redrawn at every reset of each sub-env",
    ),
    Keyword(
        "render_envs",
        None,
        _VECTORS,
        "sub-envs `render()` draws (an index or a sequence); `None`: a frame per sub-env as SyncVectorEnv gives "
        "(what `RecordVideo` needs), each drawn only when read",
    ),
    Keyword("threads", 0, _VECTORS, "worker threads for large batches (0: one per core)"),
    Keyword("preset", "paper", _PLANTS, '`"paper"` (Table 1) or `"quanser-ip02"`', text=True),
    Keyword(
        "preset",
        None,
        _SURROGATES,
        'rig whose limits and LSVF gain are used (`"paper"` when unrecorded)',
        shown="the model's training preset",
        text=True,
    ),
    Keyword("dt", ENV_DEFAULTS.dt, _PLANTS, "sample period [s]"),
    Keyword(
        "dt",
        None,
        _SURROGATES,
        "sample period [s]; a NARX model steps at the period it was trained at, so another value is an error",
        shown="the model's sample period",
    ),
    Keyword("substeps", ENV_DEFAULTS.substeps, _PLANTS, "RK4 steps per period"),
    Keyword("max_voltage", None, _ALL, "amplifier limit [V]", shown=_PRESET_MAX_V),
    Keyword("x_limit", None, _ALL, "track limit [m]", shown=_PRESET_X),
    Keyword("theta_limit", ENV_DEFAULTS.theta_limit, _ALL, "angle limit [rad]"),
    Keyword("controller", None, _ALL, '`None`, or `"lsvf"`: action = excitation added to `-K s`', text=True),
    Keyword(
        "lsvf_gain",
        None,
        frozenset({PLANT}),
        "K (4,) [V/m, V s/m, V/rad, V s/rad]; default by pole placement",
    ),
    Keyword(
        "lsvf_gain",
        None,
        frozenset({VECTOR}),
        "K (4,) for all sub-envs or one per sub-env (num_envs, 4) [V/m, V s/m, V/rad, V s/rad]; default by pole "
        "placement on each sub-env's parameters",
    ),
    Keyword(
        "lsvf_gain",
        None,
        _SURROGATES,
        "K (4,) [V/m, V s/m, V/rad, V s/rad]; default by pole placement on the preset (with the training data's "
        "parameter overrides)",
    ),
    Keyword("lsvf_poles", None, _ALL, "poles [1/s] for the default gain", shown="MODEL.md's"),
    Keyword("reward", ENV_DEFAULTS.reward, _ALL, '`"alive"` or `"quadratic"`', text=True),
    Keyword(
        "normalize_actions",
        False,
        _ALL,
        "actions in `[-1, 1]`, times `max_voltage` in volts (the action space `Box(-1, 1)`): for generic clients, "
        "whose Gaussian policies start with std 1; `*Scaled-v0` ids set it",
    ),
    Keyword(
        "domain_margin",
        0.1,
        _SURROGATES,
        'fraction of each training span allowed beyond it; `float("inf")` checks only for non-finite predictions',
    ),
    Keyword(
        "uncertainty_limit",
        None,
        frozenset({SURROGATE}),
        "an ensemble model's disagreement (its members' standard deviation over the training span, the largest "
        "of the four states) above which a step truncates the episode; `None`: "
        f"{UNCERTAINTY_FACTOR:g} times the largest on the model's training data (never if the model does not "
        'record it); `float("inf")`: never',
        shown=f"{UNCERTAINTY_FACTOR:g} x training max",
    ),
    Keyword(
        "rig",
        None,
        _PLANTS,
        '`None`, `"ip02"`, a dict of `RigConfig` keywords or a `RigConfig` (`servo_pendulum.rig`): encoders, '
        "estimated velocities, delay, deadband and dry friction; the observation is then what the rig's "
        "controller sees, `env.unwrapped.state` (`states` in the vector env) the truth",
    ),
    Keyword(
        "portable_trig",
        False,
        frozenset({PLANT}),
        "sin/cos of the vector env's SIMD lanes instead of `libm`: then sub-env `i` of `make_vec` repeats this env "
        "bit for bit (otherwise to ~1e-16); `libm` is twice as fast near upright",
    ),
    Keyword(
        "portable_math",
        True,
        frozenset({SURROGATE}),
        "the hidden layer's `tanh` is the vector env's (its SIMD lanes', within 5.7e-16 of the true value): "
        "sub-env `i` of `make_vec` repeats this env bit for bit, and a step costs about a third of one with `libm`'s; "
        "`False`: `libm`'s `tanh`, which makes an episode `NarxModel.simulate` bit for bit (the default "
        "agrees with it to 1e-12 of each state's training span over an episode)",
    ),
    Keyword(
        "portable_trig",
        None,
        frozenset({SURROGATE}),
        "the earlier name of `portable_math` (it selects `tanh`, not sine and cosine); still accepted",
        shown="`None`",
        alias_of="portable_math",
    ),
)


def keywords(kind: str) -> tuple[Keyword, ...]:
    """The keywords env ``kind`` takes, in table order."""
    if kind not in KINDS:
        raise ConfigError(f"kind must be one of {KINDS}, got {kind!r}", "kind")
    return tuple(k for k in KEYWORDS if kind in k.kinds)


def take(kind: str, kwargs: dict[str, Any], owner: str) -> tuple[SimpleNamespace, dict[str, Any]]:
    """``(options, rest)``: env ``kind``'s keywords from ``kwargs`` with the defaults filled in
    (aliases folded into the keyword they stand for), and the other entries (physical parameters,
    or what the env does not take). ``owner`` names the env in the error for a missing one."""
    rest = dict(kwargs)
    values: dict[str, Any] = {}
    for k in keywords(kind):
        if k.alias_of is not None:
            continue
        if k.name in rest:
            values[k.name] = rest.pop(k.name)
        elif k.from_env is not None and os.environ.get(k.from_env):
            values[k.name] = os.environ[k.from_env]
        elif k.default is REQUIRED:
            hint = f" (or the environment variable {k.from_env})" if k.from_env else ""
            raise TypeError(f"{owner} needs the keyword argument {k.name!r}{hint}")
        else:
            values[k.name] = k.default
    for k in keywords(kind):
        if k.alias_of is not None and k.name in rest:
            given = rest.pop(k.name)
            if given is not None:
                if k.alias_of in kwargs and kwargs[k.alias_of] != given:
                    raise TypeError(f"{owner}: give {k.alias_of} or its alias {k.name}, not both")
                values[k.alias_of] = given
    for k in keywords(kind):
        v = values.get(k.name)
        if k.text and not isinstance(v, str) and not (v is None and k.default is None):
            raise ConfigError(f"{k.name} must be a name (a string), got {v!r}", k.name)
    return SimpleNamespace(**values), rest


def signature(kind: str, leading: Iterable[tuple[str, Any]], rest: str) -> inspect.Signature:
    """The constructor signature of env ``kind``: ``self``, the ``leading`` positional-or-keyword
    ``(name, default)`` pairs, the table's keywords (keyword-only) and ``**rest``."""
    params = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    params += [inspect.Parameter(n, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=d) for n, d in leading]
    for k in keywords(kind):
        default = inspect.Parameter.empty if k.default is REQUIRED else k.default
        params.append(inspect.Parameter(k.name, inspect.Parameter.KEYWORD_ONLY, default=default))
    params.append(inspect.Parameter(rest, inspect.Parameter.VAR_KEYWORD))
    return inspect.Signature(params)


def table(kind: str, *, exclude: Iterable[str] = ()) -> str:
    """Markdown rows ``| `name` | default | meaning |`` of env ``kind``'s keywords."""
    skip = set(exclude)
    rows = [k for k in keywords(kind) if k.name not in skip]
    width = max(len(k.name) for k in rows) + 2
    return "\n".join(f"    | {('`' + k.name + '`').ljust(width)} | {k.display()} | {k.doc} |" for k in rows)


def document(cls: type[Any], kind: str, *, exclude: Iterable[str] = ()) -> None:
    """Put env ``kind``'s rows in place of the line ``<keywords>`` in ``cls``'s docstring, and its
    signature on ``cls.__init__``."""
    if cls.__doc__ and "    <keywords>" in cls.__doc__:
        cls.__doc__ = cls.__doc__.replace("    <keywords>", table(kind, exclude=exclude))
    init = cls.__init__
    leading = [
        (p.name, p.default)
        for p in list(inspect.signature(init).parameters.values())[1:]
        if p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
    ]
    # The plant envs' other keywords are physical parameters; the surrogates take none.
    rest = "overrides" if kind in _PLANTS else "unexpected"
    init.__signature__ = signature(kind, leading, rest)


def reset_options(options: Any) -> Mapping[str, Any]:
    """``reset``'s ``options``: None (no options) or a mapping; anything else (a list, say,
    which would otherwise be read as no options at all) is a ConfigError naming ``options``."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ConfigError(f"options must be a dict or None, got {type(options).__name__} {options!r:.80}", "options")
    return options


#: Bytes one sub-env of a vector env holds (parameters, plant coefficients, rules, generators,
#: state and the per-step output arrays), measured: ``docs/usage.md``, "What is refused".
BYTES_PER_SUB_ENV = 2048


def check_num_envs(num_envs: Any, extra_state: int = 0) -> int:
    """``num_envs`` as an int >= 1 whose sub-envs fit the memory budget (``extra_state``: more
    float64 values per sub-env, a surrogate's delay lines)."""
    n = limits.integer("num_envs", num_envs, least=1)
    per_env = BYTES_PER_SUB_ENV + 8 * extra_state
    limits.check_memory("num_envs", n * per_env, f"{n} sub-envs of about {per_env} bytes")
    return n


def env_config(env: Any, dt: float, reward: str, *, gain=None, substeps: int | None = None) -> _native.EnvConfig:
    """The episode rules an env was built with: its sample period ``dt`` [s], its resolved limits
    (``env.max_voltage`` [V], ``env.x_limit`` [m], ``env.theta_limit`` [rad]), the LSVF ``gain``
    (or None), ``reward`` and, for the plant, RK4 ``substeps`` (a surrogate steps once per period)."""
    extra = {} if substeps is None else {"substeps": limits.integer("substeps", substeps, least=1, most=2**32 - 1)}
    return _native.EnvConfig(
        dt=limits.real("dt", dt),
        max_voltage=env.max_voltage,
        x_limit=env.x_limit,
        theta_limit=env.theta_limit,
        gain=None if gain is None else [float(k) for k in gain],
        reward=reward,
        **extra,
    )
