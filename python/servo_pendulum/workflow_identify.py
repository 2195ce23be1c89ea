"""``servo-pendulum identify``: :func:`servo_pendulum.identify.fit` on logged data read from a file.

    from pathlib import Path
    from servo_pendulum.workflow_config import IdentifyConfig
    from servo_pendulum.workflow_identify import identify_data

    run = identify_data(IdentifyConfig(
        data=Path("cascaded_tanks.csv"), input=("uEst",), output=("yEst",), dt=4.0,
        test_input=("uVal",), test_output=("yVal",), out=Path("runs/tanks")))
    run.report["records"]["test"]["ensemble"]["free_run"]["rmse"]   # one per output

The estimation record (``data``) is a CSV file with a header row (columns chosen by name or
0-based index; trailing commas, empty columns and blank lines are ignored) or a Dataset ``.npz``
(:class:`~servo_pendulum.identify.Dataset`; columns by the names its metadata stores). The
ensemble is trained on it alone; the test record, when given, is only scored. Written to ``out``:
``model.npz`` (:meth:`NarxEnsemble.save`), ``report.json`` (format :data:`REPORT_FORMAT`),
``report.md``, ``free_run.png`` and ``manifest.json``. Every problem with the input is a
:class:`~servo_pendulum.errors.DataError` or :class:`~servo_pendulum.errors.ConfigError` naming it.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_pendulum import limits
from servo_pendulum.errors import ConfigError, DataError, DatasetFormatError

from .workflow_config import IdentifyConfig, write_manifest

REPORT_FORMAT = "servo-pendulum-identify-report"
REPORT_VERSION = 1
#: ``--quick``: a shrunken recipe (one member kind, two members, a short curriculum) that runs in
#: a second or two, for tests and a first look at a file; options given explicitly override it.
QUICK: dict[str, Any] = {"members": 2, "configs": ((3, 3, 3),), "curriculum": ((10, 10), (None, 20))}
#: The members' free-run band drawn and reported (quantiles).
BAND = (0.1, 0.9)
ARX_WHY = (
    "the largest input and output lags of the recipe's member configurations, so that ARX sees the "
    "same past as the largest member; chosen from the recipe, not from any record's errors"
)


def _log(text: str) -> None:
    print(text, file=sys.stderr)


# Reading ----------------------------------------------------------------------------------------


@dataclass
class Record:
    """Columns read from one file: episodes of ``(u (T, n_u), y (T, n_y))``, the column names, the
    file's sample time [s] (a Dataset's; None for a CSV file)."""

    path: Path
    inputs: list[str]
    outputs: list[str]
    episodes: list[tuple[np.ndarray, np.ndarray]]
    dt: float | None = None

    @property
    def n_samples(self) -> int:
        return sum(len(u) for u, _ in self.episodes)

    def describe(self) -> str:
        n = len(self.episodes)
        return f"{self.path} ({', '.join(self.inputs)} -> {', '.join(self.outputs)}, {self.n_samples} samples" + (
            f", {n} episodes)" if n > 1 else ")"
        )


def _is_npz(path: Path) -> bool:
    if path.suffix.lower() == ".npz":
        return True
    with open(path, "rb") as f:
        return f.read(4) == b"PK\x03\x04"  # a zip archive, whatever its name


def _csv_table(path: Path, flag: str, field_: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The header (cells stripped) and the data rows with their line numbers; blank rows (no cell
    holding anything) are dropped."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            rows = [(reader.line_num, row) for row in reader]
    except UnicodeDecodeError as e:
        raise DataError(f"{flag} {path}: not a text CSV file (undecodable byte at offset {e.start})", field_) from e
    except csv.Error as e:
        raise DataError(f"{flag} {path}: unreadable CSV: {e}", field_) from e
    rows = [(n, [c.strip() for c in row]) for n, row in rows if any(c.strip() for c in row)]
    if not rows:
        raise DataError(f"{flag} {path}: the file holds no header row and no data", field_)
    header = list(rows[0][1])
    while header and not header[-1]:
        header.pop()  # a trailing comma is no column
    names = [h for h in header if h]
    if all(_number(h) is not None for h in names):
        raise DataError(
            f"{flag} {path}: the first row ({', '.join(names[:4])}{', ...' if len(names) > 4 else ''}) holds numbers, "
            "not column names: the CSV file needs a header row",
            field_,
        )
    return header, rows[1:]


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _resolve(spec: str, names: list[str], path: Path, flag: str, field_: str) -> int:
    """The index of column ``spec`` (a name, or a 0-based index) among ``names``."""
    spec = spec.strip()
    hits = [i for i, n in enumerate(names) if n == spec and n]
    if len(hits) > 1:
        raise DataError(f"{flag}: column {spec!r} appears {len(hits)} times in {path}; choose it by index", field_)
    if hits:
        return hits[0]
    available = ", ".join(n for n in names if n) or "none"
    if spec.isdigit():
        if int(spec) < len(names):
            return int(spec)
        raise DataError(
            f"{flag}: no column {spec} in {path}: it has {len(names)} columns (0-based indices); its columns: {available}",
            field_,
        )
    raise DataError(f"{flag}: no column {spec!r} in {path}; its columns: {available}", field_)


def _csv_column(
    path: Path, rows: list[tuple[int, list[str]]], index: int, name: str, flag: str, field_: str
) -> np.ndarray:
    cells = [row[index] if index < len(row) else "" for _, row in rows]
    end = len(cells)
    while end and not cells[end - 1]:
        end -= 1  # a shorter column: empty cells at the end only
    if end == 0:
        raise DataError(f"{flag}: column {name!r} of {path} holds no values", field_)
    values = np.empty(end)
    for k in range(end):
        line, cell = rows[k][0], cells[k]
        where = f"sample {k} (line {line} of {path})"
        if not cell:
            raise DataError(f"{flag}: column {name!r} is empty at {where}", field_)
        v = _number(cell)
        if v is None:
            raise DataError(f"{flag}: column {name!r} holds {cell!r} at {where}, not a number", field_)
        if not math.isfinite(v):
            raise DataError(
                f"{flag}: column {name!r} holds {cell} at {where}; identification needs finite values", field_
            )
        values[k] = v
    return values


def _read_csv(
    path: Path, flag: str, specs: Mapping[str, tuple[Sequence[str], str]]
) -> dict[str, tuple[list[str], np.ndarray]]:
    """For each field (``"input"``, ``"output"``, ...; its option's flag beside the columns): the
    chosen columns' names and values (T, n). ``flag`` (``--data``, ``--test``) names the file."""
    header, rows = _csv_table(path, flag, flag.lstrip("-"))
    out: dict[str, tuple[list[str], np.ndarray]] = {}
    lengths: dict[str, int] = {}
    for name_, (columns, option) in specs.items():
        idx = [_resolve(s, header, path, option, name_) for s in columns]
        names = [header[i] or f"column {i}" for i in idx]
        cols = [_csv_column(path, rows, i, n, option, name_) for i, n in zip(idx, names)]
        lengths.update({n: len(v) for n, v in zip(names, cols)})
        if len(set(lengths.values())) > 1:
            sizes = ", ".join(f"{n} {k}" for n, k in lengths.items())
            raise DataError(f"{flag} {path}: the chosen columns have different lengths ({sizes} samples)", name_)
        out[name_] = (names, np.column_stack(cols))
    return out


def _read_npz(path: Path, flag: str, specs: Mapping[str, tuple[Sequence[str] | None, str]]):
    """Like :func:`_read_csv` for a Dataset ``.npz``; ``None`` columns: its own u (inputs) or y
    (outputs). Returns the names per field, the episodes and the dataset's dt [s]."""
    from servo_pendulum.identify import Dataset

    try:
        data = Dataset.load(path)
    except DatasetFormatError as e:
        raise DatasetFormatError(f"{flag} {e}", e.field or flag.lstrip("-")) from e
    meta = data.metadata
    u_names = [str(n) for n in meta.get("input_names", [])]
    y_names = [str(n) for n in meta.get("output_names", [])]
    if len(u_names) != data.u.shape[1]:
        u_names = [f"u{i}" for i in range(data.u.shape[1])]
    if len(y_names) != data.y.shape[1]:
        y_names = [f"y{i}" for i in range(data.y.shape[1])]
    names = u_names + y_names
    chosen: dict[str, tuple[list[str], list[int]]] = {}
    for role, (columns, flag) in specs.items():
        if columns is None:  # the Dataset's own inputs or outputs
            idx = list(range(len(u_names))) if role.endswith("input") else list(range(len(u_names), len(names)))
        else:
            idx = [_resolve(s, names, path, flag, role) for s in columns]
        chosen[role] = ([names[i] for i in idx], idx)
    episodes = []
    for ep in data.episodes():
        part = np.hstack([ep.u, ep.y])
        episodes.append(tuple(part[:, idx] for _, idx in chosen.values()))
    return {role: names_ for role, (names_, _) in chosen.items()}, episodes, data.dt


def read_record(
    path: Path,
    inputs: Sequence[str] | None,
    outputs: Sequence[str] | None,
    *,
    role: str = "data",
) -> Record:
    """The input and output columns of ``path`` (a CSV file with a header row, or a Dataset
    ``.npz``). ``role`` (``"data"`` or ``"test"``) names the options in messages."""
    prefix = "" if role == "data" else "test_"
    flag = f"--{role}"
    if not path.exists():
        raise DataError(f"{flag} {path}: no such file", role)
    if not path.is_file():
        raise DataError(f"{flag} {path}: not a file", role)
    fields = {f"{prefix}input": inputs, f"{prefix}output": outputs}
    try:
        if _is_npz(path):
            specs_n = {k: (v, f"--{k.replace('_', '-')}") for k, v in fields.items()}
            names, episodes, dt = _read_npz(path, flag, specs_n)
            u_names, y_names = names[f"{prefix}input"], names[f"{prefix}output"]
        else:
            for k, v in fields.items():
                if v is None:
                    raise ConfigError(
                        f"--{k.replace('_', '-')} is required for the CSV file {path}: name its columns", k
                    )
            specs = {k: (tuple(v or ()), f"--{k.replace('_', '-')}") for k, v in fields.items()}
            cols = _read_csv(path, flag, specs)
            (u_names, u), (y_names, y) = cols[f"{prefix}input"], cols[f"{prefix}output"]
            episodes, dt = [(u, y)], None
    except OSError as e:  # unreadable (permissions, I/O): one line, not a traceback
        raise DataError(f"{flag} {path}: cannot read it ({e.strerror or e})", role) from e
    both = sorted(set(u_names) & set(y_names))
    if both:
        raise ConfigError(f"{flag} {path}: column {both[0]!r} is both an input and an output", f"{prefix}output")
    if not u_names or not y_names:
        raise ConfigError(f"{flag} {path}: at least one input and one output column are needed", f"{prefix}input")
    return Record(path, u_names, y_names, [(np.ascontiguousarray(u), np.ascontiguousarray(y)) for u, y in episodes], dt)


# Scoring ----------------------------------------------------------------------------------------


def _finite_or_none(value):
    """JSON has no inf/NaN: a diverged free run's figures are written as null."""
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value


def _summary(y: np.ndarray, y_hat: np.ndarray, names: list[str]) -> dict[str, Any]:
    from servo_pendulum.identify import metrics

    with np.errstate(all="ignore"):
        s = metrics.summary(y, y_hat, names)
    return {"rmse": s["rmse"], "fit_percent": s["fit_percent"], "nrmse_range": s["nrmse_range"]}


@dataclass
class _Scored:
    """A model's one-step and free-run predictions on the episodes ``kept`` of a record (those
    longer than its lag L), each aligned with that episode's ``y[L:]``."""

    lag: int
    kept: list[int]
    one_step: list[np.ndarray]
    free_run: list[np.ndarray]
    band: list[np.ndarray] | None = None  # (2, T - L, n_y) per episode

    def report(self, record: Record) -> dict[str, Any]:
        y = np.vstack([record.episodes[i][1][self.lag :] for i in self.kept])
        return {
            "first_sample": self.lag,
            "n_scored": len(y),
            "episodes_scored": len(self.kept),
            "one_step": _summary(y, np.vstack(self.one_step), record.outputs),
            "free_run": _summary(y, np.vstack(self.free_run), record.outputs),
        }


def _score(model, record: Record, role: str, members: Callable | None = None) -> _Scored:
    """One-step (``model.predict(u, y)``) and free run (``model.simulate(u, y[:L])``) per episode
    longer than L; with ``members`` (the ensemble's ``simulate_members``), the free run is their
    median (exactly what ``simulate`` returns) and the band their :data:`BAND` quantiles."""
    L = model.max_lag
    kept = [i for i, (u, _) in enumerate(record.episodes) if len(u) > L]
    if not kept:
        longest = max(len(u) for u, _ in record.episodes)
        raise DataError(
            f"--{role} {record.path}: {longest} samples are too short for the model's lags (it needs more than "
            f"L = {L})",
            role,
        )
    one, free, band = [], [], []
    for i in kept:
        u, y = record.episodes[i]
        one.append(model.predict(u, y))
        if members is None:
            free.append(model.simulate(u, y[:L]))
        else:
            runs = members(u, y[:L])
            free.append(np.median(runs, axis=0))
            band.append(np.quantile(runs, BAND, axis=0))
    return _Scored(L, kept, one, free, band if members is not None else None)


# The run ----------------------------------------------------------------------------------------


@dataclass
class IdentifyRun:
    """What :func:`identify_data` made: the ensemble, the report (the dict of ``report.json``), its
    Markdown, the wall time [s], the folder and the files written."""

    model: Any
    report: dict[str, Any]
    markdown: str
    wall_seconds: float
    out: Path
    outputs: list[Path] = field(default_factory=list)

    @property
    def model_path(self) -> Path:
        return self.out / "model.npz"


def _check(c: IdentifyConfig) -> None:
    """The options that need no data, checked before any file is read or any member trained."""
    if c.data is None:
        raise ConfigError("--data is required: the estimation record (a CSV file or a Dataset .npz)", "data")
    if c.dt is not None:
        try:
            dt = float(c.dt)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"--dt must be a number of seconds, got {c.dt!r}", "dt") from e
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigError(f"--dt must be positive and finite [s], got {c.dt}", "dt")
    for name in ("members", "workers"):
        v = getattr(c, name)
        if v is not None and (not limits.whole(v) or v < 1):
            raise ConfigError(f"--{name} must be a positive integer, got {v}", name)
    if c.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {c.seed}", "seed")
    if c.arx_lags is not None and (len(c.arx_lags) != 2 or min(c.arx_lags) < 0 or max(c.arx_lags) < 1):
        raise ConfigError(f"--arx-lags must be two lags (input, output) >= 0, not both 0, got {c.arx_lags}", "arx_lags")


def _writable(out: Path) -> None:
    """Fail before training, not after, when the results cannot be written."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: not a writable folder (a file of that name is there)", "out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out):
            pass
    except OSError as e:
        raise ConfigError(f"--out {out}: not a writable folder ({e.strerror or e})", "out") from e


def _recipe(c: IdentifyConfig) -> dict[str, Any]:
    """``identify.fit``'s keyword arguments that shrink or spread the recipe (``--quick`` and the
    options given)."""
    kw: dict[str, Any] = dict(QUICK) if c.quick else {}
    for name in ("members", "configs", "curriculum", "workers"):
        v = getattr(c, name)
        if v is not None:
            kw[name] = list(v) if isinstance(v, tuple) else v
    return kw


def _test_record(c: IdentifyConfig, data: Record) -> Record | None:
    if c.test is None and c.test_input is None and c.test_output is None:
        return None
    path = c.test if c.test is not None else c.data
    assert path is not None
    test = read_record(
        path,
        c.test_input if c.test_input is not None else c.input,
        c.test_output if c.test_output is not None else c.output,
        role="test",
    )
    if (len(test.inputs), len(test.outputs)) != (len(data.inputs), len(data.outputs)):
        raise ConfigError(
            f"the test record has {len(test.inputs)} input(s) and {len(test.outputs)} output(s) "
            f"({', '.join(test.inputs)} -> {', '.join(test.outputs)}), the estimation record "
            f"{len(data.inputs)} and {len(data.outputs)}",
            "test_input",
        )
    if test.dt is not None and data.dt is not None and not math.isclose(test.dt, data.dt, rel_tol=1e-12):
        raise DataError(
            f"the test record's dt ({test.dt} s) differs from the estimation record's ({data.dt} s)", "test"
        )
    return test


def _sample_time(c: IdentifyConfig, data: Record) -> float:
    if c.dt is None:
        if data.dt is None:
            raise ConfigError(
                f"--dt (the sample period [s]) is required: the CSV file {data.path} holds no sample time", "dt"
            )
        return data.dt
    if data.dt is not None and not math.isclose(float(c.dt), data.dt, rel_tol=1e-12):
        raise ConfigError(f"--dt {c.dt} s contradicts the dataset {data.path}, sampled every {data.dt} s", "dt")
    return float(c.dt)


def _max_lag_bound(c: IdentifyConfig, kw: dict[str, Any]) -> int:
    """The largest lag the ensemble or the ARX can have (the recipe may cap the ensemble's lower)."""
    from servo_pendulum.identify.fit import CONFIGS

    configs = kw.get("configs") or CONFIGS
    return max([max(int(a), int(b)) for a, b, _ in configs] + list(c.arx_lags or ()))


def identify_data(config: IdentifyConfig) -> IdentifyRun:
    """``servo-pendulum identify``: read the records, train with ``identify.fit`` on the estimation
    record, fit the ARX beside it, score both, write ``out`` (module docstring)."""
    from servo_pendulum.identify import ArxModel
    from servo_pendulum.identify import fit as fit_ensemble

    c = config
    start = time.perf_counter()
    _check(c)
    assert c.data is not None
    data = read_record(c.data, c.input, c.output, role="data")
    dt = _sample_time(c, data)
    test = _test_record(c, data)
    kw = _recipe(c)
    if test is not None:
        # Before training: an episode no longer than the lags is left out of the scores, all of them is an error.
        longest, lag = max(len(u) for u, _ in test.episodes), _max_lag_bound(c, kw)
        if longest <= lag:
            raise DataError(f"--test {test.path}: {longest} samples are too short for the lags (up to {lag})", "test")
    _writable(c.out)

    _log(f"estimation record: {data.describe()}, dt = {dt:g} s")
    if test is not None:
        _log(f"test record (scored only): {test.describe()}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        pairs = data.episodes
        try:
            ens = fit_ensemble(pairs, None, dt=dt, seed=c.seed, progress=c.progress, **kw)
        except DataError as e:  # too short for the lags: say which file
            raise DataError(f"--data {data.path}: {e}", e.field) from e
        fit_wall = time.perf_counter() - t0
        prov = ens.provenance
        if c.arx_lags is not None:
            arx_lags, arx_why = (int(c.arx_lags[0]), int(c.arx_lags[1])), "given (--arx-lags)"
        else:
            arx_lags = (max(a for a, _, _ in prov["configs"]), max(b for _, b, _ in prov["configs"]))
            arx_why = ARX_WHY
        u_all = np.vstack([u for u, _ in pairs])
        y_all = np.vstack([y for _, y in pairs])
        episode = np.concatenate([np.full(len(u), i) for i, (u, _) in enumerate(pairs)]) if len(pairs) > 1 else None
        arx = ArxModel.fit(u_all, y_all, input_lags=arx_lags[0], output_lags=arx_lags[1], episode=episode, dt=dt)
    # The library's warnings (rank, validation, overflow) go into the report; deprecations are not ours to report.
    notes = sorted(
        {f"{w.category.__name__}: {w.message}" for w in caught if issubclass(w.category, (UserWarning, RuntimeWarning))}
    )
    for n in notes:
        _log(f"warning: {n}")

    records = {"estimation": data} if test is None else {"estimation": data, "test": test}
    scored: dict[str, dict[str, _Scored]] = {}
    for name, rec in records.items():
        role = "data" if name == "estimation" else "test"
        scored[name] = {"ensemble": _score(ens, rec, role, ens.simulate_members), "arx": _score(arx, rec, role)}

    out = c.out
    outputs = [out / "model.npz", out / "report.json", out / "report.md"]
    ens.save(outputs[0])
    report: dict[str, Any] = {
        "format": REPORT_FORMAT,
        "format_version": REPORT_VERSION,
        "dt": dt,
        "records": {
            name: {
                "file": str(rec.path),
                "inputs": rec.inputs,
                "outputs": rec.outputs,
                "n_samples": rec.n_samples,
                "n_episodes": len(rec.episodes),
                "role": "trained on" if name == "estimation" else "scored only",
                **{model: s.report(rec) for model, s in scored[name].items()},
            }
            for name, rec in records.items()
        },
        "model": {
            "file": "model.npz",
            "n_members": ens.n_members,
            "max_lag": ens.max_lag,
            "input_lags": ens.input_lags,
            "output_lags": ens.output_lags,
            "band": list(BAND),
        },
        "recipe": {
            k: prov.get(k)
            for k in (
                "recipe",
                "recipe_version",
                "configs",
                "config_note",
                "members_per_config",
                "member_seeds",
                "curriculum",
                "member_horizons",
                "fit",
                "refine",
                "bound",
                "combination",
                "why",
                "workers",
                "seed",
            )
        },
        "arx": {"input_lags": arx_lags[0], "output_lags": arx_lags[1], "max_lag": arx.max_lag, "why": arx_why},
        "warnings": notes,
        "wall_seconds": {"fit": fit_wall},
    }
    if c.plot:
        from servo_pendulum.plots import plot_free_run

        panels = []
        for name, rec in records.items():
            s_ens, s_arx = scored[name]["ensemble"], scored[name]["arx"]
            # The first episode both scored (the longer lag scores a subset of the other's).
            first = min(set(s_ens.kept) & set(s_arx.kept))
            e_ens, e_arx = s_ens.kept.index(first), s_arx.kept.index(first)
            y = rec.episodes[first][1]
            label = f"{name}: {rec.path.name} ({', '.join(rec.inputs)} -> {', '.join(rec.outputs)})"
            if len(rec.episodes) > 1:
                label += f", episode {first + 1} of {len(rec.episodes)}"
            panels.append(
                {
                    "label": label,
                    "dt": dt,
                    "y": y,
                    "names": rec.outputs,
                    "ensemble": (s_ens.lag, s_ens.free_run[e_ens], s_ens.band[e_ens] if s_ens.band else None),
                    "arx": (s_arx.lag, s_arx.free_run[e_arx]),
                    "rmse": report["records"][name]["ensemble"]["free_run"]["rmse"],
                    "arx_rmse": report["records"][name]["arx"]["free_run"]["rmse"],
                }
            )
        plot_free_run(panels, out / "free_run.png", band=BAND, members=ens.n_members)
        outputs.append(out / "free_run.png")
    wall = time.perf_counter() - start
    report["wall_seconds"]["total"] = wall
    report = _finite_or_none(report)
    markdown = report_markdown(report)
    from servo_pendulum.identify._files import write_text

    write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
    write_text(out / "report.md", markdown)
    write_manifest(out, c, outputs, {"wall_seconds": wall})
    return IdentifyRun(ens, report, markdown, wall, out, outputs)


# The report -------------------------------------------------------------------------------------


def _fmt(v, spec: str) -> str:
    return "diverged" if v is None else format(v, spec)


def results_table(report: dict[str, Any]) -> str:
    """The figures of ``report.json`` as a Markdown table: per record, model and output."""
    lines = [
        "| record | model | output | one-step RMSE | one-step fit % | free-run RMSE | free-run fit % |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rec in report["records"].items():
        for model, label in (("ensemble", "identify.fit"), ("arx", "ARX")):
            r = rec[model]
            for i, out in enumerate(rec["outputs"]):
                lines.append(
                    f"| {name} | {label} | {out} | {_fmt(r['one_step']['rmse'][i], '.4g')} | "
                    f"{_fmt(r['one_step']['fit_percent'][i], '.2f')} | {_fmt(r['free_run']['rmse'][i], '.4g')} | "
                    f"{_fmt(r['free_run']['fit_percent'][i], '.2f')} |"
                )
    return "\n".join(lines)


def report_markdown(report: dict[str, Any]) -> str:
    """``report.md``: the records, the figures, the recipe's choices and why, the wall time."""
    recipe, arx, model = report["recipe"], report["arx"], report["model"]
    lines = ["# servo-pendulum identify", ""]
    for name, rec in report["records"].items():
        lines.append(
            f"- **{name}** record ({rec['role']}): `{rec['file']}`, inputs {', '.join(rec['inputs'])}, outputs "
            f"{', '.join(rec['outputs'])}, {rec['n_samples']} samples in {rec['n_episodes']} episode(s)"
        )
    lines += [
        f"- sample time dt = {report['dt']:g} s",
        "",
        "RMSE in the output's units; fit % is MATLAB `compare`'s, 100 (1 - |y - y_hat| / |y - mean y|). "
        "One-step: `predict(u, y)`; free run: `simulate(u, y[:L])` from the first L measured samples, scored "
        f"against `y[L:]` (L = {model['max_lag']} for the ensemble, {arx['max_lag']} for ARX).",
        "",
        results_table(report),
        "",
        "## The recipe's choices",
        "",
        f"- recipe {recipe['recipe']} (version {recipe['recipe_version']}), seed {recipe['seed']}: "
        f"{model['n_members']} members in `model.npz`, {recipe['members_per_config']} per configuration",
        "- configurations (input lags, output lags, hidden): "
        + ", ".join(f"({a}, {b}, {h})" for a, b, h in recipe["configs"])
        + (f" ({recipe['config_note']})" if recipe.get("config_note") else ""),
        "- free-run curriculum (horizon [samples], epochs): "
        + ", ".join(f"({'full' if h is None else h}, {e})" for h, e in recipe["curriculum"]),
        f"- combination: {recipe['combination']}; the plot's band is the members' "
        f"{int(100 * model['band'][0])}-{int(100 * model['band'][1])} % free-run quantiles",
    ]
    bound = recipe.get("bound") or {}
    if bound:
        for i, why in enumerate(bound.get("why", [])):
            lines.append(f"- output bound {i}: [{bound['lo'][i]:.4g}, {bound['hi'][i]:.4g}] ({why})")
    lines += [
        f"- why: {recipe['why']}",
        f"- ARX beside it: least squares, input lags {arx['input_lags']}, output lags {arx['output_lags']}: {arx['why']}",
        "",
        "Nothing was chosen on the test record: it is only scored.",
    ]
    if report["warnings"]:
        lines += ["", "Warnings:", ""] + [f"- {w}" for w in report["warnings"]]
    walls = report["wall_seconds"]
    lines += ["", f"Wall time: {walls['total']:.1f} s ({walls['fit']:.1f} s in `identify.fit`).", ""]
    return "\n".join(lines)


__all__ = ["QUICK", "REPORT_FORMAT", "REPORT_VERSION", "IdentifyRun", "Record", "identify_data", "read_record"]
