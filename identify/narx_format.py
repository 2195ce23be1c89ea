"""The NARX model file (``.npz``): what :meth:`NarxModel.save` writes and :meth:`NarxModel.load`
reads. The format is described in :mod:`servo_pendulum.identify.narx`."""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from servo_pendulum import _native
from servo_pendulum.errors import ModelFormatError

from ._files import atomic_write, read_npz

FORMAT_NAME = "servo-pendulum-narx"
FORMAT_VERSION = 2
READS_VERSIONS = (1, 2)


def save(
    path: str | os.PathLike,
    net: _native.NarxNet,
    history: dict[str, Any],
    provenance: dict[str, Any],
    training: dict[str, Any],
) -> None:
    """Write ``net`` with its training ``history`` (per-epoch arrays), ``provenance`` and the
    ``training`` summary (stop reason, message, best epoch, counts)."""
    state = net.state()
    arrays = {f"history_{k}": np.asarray(v) for k, v in history.items()}
    if state["linear"] or state["increment"]:
        arrays.update(linear=np.array(bool(state["linear"])), increment=np.array(bool(state["increment"])))
        version = FORMAT_VERSION
    else:
        version = 1  # a paper network: readable by releases that know only version 1
    with atomic_write(path) as f:
        np.savez(
            f,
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
            **arrays,  # type: ignore[arg-type]  # the stub fears it fills allow_pickle (which older numpy lacks)
        )


def load(path: str | os.PathLike) -> tuple[_native.NarxNet, dict[str, Any], dict[str, Any]]:
    """``(net, training, provenance)`` from a model file; :class:`ModelFormatError` names what is wrong."""
    fields = read_npz(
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
    )
    try:
        provenance = json.loads(str(fields["provenance"]))
        training = json.loads(str(fields["training"]))
    except ValueError as e:
        raise ModelFormatError(f"{path}: model provenance is not valid JSON: {e}") from e
    version = int(fields["format_version"])
    if version >= 2 and not {"linear", "increment"} <= set(fields):
        raise ModelFormatError(f"{path}: version {version} model file is missing 'linear' or 'increment'")
    try:
        net = _native.NarxNet.from_parts(
            int(fields["input_lags"]),
            [int(v) for v in fields["output_lags"]],
            int(fields["n_inputs"]),
            int(fields["hidden"]),
            np.ascontiguousarray(fields["weights"], dtype=np.float64),
            [float(v) for v in fields["input_min"]],
            [float(v) for v in fields["input_max"]],
            [float(v) for v in fields["output_min"]],
            [float(v) for v in fields["output_max"]],
            bool(fields["linear"]) if version >= 2 else False,
            bool(fields["increment"]) if version >= 2 else False,
        )
    except (ValueError, TypeError) as e:
        raise ModelFormatError(f"{path}: model file is inconsistent: {e}", getattr(e, "field", None)) from e
    training["history"] = {k[len("history_") :]: fields[k] for k in fields if k.startswith("history_")}
    return net, training, provenance
