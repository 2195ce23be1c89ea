"""Seeded mutants of model, ensemble and dataset files, and a crash-isolating runner for them.

Used by tests/test_loaders.py and runnable on its own (``python tests/loader_mutants.py [N]``) to
print the outcome counts. Every case is loaded in a worker subprocess (under a 3 GB address-space
limit, so a runaway allocation fails there, not on the machine); a worker that dies (abort,
segfault) is recorded as a crash for the case it was on and restarted for the rest.

Outcomes: ``refused`` (the documented error, ModelFormatError/DatasetFormatError, with a field),
``refused-unnamed`` (the documented error without a field), ``other-error`` (any other
exception), ``panic`` (a Rust PanicException), ``crash``, ``unchanged`` (loaded and behaves
exactly as the original: the mutation hit nothing that matters) and ``silent`` (loaded and
behaves differently: damage accepted).
"""

from __future__ import annotations

import io
import json
import os
import random
import subprocess
import sys
import zipfile

import numpy as np

# ---------------------------------------------------------------------------------------------
# Base files


def base_files(folder: str) -> dict[str, str]:
    """A small 1-in 4-out model (so the surrogate env takes it), an ensemble of two and a dataset."""
    from servo_pendulum.identify import Dataset, NarxEnsemble, NarxModel

    rng = np.random.default_rng(0)
    t_len = 160
    u = rng.uniform(-1, 1, (t_len, 1))
    y = np.zeros((t_len, 4))
    a = np.array([[0.9, 0.1, 0, 0], [0, 0.8, 0.1, 0], [0, 0, 0.7, 0.1], [0.05, 0, 0, 0.6]])
    for k in range(1, t_len):
        y[k] = a @ y[k - 1] + 0.3 * u[k - 1, 0]
    data = Dataset(u, y, 0.01, episode=np.repeat([0, 1], t_len // 2), metadata={"preset": "paper", "gain": [1.0] * 4})
    models = [
        NarxModel.fit_dataset(data, hidden=2, max_epochs=2, seed=s, input_lags=1, output_lags=1, threads=1)
        for s in (0, 1)
    ]
    paths = {
        "model": os.path.join(folder, "model.npz"),
        "ensemble": os.path.join(folder, "ensemble.npz"),
        "dataset": os.path.join(folder, "dataset.npz"),
    }
    models[0].save(paths["model"])
    NarxEnsemble(models, bound=([-5.0] * 4, [5.0] * 4)).save(paths["ensemble"])
    data.save(paths["dataset"])
    return paths


# ---------------------------------------------------------------------------------------------
# Mutants


def _arrays(path: str) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def _npz(arrays: dict[str, object]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def _lying_npy(shape: tuple[int, ...], payload: int) -> bytes:
    """A .npy member that declares ``shape`` (float64) but holds ``payload`` bytes of data."""
    header = f"{{'descr': '<f8', 'fortran_order': False, 'shape': {shape!r}, }}"
    header = header + " " * (118 - len(header)) + "\n"
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + bytes(payload)


def _with_member(base: bytes, name: str, member: bytes) -> bytes:
    """``base`` (an .npz) with its member ``name`` replaced by the raw ``member`` .npy bytes."""
    src = zipfile.ZipFile(io.BytesIO(base))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for info in src.infolist():
            if info.filename != name + ".npy":
                z.writestr(info.filename, src.read(info))
        z.writestr(name + ".npy", member)
    return buf.getvalue()


def _deep(n: int) -> str:
    return "[" * n + "]" * n


_BAD_NUMBERS = [np.nan, np.inf, -np.inf]
_BAD_INTS = [
    np.array(-1),
    np.array(2**63 + 10, dtype=np.uint64),
    np.array(2**62),
    np.array(10**9),
    np.array(2.5),
    np.array("3"),
    np.array([1, 2]),
    np.array(True),
]
_BAD_JSON = [
    "not json",
    "[1, 2]",
    "null",
    '"text"',
    _deep(100000),
]


def _changed(base: dict[str, object], changes: dict[str, object]) -> dict[str, object]:
    """``base`` without its checksum (a legacy file), with ``changes`` applied (None removes a key)."""
    a: dict[str, object] = {k: v for k, v in base.items() if k != "checksum"}
    for k, v in changes.items():
        if v is None:
            a.pop(k, None)
        else:
            a[k] = v
    return a


def _model_field_mutants(arr: dict[str, np.ndarray], prefix: str) -> list[tuple[str, dict[str, object]]]:
    """Each an invalid variant of the model's arrays (written without a checksum: a legacy file)."""
    out: list[tuple[str, dict[str, object]]] = []

    def put(name: str, **changes: object) -> None:
        out.append((f"{prefix}{name}", _changed(arr, changes)))

    n_out = len(arr["output_min"])
    for key in ("input_min", "input_max", "output_min", "output_max"):
        put(f"{key}-short", **{key: arr[key][:-1]})
        put(f"{key}-long", **{key: np.append(arr[key], 1.0)})
        put(f"{key}-2d", **{key: arr[key][None, :]})
        put(f"{key}-str", **{key: np.array(["a"] * len(arr[key]))})
        put(f"{key}-missing", **{key: None})
        for v in _BAD_NUMBERS:
            bad = arr[key].astype(np.float64).copy()
            bad[0] = v
            put(f"{key}-{v}", **{key: bad})
    put("in-swapped", input_min=arr["input_max"], input_max=arr["input_min"])
    put("out-swapped", output_min=arr["output_max"], output_max=arr["output_min"])
    put("out-huge-span", output_min=np.full(n_out, -1e308), output_max=np.full(n_out, 1e308))
    for key in ("hidden", "input_lags", "n_inputs"):
        for i, v in enumerate(_BAD_INTS):
            put(f"{key}-bad{i}", **{key: v})
        put(f"{key}-missing", **{key: None})
    put("hidden-zero", hidden=np.array(0))
    # 2**63 + hidden: with an even n_regressors + 1 and an even n_outputs the parameter count wraps to the true one
    put("hidden-wraps", hidden=np.array(2**63 + int(arr["hidden"]), dtype=np.uint64))
    # Output lags whose sum wraps to the true one: (2**63 + a) + (2**63 + b) = 2**64 + a + b
    lags = [int(v) for v in arr["output_lags"]]
    wrapped = [2**63 + lags[0], 2**63 + lags[1]] + lags[2:]
    put("output_lags-wraps", output_lags=np.array(wrapped, dtype=np.uint64))
    put(
        "n_inputs-zero-lags-huge",
        n_inputs=np.array(0),
        input_lags=np.array(10**9),
        input_min=np.zeros(0),
        input_max=np.zeros(0),
    )
    for i, v in enumerate(
        [
            np.array([-1] * n_out),
            np.array([2**63 + 10] * n_out, dtype=np.uint64),
            np.array([1.5] * n_out),
            np.array([1] * (n_out + 1)),
            np.array([[1] * n_out]),
            np.array(["1"] * n_out),
            np.array([10**9] * n_out),
        ]
    ):
        put(f"output_lags-bad{i}", output_lags=v)
    w = arr["weights"]
    put("weights-nan", weights=np.where(np.arange(len(w)) == 0, np.nan, w))
    put("weights-inf", weights=np.where(np.arange(len(w)) == 1, np.inf, w))
    put("weights-short", weights=w[:-1])
    put("weights-long", weights=np.append(w, 0.0))
    put("weights-2d", weights=w[None, :])
    put("weights-int", weights=np.round(w).astype(np.int64))
    put("weights-str", weights=w.astype(str))
    put("weights-complex", weights=w.astype(np.complex128))
    put("weights-f4", weights=w.astype(np.float32))
    put("weights-missing", weights=None)
    for key in ("linear", "increment"):
        put(f"{key}-str", **{key: np.array("False")}, format_version=np.array(2))
        put(f"{key}-int2", **{key: np.array(2)}, format_version=np.array(2))
        put(f"{key}-float", **{key: np.array(0.5)}, format_version=np.array(2))
        put(f"{key}-array", **{key: np.array([False, True])}, format_version=np.array(2))
    put("v2-missing-linear", format_version=np.array(2), linear=None, increment=np.array(False))
    for i, v in enumerate([np.array("2"), np.array(1.5), np.array([1, 2]), np.array(3), np.array(-1), None]):
        put(f"format_version-bad{i}", format_version=v)
    for i, v in enumerate([np.array(7), np.array(["servo-pendulum-narx"] * 2), np.array(b"servo-pendulum-narx"), None]):
        put(f"format-bad{i}", format=v)
    for key in ("provenance", "training"):
        for i, text in enumerate(_BAD_JSON):
            put(f"{key}-json{i}", **{key: np.array(text)})
        put(f"{key}-int", **{key: np.array(3)})
    for i, ds in enumerate(
        [
            [1],
            {"dt": "0.01"},
            {"dt": float("nan")},
            {"dt": -1.0},
            {"dt": 0},
            {"preset": 3},
            {"overrides": [1]},
            {"overrides": {"M": "x"}},
            {"overrides": {"M": float("inf")}},
        ]
    ):
        prov = json.loads(str(arr["provenance"]))
        prov["dataset"] = ds
        put(f"provenance-dataset{i}", provenance=np.array(json.dumps(prov)))
    for i, tr in enumerate(
        [
            {"best_epoch": "x"},
            {"best_epoch": 1.5},
            {"counts": {"a": 1}},
            {"counts": [1, "x"]},
            {"stop_reason": [1]},
            {"test_indices": [1.5]},
            {"validation_indices": "abc"},
            {"message": {"a": 1}},
            {"best_epoch": 2**70},
        ]
    ):
        training = json.loads(str(arr["training"]))
        training.update(tr)
        put(f"training-field{i}", training=np.array(json.dumps(training)))
    put("history-obj-ish", history_perf=np.array(["x", "y"]))
    put("history-length", history_perf=arr["history_perf"][:-1])
    return out


def model_mutants(path: str, rng: random.Random, n_flips: int) -> list[tuple[str, bytes]]:
    arr = _arrays(path)
    raw = open(path, "rb").read()
    out = [(name, _npz(a)) for name, a in _model_field_mutants(arr, "model:")]
    out.append(("model:lying-shape", _with_member(raw, "weights", _lying_npy((2**27,), 1000))))
    out.append(("model:lying-shape-huge", _with_member(raw, "weights", _lying_npy((2**40,), 10))))
    bomb = io.BytesIO()  # 128 MB of zeros deflated to ~130 kB (under the 2 GiB limit: read, then refused)
    np.savez_compressed(bomb, **{**{k: v for k, v in arr.items() if k != "checksum"}, "history_perf": np.zeros(2**24)})
    out.append(("model:bomb-history", bomb.getvalue()))
    out.append(("model:not-zip", b"PK\x03\x04" + bytes(100)))
    out.append(("model:truncated", raw[: len(raw) // 2]))
    out.append(("model:empty", b""))
    out.append(("model:npy", _single_npy()))
    out.extend(_flips("model", raw, rng, n_flips))
    out.extend(_array_flips("model", path, rng, n_flips))
    return out


def _single_npy() -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.zeros(3))
    return buf.getvalue()


def _flips(kind: str, raw: bytes, rng: random.Random, n: int) -> list[tuple[str, bytes]]:
    out = []
    for _ in range(n):
        pos = rng.randrange(len(raw))
        bit = 1 << rng.randrange(8)
        b = bytearray(raw)
        b[pos] ^= bit
        out.append((f"{kind}:flip@{pos}^{bit}", bytes(b)))
    return out


def _array_flips(kind: str, path: str, rng: random.Random, n: int) -> list[tuple[str, bytes]]:
    """One bit flipped in one array's data, the file rewritten consistently (its zip CRCs right, any
    checksum array kept as it was): damage only an integrity check can see."""
    arr = _arrays(path)
    keys = sorted(k for k, v in arr.items() if k != "checksum" and v.nbytes > 0 and v.dtype.kind in "fiub")
    out = []
    for _ in range(n):
        key = rng.choice(keys)
        a = arr[key].copy()
        raw = bytearray(a.tobytes())
        pos, bit = rng.randrange(len(raw)), 1 << rng.randrange(8)
        raw[pos] ^= bit
        out.append(
            (
                f"{kind}:array-flip-{key}@{pos}^{bit}",
                _npz({**arr, key: np.frombuffer(bytes(raw), a.dtype).reshape(a.shape)}),
            )
        )
    return out


def _member_bytes(model_arrays: dict[str, object]) -> np.ndarray:
    return np.frombuffer(_npz(model_arrays), dtype=np.uint8)


def ensemble_mutants(path: str, rng: random.Random, n_flips: int) -> list[tuple[str, bytes]]:
    arr = _arrays(path)
    raw = open(path, "rb").read()
    base = {k: v for k, v in arr.items() if k != "checksum"}
    out: list[tuple[str, bytes]] = []

    def put(name: str, **changes: object) -> None:
        out.append((f"ensemble:{name}", _npz(_changed(base, changes))))

    for i, v in enumerate(_BAD_INTS + [np.array(0), np.array(3)]):
        put(f"n_members-bad{i}", n_members=v)
    n_y = base["bound"].shape[1]
    for i, v in enumerate(
        [
            np.full((2, n_y), np.nan),
            np.stack([np.full(n_y, 5.0), np.full(n_y, -5.0)]),
            np.zeros((3, n_y)),
            np.array(["a"] * n_y),
            np.zeros((2, n_y + 1)),
        ]
    ):
        put(f"bound-bad{i}", bound=v)
    put("member-str", member_0=np.array("abc"))
    put("member-int64", member_0=base["member_0"].astype(np.int64))
    put("member-missing", member_1=None)
    put("provenance-deep", provenance=np.array(_deep(100000)))
    put("provenance-list", provenance=np.array("[1]"))
    member = _arrays_from_bytes(base["member_0"].tobytes())
    for name, a in _model_field_mutants(member, "")[::6]:
        put(f"member0-{name}", member_0=_member_bytes(a))
    out.extend(_flips("ensemble", raw, rng, n_flips))
    out.extend(_array_flips("ensemble", path, rng, n_flips))
    return out


def _arrays_from_bytes(raw: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(raw), allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def dataset_mutants(path: str, rng: random.Random, n_flips: int) -> list[tuple[str, bytes]]:
    arr = _arrays(path)
    raw = open(path, "rb").read()
    base = {k: v for k, v in arr.items() if k != "checksum"}
    out: list[tuple[str, bytes]] = []

    def put(name: str, **changes: object) -> None:
        out.append((f"dataset:{name}", _npz(_changed(base, changes))))

    u, y, t, ep = base["u"], base["y"], base["t"], base["episode"]
    for key, a in (("u", u), ("y", y), ("t", t)):
        for v in _BAD_NUMBERS:
            bad = a.astype(np.float64).copy()
            bad.flat[3] = v
            put(f"{key}-{v}", **{key: bad})
        put(f"{key}-short", **{key: a[:-1]})
        put(f"{key}-str", **{key: a.astype(str)})
        put(f"{key}-complex", **{key: a.astype(np.complex128)})
        put(f"{key}-3d", **{key: a[None]})
        put(f"{key}-missing", **{key: None})
    put("u-empty", u=np.zeros((0, 1)), y=np.zeros((0, 4)), t=np.zeros(0), episode=np.zeros(0, dtype=np.int64))
    put("episode-nan", episode=np.where(np.arange(len(ep)) == 5, np.nan, ep.astype(np.float64)))
    put("episode-float", episode=ep.astype(np.float64) + 0.5)
    put("episode-uint-huge", episode=np.full(len(ep), 2**63 + 10, dtype=np.uint64))
    put("episode-decreasing", episode=ep[::-1].copy())
    put("episode-str", episode=ep.astype(str))
    put("episode-short", episode=ep[:-1])
    for i, v in enumerate(
        [
            np.array(np.nan),
            np.array(-0.01),
            np.array(0.0),
            np.array(np.inf),
            np.array("0.01"),
            np.array([0.01, 0.02]),
            None,
        ]
    ):
        put(f"dt-bad{i}", dt=v)
    for i, text in enumerate(_BAD_JSON):
        put(f"metadata-json{i}", metadata=np.array(text))
    for i, md in enumerate(
        [
            {"gain": "x"},
            {"gain": [1, "x"]},
            {"episode_gains": [[1.0]]},
            {"episode_gains": "x"},
            {"max_voltage": "x"},
            {"gain": [float("nan")] * 4},
        ]
    ):
        put(f"metadata-field{i}", metadata=np.array(json.dumps(md)))
    put("w-wrong-shape", w=np.zeros((len(u), 2)))
    put("w-nan", w=np.full(u.shape, np.nan))
    for i, v in enumerate([np.array("2"), np.array(2), None]):
        put(f"format_version-bad{i}", format_version=v)
    put("lying-shape", **{})
    out[-1] = ("dataset:lying-shape", _with_member(raw, "u", _lying_npy((2**27, 1), 1000)))
    out.extend(_flips("dataset", raw, rng, n_flips))
    out.extend(_array_flips("dataset", path, rng, n_flips))
    return out


def all_mutants(paths: dict[str, str], seed: int = 13, n_flips: int = 60) -> list[tuple[str, bytes]]:
    rng = random.Random(seed)
    return (
        model_mutants(paths["model"], rng, n_flips)
        + ensemble_mutants(paths["ensemble"], rng, n_flips // 2)
        + dataset_mutants(paths["dataset"], rng, n_flips // 2)
    )


# ---------------------------------------------------------------------------------------------
# The worker: loads each case and compares what loaded with the original


def _fingerprint_model(m) -> bytes:
    """Everything a user of a model sees, as bytes: structure, a free run, the env's first steps."""
    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401

    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, (30, m.n_inputs))
    y0 = np.zeros((max(m.max_lag, 1), m.n_outputs))
    parts = [
        repr(m).encode(),
        json.dumps([m.provenance, m.best_epoch, m.stop_reason, m.message, m.counts], sort_keys=True).encode(),
        m._net.state()["weights"].tobytes(),
        np.asarray(m.simulate(u, y0)).tobytes(),
        b"".join(np.asarray(v).tobytes() for _, v in sorted(m.history.items())),
        m.test_indices.tobytes() + m.validation_indices.tobytes(),
    ]
    env = gym.make("ServoPendulumSurrogate-v0", model=m, disable_env_checker=True)
    obs, _ = env.reset(seed=0)
    parts.append(np.asarray(obs).tobytes())
    for _ in range(3):
        obs, r, term, trunc, info = env.step(np.array([0.5], dtype=np.float32))
        parts.append(np.asarray(obs).tobytes() + repr((r, term, trunc)).encode())
    env.close()
    return b"\n".join(parts)


def _fingerprint_ensemble(e) -> bytes:
    u = np.random.default_rng(1).uniform(-1, 1, (30, e.n_inputs))
    y0 = np.zeros((e.max_lag, e.n_outputs))
    bound = b"" if e.bound is None else np.stack(e.bound).tobytes()
    return b"\n".join(
        [repr(e).encode(), json.dumps(e.provenance, sort_keys=True).encode(), bound, e.simulate(u, y0).tobytes()]
        + [_fingerprint_model(m) for m in e.members]
    )


def _fingerprint_dataset(d) -> bytes:
    parts = [repr(d).encode(), json.dumps(d.metadata, sort_keys=True).encode(), repr(d.dt).encode()]
    parts += [np.asarray(a).tobytes() + repr(np.asarray(a).dtype).encode() for a in (d.u, d.y, d.t, d.episode)]
    parts.append(b"" if d.w is None else d.w.tobytes())
    parts.append(repr([len(e) for e in d.episodes()]).encode())
    g = d.episode_gains()
    parts.append(b"" if g is None else g.tobytes())
    return b"\n".join(parts)


def _load(kind: str, path: str):
    from servo_pendulum.identify import Dataset, NarxEnsemble, NarxModel

    if kind == "model":
        return _fingerprint_model(NarxModel.load(path))
    if kind == "ensemble":
        return _fingerprint_ensemble(NarxEnsemble.load(path))
    return _fingerprint_dataset(Dataset.load(path))


def worker() -> None:
    import resource

    import gymnasium  # noqa: F401

    from servo_pendulum.errors import DatasetFormatError, ModelFormatError

    limit = 3 * 2**30
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    sys.setrecursionlimit(3000)
    refs: dict[str, bytes] = {}
    for line in sys.stdin:
        kind, path, ref = json.loads(line)
        if kind not in refs:
            refs[kind] = _load(kind, ref)
        try:
            got = _load(kind, path)
            outcome, detail = ("unchanged" if got == refs[kind] else "silent"), ""
        except (ModelFormatError, DatasetFormatError) as e:
            outcome = "refused" if e.field else "refused-unnamed"
            detail = f"{type(e).__name__}[{e.field}]: {str(e)[-160:]}"
        except Exception as e:  # noqa: BLE001 (classifying every failure is the point)
            outcome, detail = "other-error", f"{type(e).__name__}: {str(e)[:160]}"
        except BaseException as e:  # PanicException derives from BaseException
            kind_name = type(e).__name__
            outcome = "panic" if kind_name == "PanicException" else "other-error"
            detail = f"{kind_name}: {str(e)[:160]}"
        sys.stdout.write(json.dumps([outcome, detail]) + "\n")
        sys.stdout.flush()


def feed(proc: subprocess.Popen, lines: list[str]) -> None:
    """Write ``lines`` to the worker's stdin from a thread, then close it: written all at once, more
    than a pipe holds (64 kB) would block the parent while the worker blocks on its full stdout."""
    import threading

    def write() -> None:
        assert proc.stdin is not None
        try:
            proc.stdin.write("".join(line + "\n" for line in lines))
            proc.stdin.close()
        except (BrokenPipeError, OSError):  # the worker died: the reader sees it
            pass

    threading.Thread(target=write, daemon=True).start()


def run(cases: list[tuple[str, bytes]], folder: str, refs: dict[str, str], timeout: float = 120.0) -> list[dict]:
    """Each case's outcome, loading every case in a worker subprocess (restarted after a crash)."""
    jobs = []
    for i, (name, data) in enumerate(cases):
        path = os.path.join(folder, f"case{i}.npz")
        with open(path, "wb") as f:
            f.write(data)
        kind = name.split(":")[0]
        jobs.append((name, kind, path))
    results: list[dict] = []
    env = {**os.environ, "PYTHONHASHSEED": "0", "RUST_BACKTRACE": "0"}
    while len(results) < len(jobs):
        proc = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        assert proc.stdin is not None and proc.stdout is not None
        todo = jobs[len(results) :]
        feed(proc, [json.dumps([kind, path, refs[kind]]) for _, kind, path in todo])
        crashed = False
        for _ in todo:
            line = proc.stdout.readline()
            if not line:
                crashed = True
                break
            outcome, detail = json.loads(line)
            results.append({"case": jobs[len(results)][0], "outcome": outcome, "detail": detail})
        proc.wait(timeout)
        err = proc.stderr.read() if proc.stderr else ""
        if crashed:
            results.append(
                {
                    "case": jobs[len(results)][0],
                    "outcome": "crash",
                    "detail": f"exit {proc.returncode}: {err.strip()[-200:]}",
                }
            )
    return results


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        worker()
        sys.exit(0)
    import collections
    import tempfile

    n_flips = int(sys.argv[1]) if len(sys.argv) > 1 else 60
    with tempfile.TemporaryDirectory() as tmp:
        refs = base_files(tmp)
        cases = all_mutants(refs, n_flips=n_flips)
        results = run(cases, tmp, refs)
    counts = collections.Counter(r["outcome"] for r in results)
    by_kind = collections.Counter((r["case"].split(":")[0], r["outcome"]) for r in results)
    print(f"{len(results)} mutants: {dict(counts)}")
    for k, v in sorted(by_kind.items()):
        print(f"  {k[0]:9s} {k[1]:16s} {v}")
    for r in results:
        if r["outcome"] not in ("refused", "unchanged"):
            print(f"{r['outcome']:16s} {r['case']:40s} {r['detail'][:150]}")
