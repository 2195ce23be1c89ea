"""The NARX model file (``.npz``): what :meth:`NarxModel.save` writes and :meth:`NarxModel.load`
reads. The format is described in :mod:`servo_pendulum.identify.narx`."""

from __future__ import annotations

import json
import math
import os
from typing import IO, Any

import numpy as np

from servo_pendulum import _native
from servo_pendulum.errors import ModelFormatError

from ._files import MAX_BYTES, Fields, atomic_write, check_json, number, read_npz, with_checksum

FORMAT_NAME = "servo-pendulum-narx"
FORMAT_VERSION = 2
READS_VERSIONS = (1, 2)


#: The largest count (lags, inputs, outputs, hidden neurons) a model file may hold: checked before
#: any arithmetic on them (the weights' count bounds them all anyway).
MAX_COUNT = 2**31 - 1


def save(
    path: str | os.PathLike,
    net: _native.NarxNet,
    history: dict[str, Any],
    provenance: dict[str, Any],
    training: dict[str, Any],
) -> None:
    """Write ``net`` with its training ``history`` (per-epoch arrays), ``provenance`` and the
    ``training`` summary (stop reason, message, best epoch, counts), and the arrays' ``checksum``."""
    state = net.state()
    arrays = {f"history_{k}": np.asarray(v) for k, v in history.items()}
    if state["linear"] or state["increment"]:
        arrays.update(linear=np.array(bool(state["linear"])), increment=np.array(bool(state["increment"])))
        version = FORMAT_VERSION
    else:
        version = 1  # a paper network: readable by releases that know only version 1
    arrays.update(
        format=np.array(FORMAT_NAME),
        format_version=np.array(version),
        weights=np.asarray(state["weights"]),
        input_lags=np.array(state["input_lags"]),
        output_lags=np.asarray(state["output_lags"], dtype=np.int64),
        n_inputs=np.array(state["n_inputs"]),
        hidden=np.array(state["hidden"]),
        input_min=np.asarray(state["input_min"]),
        input_max=np.asarray(state["input_max"]),
        output_min=np.asarray(state["output_min"]),
        output_max=np.asarray(state["output_max"]),
        provenance=np.array(json.dumps(provenance)),
        training=np.array(json.dumps(training)),
    )
    with atomic_write(path) as f:
        np.savez(f, **with_checksum(arrays))  # type: ignore[arg-type]  # the stub fears it fills allow_pickle


def load(
    path: str | os.PathLike | IO[bytes], max_bytes: int = MAX_BYTES
) -> tuple[_native.NarxNet, dict[str, Any], dict[str, Any]]:
    """``(net, training, provenance)`` from a model file; :class:`ModelFormatError` names the field
    at fault. Every array's dtype, shape, finiteness and range and every constraint between them
    is checked before the network is built; ``max_bytes`` limits the arrays' total size."""
    raw = read_npz(
        path,
        format_name=FORMAT_NAME,
        version=READS_VERSIONS,
        required={
            "weights",
            "input_lags",
            "output_lags",
            "n_inputs",
            "hidden",
            "input_min",
            "input_max",
            "output_min",
            "output_max",
            "provenance",
            "training",
        },
        what="servo-pendulum NARX model",
        error=ModelFormatError,
        max_bytes=max_bytes,
    )
    f = Fields(raw, path, ModelFormatError)
    version = int(raw["format_version"])
    if version >= 2:
        linear, increment = f.boolean("linear"), f.boolean("increment")
    else:
        linear = increment = False
    input_lags = f.integer("input_lags", 0, MAX_COUNT)
    output_lags = f.integers("output_lags", 0, MAX_COUNT)
    n_inputs = f.integer("n_inputs", 1, MAX_COUNT)
    hidden = f.integer("hidden", 0, MAX_COUNT)
    n_outputs = len(output_lags)
    if n_outputs < 1:
        raise f.fail("output_lags", "a model needs at least one output (one lag each)")
    maps = {}
    for key, n in (
        ("input_min", n_inputs),
        ("input_max", n_inputs),
        ("output_min", n_outputs),
        ("output_max", n_outputs),
    ):
        maps[key] = f.floats(key)
        if len(maps[key]) != n:
            what = "input (n_inputs)" if key.startswith("input") else "output (len(output_lags))"
            raise f.fail(key, f"must hold {n} mapminmax settings, one per {what}, got {len(maps[key])}")
    for side in ("input", "output"):
        lo, hi = maps[f"{side}_min"], maps[f"{side}_max"]
        if np.any(lo > hi) or not np.all(np.isfinite(hi - lo)):
            raise f.fail(
                f"{side}_max", f"must be >= {side}_min with a finite span, got {lo.tolist()} and {hi.tolist()}"
            )
    weights = f.floats("weights")
    # Python integers: nothing wraps, whatever the counts.
    n_in = input_lags * n_inputs + sum(output_lags)
    n_params = hidden * (n_in + 1) + n_outputs * (hidden + 1 + (n_in if linear else 0))
    if len(weights) != n_params:
        raise f.fail(
            "weights",
            f"holds {len(weights)} values, but a {n_in}-{hidden}-{n_outputs} network"
            f"{' with a linear term' if linear else ''} has {n_params} parameters",
        )
    if hidden == 0 and not linear:
        raise f.fail("hidden", "a network without a linear term needs at least one hidden neuron")
    if increment and 0 in output_lags:
        raise f.fail("increment", "an increment model needs every output fed back (all output lags >= 1)")
    provenance = f.json_object("provenance")
    training = f.json_object("training")
    _check_provenance(f, provenance)
    _check_training(f, training)
    history = {k[len("history_") :]: v for k, v in raw.items() if k.startswith("history_")}
    for k in history:
        f.array(f"history_{k}", "fiub", 1)
    if len({len(v) for v in history.values()}) > 1:
        raise f.fail("history", f"per-epoch arrays of different lengths: { {k: len(v) for k, v in history.items()} }")
    try:
        net = _native.NarxNet.from_parts(
            input_lags,
            output_lags,
            n_inputs,
            hidden,
            np.ascontiguousarray(weights, dtype=np.float64),
            maps["input_min"].tolist(),
            maps["input_max"].tolist(),
            maps["output_min"].tolist(),
            maps["output_max"].tolist(),
            linear,
            increment,
        )
    except (ValueError, TypeError, OverflowError) as e:
        raise ModelFormatError(
            f"{f.label}: model file is inconsistent: {e}", getattr(e, "field", None) or "network"
        ) from e
    training["history"] = history
    return net, training, provenance


def _check_provenance(f: Fields, provenance: dict[str, Any]) -> None:
    """The provenance entries the package reads (the surrogate env: ``dataset``'s ``dt``, ``preset``, ``overrides``)."""
    dataset = provenance.get("dataset", {})
    check_json(f, "provenance", dataset, "dataset", "an object", isinstance(dataset, dict))
    dt = dataset.get("dt")
    ok = dt is None or (number(dt) and math.isfinite(dt) and dt > 0)
    check_json(f, "provenance", dt, "dataset.dt", "a positive sample period [s] (or absent)", ok)
    preset = dataset.get("preset")
    check_json(
        f, "provenance", preset, "dataset.preset", "a string (or absent)", preset is None or isinstance(preset, str)
    )
    overrides = dataset.get("overrides", {})
    ok = isinstance(overrides, dict) and all(number(v) and math.isfinite(v) for v in overrides.values())
    check_json(f, "provenance", overrides, "dataset.overrides", "an object of finite numbers", ok)


def _check_training(f: Fields, training: dict[str, Any]) -> None:
    """The training summary's entries as :class:`NarxModel` reads them."""
    for key in ("stop_reason", "message"):
        v = training.get(key, "")
        check_json(f, "training", v, key, "a string", isinstance(v, str))
    best = training.get("best_epoch", 0)
    ok = isinstance(best, int) and not isinstance(best, bool) and 0 <= best < 2**63
    check_json(f, "training", best, "best_epoch", "a non-negative integer", ok)
    for key in ("counts", "test_indices", "validation_indices"):
        v = training.get(key, [])
        ok = isinstance(v, list) and all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < 2**63 for i in v)
        check_json(f, "training", v, key, "a list of non-negative integers", ok)
