"""Each default is written once: the termination limits and trainlm's defaults live in their Rust
crate's ``Default`` (or the preset table), and everything else reads them from there (through
``servo_pendulum._native.EnvConfig()``, ``TrainlmOptions()``, ...).

The search covers the code in ``rust/``, ``envs/``, ``identify/`` and ``python/``; it leaves out
documentation (``*.md``, ``docs/``) and tests (``tests/`` directories and Rust ``#[cfg(test)]``
modules), which may state the values they check. It looks for a keyword given a value in code
form (``name=value``, ``name: type = value``, ``name: value``, ``"name": value``, or a command-line
option ``"--name", ..., default=value``); prose such as a docstring table row is not matched.
"""

from __future__ import annotations

import pickle
import re
from pathlib import Path

import pytest

from servo_pendulum import _native

ROOT = Path(__file__).resolve().parents[1]
SEARCHED = ("rust", "envs", "identify", "python")
SUFFIXES = {".rs", ".py", ".pyi"}

# A number that is not the start of a longer one (0.1 is not 0.15, 10 is not 1000).
_END = r"(?![\w.])"

#: (keyword names, value pattern, the one file allowed to spell it).
DEFAULTS = [
    (("theta_limit",), r"0\.21", "rust/env/src/lib.rs"),
    # The time limit (truncation) of the registered envs and the vector envs.
    (("max_episode_steps",), r"(?:Some\()?1000", "rust/vector/src/batch.rs"),
    (("x_limit",), r"0\.5", "rust/plant/src/params.rs"),
    (("max_voltage",), r"24(?:\.0*)?", "rust/plant/src/params.rs"),
    (("mu",), r"(?:1e-0*3|0\.001)", "rust/lm/src/trainlm.rs"),
    (("mu_dec",), r"0\.1", "rust/lm/src/trainlm.rs"),
    (("mu_inc",), r"10(?:\.0*)?", "rust/lm/src/trainlm.rs"),
    (("mu_max",), r"(?:1e\+?10|1\.0e\+?10|10000000000(?:\.0*)?)", "rust/lm/src/trainlm.rs"),
    (("epochs", "max_epochs", "max_iter"), r"1000", "rust/lm/src/trainlm.rs"),
    (("max_fail",), r"6", "rust/lm/src/trainlm.rs"),
    (("min_grad",), r"(?:1e-0*7|1\.0e-0*7)", "rust/lm/src/trainlm.rs"),
    # Solver::Cholesky there; a quoted "cholesky" elsewhere is the default by name.
    (("solver",), r"[\"']cholesky[\"']", "rust/lm/src/trainlm.rs"),
]


def _pattern(names: tuple[str, ...], value: str) -> re.Pattern[str]:
    name = "|".join(names)
    option = "|".join(n.replace("_", "-") for n in names)
    # name, an optional closing quote (dict key), an optional type annotation, then = or :; or a
    # command-line option "--name" with its default= on the same line.
    keyword = rf"""\b(?:{name})["']?\s*(?::\s*[\w\[\]|., ]+?\s*=|=|:)\s*{value}{_END}"""
    argparse = rf"""["']--(?:{option})["'][^\n]*?\bdefault=\s*{value}{_END}"""
    return re.compile(f"{keyword}|{argparse}")


def _code(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".rs":
        cut = text.find("#[cfg(test)]")
        if cut >= 0:
            text = text[:cut]
    return text


def _files():
    for top in SEARCHED:
        for path in sorted((ROOT / top).rglob("*")):
            rel = path.relative_to(ROOT)
            parts = set(rel.parts)
            if path.suffix not in SUFFIXES or parts & {"tests", "target", "docs", ".venv", "__pycache__"}:
                continue
            yield rel.as_posix(), path


def second_spellings() -> list[str]:
    found = []
    patterns = [(_pattern(names, value), names, home) for names, value, home in DEFAULTS]
    for rel, path in _files():
        code = _code(path)
        for pattern, names, home in patterns:
            if rel == home:
                continue
            for m in pattern.finditer(code):
                line = code.count("\n", 0, m.start()) + 1
                found.append(f"{rel}:{line}: {m.group(0)!r} re-spells the default of {names[0]} (defined in {home})")
    return found


def test_the_searched_tree_is_there():
    assert len(list(_files())) > 30
    # The patterns find what they are meant to: the definitions themselves.
    for names, value, home in DEFAULTS:
        if names != ("solver",):
            assert _pattern(names, value).search(_code(ROOT / home)), (names, home)


def test_no_default_is_spelled_twice():
    found = second_spellings()
    assert not found, "defaults written a second time (read them from _native's config objects):\n" + "\n".join(found)


def test_python_sees_the_rust_defaults():
    env, lm = _native.EnvConfig(), _native.TrainlmOptions()
    assert (env.theta_limit, env.x_limit, env.max_voltage, env.dt, env.substeps) == (0.21, 0.5, 24.0, 0.01, 2)
    assert (lm.mu, lm.mu_dec, lm.mu_inc, lm.mu_max, lm.epochs, lm.max_fail, lm.min_grad) == (
        1e-3,
        0.1,
        10.0,
        1e10,
        1000,
        6,
        1e-7,
    )
    assert _native.RefineOptions().train.epochs == 100 and _native.FitOptions().train == lm
    assert _native.CollectConfig().env == env


@pytest.mark.parametrize(
    "config",
    [
        _native.EnvConfig(theta_limit=0.3, gain=[1.0, 2.0, 3.0, 4.0], reward="quadratic"),
        _native.CollectConfig(env=_native.EnvConfig(x_limit=float("inf")), noise_hold_s=0.05, quantization=[1e-3] * 4),
        _native.TrainlmOptions(mu=0.5, solver="qr", time=3.0),
        _native.FitOptions(
            output_lags=[1, 1, 2, 2], structure="linear+tansig", train=_native.TrainlmOptions(goal=1e-9)
        ),
        _native.RefineOptions(horizon=7, normalization="none", train=_native.TrainlmOptions(epochs=3)),
    ],
    ids=lambda c: type(c).__name__,
)
def test_config_objects_pickle_compare_and_show_their_fields(config):
    clone = pickle.loads(pickle.dumps(config))
    assert clone == config and clone is not config
    assert repr(clone) == repr(config)
    assert config != type(config)(), "the example differs from the defaults"


def test_the_surrogate_keyword_portable_math_and_its_alias(surrogate_model):
    from servo_pendulum.envs import ServoPendulumSurrogateEnv

    # The default is the vector env's tanh (issue 15); False (or the alias) selects libm's.
    assert ServoPendulumSurrogateEnv(model=surrogate_model).unwrapped._core.portable_tanh
    for kwargs in ({"portable_math": True}, {"portable_trig": True}):
        env = ServoPendulumSurrogateEnv(model=surrogate_model, **kwargs)
        assert env._core.portable_tanh and env._core.portable_trig
    for kwargs in ({"portable_math": False}, {"portable_trig": False}):
        assert not ServoPendulumSurrogateEnv(model=surrogate_model, **kwargs)._core.portable_tanh
    with pytest.raises(TypeError, match="portable_math or its alias portable_trig"):
        ServoPendulumSurrogateEnv(model=surrogate_model, portable_math=False, portable_trig=True)


def test_the_env_keywords_are_declared_once():
    import inspect

    from servo_pendulum.envs import (
        ServoPendulumEnv,
        ServoPendulumSurrogateEnv,
        ServoPendulumSurrogateVectorEnv,
        ServoPendulumVectorEnv,
        keywords,
    )

    env = _native.EnvConfig()
    for cls, kind in [
        (ServoPendulumEnv, keywords.PLANT),
        (ServoPendulumVectorEnv, keywords.VECTOR),
        (ServoPendulumSurrogateEnv, keywords.SURROGATE),
        (ServoPendulumSurrogateVectorEnv, keywords.SURROGATE_VECTOR),
    ]:
        params = inspect.signature(cls).parameters
        assert params["theta_limit"].default == env.theta_limit
        assert params["reward"].default == env.reward
        assert {k.name for k in keywords.keywords(kind)} <= set(params)
        assert "<keywords>" not in (cls.__doc__ or "")
