"""``servo-pendulum identify``: logged data from a CSV file or a Dataset .npz through identify.fit,
the files it writes, and a one-line error with exit code 2 for every kind of bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_pendulum import cli
from servo_pendulum.identify import Dataset, NarxEnsemble, metrics
from servo_pendulum.workflow_config import IdentifyConfig, config_from_manifest

#: A shrunken recipe (one member kind, two members, a short curriculum): about a second a run.
SMALL = ["--configs", "3:3:3", "--members", "2", "--curriculum", "10:10,full:20", "--no-progress"]
NOISE = 0.01  # output noise std [m]


def two_tanks(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two cascaded tanks (levels h1, h2 [m], outflow through sqrt(h)), a held random inflow u;
    returns u, the measured level y = h2 + noise and the noise-free h2."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0.0, 1.0, n // 10 + 1), 10)[:n]
    h1 = h2 = 0.0
    h = np.empty(n)
    for k in range(n):
        h[k] = h2
        q1, q2 = np.sqrt(max(h1, 0.0)), np.sqrt(max(h2, 0.0))  # outflows; a tank runs dry, never below
        h1, h2 = h1 + 0.2 * (u[k] - q1), h2 + 0.2 * (q1 - q2)
    return u, h + NOISE * rng.standard_normal(n), h


def write_csv(path: Path, columns: dict[str, np.ndarray], *, trailing: str = ",", crlf: bool = False) -> Path:
    """A header row of quoted names, one row per sample, a trailing comma on every row (an empty
    last column, as MATLAB exports and the Cascaded Tanks file have), blank lines at the end."""
    end = "\r\n" if crlf else "\n"
    names = list(columns)
    lines = [",".join(f'"{n}"' for n in names) + trailing]
    n = max(len(v) for v in columns.values())
    for k in range(n):
        lines.append(",".join(repr(float(columns[c][k])) if k < len(columns[c]) else "" for c in names) + trailing)
    path.write_text(end.join(lines) + end + end + end)
    return path


@pytest.fixture(scope="module")
def tanks_csv(tmp_path_factory) -> Path:
    """Estimation record uEst/yEst and test record uVal/yVal (another seed) in one file, like
    Cascaded Tanks; a Ts column filled in its first row only, a blank line in the middle."""
    u, y, _ = two_tanks(300, seed=1)
    uv, yv, _ = two_tanks(300, seed=2)
    path = write_csv(tmp_path_factory.mktemp("csv") / "tanks.csv", {"uEst": u, "uVal": uv, "yEst": y, "yVal": yv})
    text = path.read_text().replace("\r\n", "\n").split("\n")
    text[0] += '"Ts",'
    text[1] += "1,"
    text.insert(100, "")  # a blank line inside the data
    path.write_text("\r\n".join(text))
    return path


@pytest.fixture(scope="module")
def run(tanks_csv, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "id"
    argv = ["identify", "--data", str(tanks_csv), "--input", "uEst", "--output", "yEst"]
    argv += ["--test-input", "uVal", "--test-output", "yVal", "--dt", "1", "--out", str(out), *SMALL]
    assert cli.main(argv) == 0
    return out


def columns(path: Path, *names: str) -> list[np.ndarray]:
    """The named columns, read with the csv module (not the reader under test)."""
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if any(c.strip() for c in r)]
    return [np.array([float(r[rows[0].index(n)]) for r in rows[1:]]) for n in names]


def test_it_writes_the_model_the_reports_the_plot_and_the_manifest(run, tanks_csv):
    for name in ("model.npz", "report.json", "report.md", "free_run.png", "manifest.json"):
        assert (run / name).is_file(), name
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["kind"] == "identify" and set(manifest["outputs"]) >= {"model.npz", "report.json", "free_run.png"}
    config = config_from_manifest(run)
    assert config.input == ("uEst",) and config.test_output == ("yVal",) and config.configs == ((3, 3, 3),)
    assert config.curriculum == ((10, 10), (None, 20)) and config.dt == 1.0


def test_the_report_holds_both_records_arx_and_the_recipe(run):
    r = json.loads((run / "report.json").read_text())
    assert r["format"] == "servo-pendulum-identify-report" and r["format_version"] == 1 and r["dt"] == 1.0
    assert set(r["records"]) == {"estimation", "test"}
    est, test = r["records"]["estimation"], r["records"]["test"]
    assert est["inputs"] == ["uEst"] and test["outputs"] == ["yVal"] and est["n_samples"] == test["n_samples"] == 300
    for rec in (est, test):
        for model in ("ensemble", "arx"):
            for kind in ("one_step", "free_run"):
                for key in ("rmse", "fit_percent"):
                    v = rec[model][kind][key]
                    assert len(v) == 1 and v[0] is not None and np.isfinite(v[0]), (model, kind, key)
    # The recipe's choices, as the ensemble recorded them.
    recipe = r["recipe"]
    assert recipe["recipe"] == "R3" and recipe["configs"] == [[3, 3, 3]] and recipe["members_per_config"] == 2
    assert recipe["curriculum"] == [[10, 10], [None, 20]] and recipe["why"] and recipe["bound"]["why"]
    assert r["model"]["n_members"] == 2 and r["model"]["max_lag"] == 3
    # ARX at the recipe's largest lags, said why; nothing about the test record.
    assert (r["arx"]["input_lags"], r["arx"]["output_lags"]) == (3, 3) and "recipe" in r["arx"]["why"]
    assert r["wall_seconds"]["fit"] > 0 and r["wall_seconds"]["total"] >= r["wall_seconds"]["fit"]
    md = (run / "report.md").read_text()
    assert "| test | identify.fit | yVal |" in md and "| estimation | ARX | yEst |" in md and "(3, 3, 3)" in md
    # The free run follows the noise-free level: well inside the measured range on a record it never saw.
    assert test["ensemble"]["free_run"]["fit_percent"][0] > 80


def test_the_saved_model_reproduces_the_reported_free_run(run, tanks_csv):
    r = json.loads((run / "report.json").read_text())
    model = NarxEnsemble.load(run / "model.npz")
    assert model.provenance["dt"] == 1.0 and model.n_members == 2
    L = model.max_lag
    for name, (uc, yc) in (("estimation", ("uEst", "yEst")), ("test", ("uVal", "yVal"))):
        u, y = columns(tanks_csv, uc, yc)
        free = model.simulate(u, y[:L])
        assert metrics.rmse(y[L:], free[:, 0]) == pytest.approx(r["records"][name]["ensemble"]["free_run"]["rmse"][0])
        one = model.predict(u, y)
        assert metrics.rmse(y[L:], one[:, 0]) == pytest.approx(r["records"][name]["ensemble"]["one_step"]["rmse"][0])


def test_columns_by_index_and_a_separate_test_file(tmp_path, capsys):
    u, y, _ = two_tanks(200, seed=3)
    uv, yv, _ = two_tanks(150, seed=4)
    data = write_csv(tmp_path / "est.csv", {"u": u, "y": y}, crlf=True)
    test = write_csv(tmp_path / "val.csv", {"inflow": uv, "level": yv}, trailing=",,")
    argv = ["identify", "--data", str(data), "--input", "0", "--output", "1", "--test", str(test)]
    argv += ["--test-input", "inflow", "--test-output", "level", "--dt", "2", "--no-plot", "--out", str(tmp_path / "o")]
    assert cli.main([*argv, *SMALL]) == 0
    assert "| test | identify.fit | level |" in capsys.readouterr().out
    r = json.loads((tmp_path / "o" / "report.json").read_text())
    assert r["records"]["estimation"]["inputs"] == ["u"] and r["records"]["test"]["n_samples"] == 150
    assert not (tmp_path / "o" / "free_run.png").exists()


def test_a_dataset_npz_with_its_own_names_and_dt(tmp_path, capsys):
    parts = [two_tanks(150, seed=s) for s in (5, 6)]
    u = np.concatenate([p[0] for p in parts])
    y = np.column_stack([np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])])
    episode = np.repeat([0, 1], 150)
    meta = {"input_names": ["inflow"], "output_names": ["level", "clean"]}
    Dataset(u, y, 0.5, episode=episode, metadata=meta).save(tmp_path / "d.npz")
    out = tmp_path / "o"
    argv = ["identify", "--data", str(tmp_path / "d.npz"), "--output", "level", "--no-plot", "--out", str(out)]
    assert cli.main([*argv, *SMALL]) == 0
    r = json.loads((out / "report.json").read_text())
    est = r["records"]["estimation"]
    assert r["dt"] == 0.5 and est["inputs"] == ["inflow"] and est["outputs"] == ["level"] and est["n_episodes"] == 2
    assert est["ensemble"]["n_scored"] == 2 * (150 - 3) and est["ensemble"]["first_sample"] == 3
    # The dataset's dt is its sample time: another --dt is refused, naming both.
    assert cli.main([*argv, "--dt", "0.25", *SMALL]) == 2
    err = capsys.readouterr().err
    assert "--dt 0.25" in err and "0.5 s" in err


def _bad(tmp_path, capsys, argv, *fragments):
    out = tmp_path / "out"
    assert cli.main(["identify", *SMALL, *argv, *(["--out", str(out)] if "--out" not in argv else [])]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    err = lines[-1]  # after what was read, if the error came later
    assert err.startswith("servo-pendulum identify: error: ") and len(lines) <= 3, lines
    for f in fragments:
        assert f in err, (f, err)
    assert not (out / "model.npz").exists()
    return err


def test_bad_files_are_one_line_errors(tmp_path, capsys):
    u, y, _ = two_tanks(100, seed=0)
    good = write_csv(tmp_path / "good.csv", {"u": u, "y": y})
    three = write_csv(tmp_path / "three.csv", {"u": u, "u2": u**2, "y": y})
    cols = ["--input", "u", "--output", "y", "--dt", "1"]
    _bad(tmp_path, capsys, ["--data", str(tmp_path / "nope.csv"), *cols], "nope.csv", "no such file")
    _bad(tmp_path, capsys, ["--data", str(tmp_path), *cols], "not a file")
    (tmp_path / "bin.csv").write_bytes(bytes(range(128, 256)) * 4)
    _bad(tmp_path, capsys, ["--data", str(tmp_path / "bin.csv"), *cols], "not a text CSV")
    (tmp_path / "corrupt.npz").write_bytes(b"PK\x03\x04 not really a zip archive")
    _bad(
        tmp_path,
        capsys,
        ["--data", str(tmp_path / "corrupt.npz"), *cols],
        "corrupt.npz",
        "not a servo-pendulum dataset",
    )
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    _bad(tmp_path, capsys, ["--data", str(tmp_path / "other.npz")], "format tag")
    (tmp_path / "empty.csv").write_text("\n\n")
    _bad(tmp_path, capsys, ["--data", str(tmp_path / "empty.csv"), *cols], "no header row")
    (tmp_path / "noheader.csv").write_text("1,2\n3,4\n")
    _bad(tmp_path, capsys, ["--data", str(tmp_path / "noheader.csv"), *cols], "header row")
    # Columns: unknown (named, with the ones there), out of range, missing option, input = output.
    err = _bad(tmp_path, capsys, ["--data", str(good), "--input", "u", "--output", "level", "--dt", "1"], "'level'")
    assert "its columns: u, y" in err and "--output" in err
    _bad(
        tmp_path,
        capsys,
        ["--data", str(good), "--input", "7", "--output", "y", "--dt", "1"],
        "no column 7",
        "2 columns",
    )
    _bad(tmp_path, capsys, ["--data", str(good), "--output", "y", "--dt", "1"], "--input is required")
    _bad(
        tmp_path,
        capsys,
        ["--data", str(good), "--input", "y", "--output", "y", "--dt", "1"],
        "both an input and an output",
    )
    _bad(
        tmp_path,
        capsys,
        ["--data", str(three), *cols, "--test-input", "u,u2", "--test-output", "y"],
        "2 input(s)",
        "1 and 1",
    )


@pytest.mark.parametrize(
    "cell, fragments",
    [
        ("nan", ("'y'", "nan", "sample 5", "line 7", "finite")),
        ("-inf", ("'y'", "-inf", "sample 5", "finite")),
        ("1.2.3", ("'y'", "'1.2.3'", "not a number", "sample 5")),
        ("", ("'y'", "empty", "sample 5")),
    ],
)
def test_a_bad_cell_names_its_column_and_sample(tmp_path, capsys, cell, fragments):
    u, y, _ = two_tanks(100, seed=0)
    path = write_csv(tmp_path / "d.csv", {"u": u, "y": y})
    lines = path.read_text().split("\n")
    lines[6] = f"{float(u[5])!r},{cell},"  # line 7 of the file: the header, then samples 0..5
    path.write_text("\n".join(lines))
    _bad(tmp_path, capsys, ["--data", str(path), "--input", "u", "--output", "y", "--dt", "1"], *fragments)


def test_short_data_uneven_columns_dt_and_out(tmp_path, capsys):
    u, y, _ = two_tanks(100, seed=0)
    good = write_csv(tmp_path / "good.csv", {"u": u, "y": y})
    cols = ["--data", str(good), "--input", "u", "--output", "y"]
    # Shorter than the lags: the recipe's (too few samples for any) and given ones.
    tiny = write_csv(tmp_path / "tiny.csv", {"u": u[:6], "y": y[:6]})
    _bad(
        tmp_path,
        capsys,
        ["--data", str(tiny), "--input", "u", "--output", "y", "--dt", "1", "--configs", "8:8:2"],
        "shorter than the lags",
    )
    assert (
        cli.main(
            [
                "identify",
                "--data",
                str(tiny),
                "--input",
                "u",
                "--output",
                "y",
                "--dt",
                "1",
                "--out",
                str(tmp_path / "t"),
            ]
        )
        == 2
    )
    assert "too short for the lags" in capsys.readouterr().err
    short_test = write_csv(tmp_path / "short.csv", {"u": u[:3], "y": y[:3]})
    _bad(tmp_path, capsys, [*cols, "--dt", "1", "--test", str(short_test)], "short.csv", "3 samples", "too short")
    uneven = write_csv(tmp_path / "uneven.csv", {"u": u, "y": y[:90]})
    _bad(
        tmp_path,
        capsys,
        ["--data", str(uneven), "--input", "u", "--output", "y", "--dt", "1"],
        "different lengths",
        "u 100",
        "y 90",
    )
    # dt: missing for a CSV file, not positive, not finite.
    _bad(tmp_path, capsys, cols, "--dt", "required", "good.csv")
    for dt in ("0", "-4", "nan", "inf"):
        _bad(tmp_path, capsys, [*cols, "--dt", dt], "--dt", "positive and finite")
    with pytest.raises(SystemExit) as e:
        cli.main(["identify", *cols, "--dt", "four"])
    assert e.value.code == 2 and "--dt: invalid float value: 'four'" in capsys.readouterr().err
    # --out: a file, or a folder inside one.
    (tmp_path / "afile").write_text("")
    for out in (tmp_path / "afile", tmp_path / "afile" / "sub"):
        _bad(tmp_path, capsys, [*cols, "--dt", "1", "--out", str(out)], "--out", "not a writable folder")


def test_bad_input_from_the_console_is_one_line_and_no_traceback(tmp_path):
    path = write_csv(tmp_path / "d.csv", {"u": np.arange(50.0), "y": np.arange(50.0)})
    done = subprocess.run(
        [sys.executable, "-m", "servo_pendulum", "identify", "--data", str(path), "--input", "u", "--output", "z"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert (
        done.stderr.strip() == f"servo-pendulum identify: error: --output: no column 'z' in {path}; its columns: u, y"
    )


def test_help_explains_itself(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["identify", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for text in ("--data", "--test-input", "--dt", "[s]", "header row", "trailing", "Dataset .npz", "report.json"):
        assert text in out, text
    assert "5:3:3,4:4:5,5:5:5,6:6:5" in out and "(default: None)" not in out and "%%" not in out


def test_identify_config_fields_round_trip():
    c = IdentifyConfig(
        data=Path("d.csv"),
        input=("uEst",),
        output=("yEst",),
        configs=((3, 3, 3),),
        curriculum=((10, 10), (None, 20)),
        arx_lags=(5, 5),
    )
    assert IdentifyConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c


def test_quick_recipe_and_the_syntax_of_the_recipe_options(tmp_path, capsys):
    u, y, _ = two_tanks(120, seed=7)
    data = write_csv(tmp_path / "d.csv", {"u": u, "y": y})
    base = ["identify", "--data", str(data), "--input", "u", "--output", "y", "--dt", "1", "--no-plot", "--no-progress"]
    assert cli.main([*base, "--quick", "--members", "1", "--arx-lags", "2,1", "--out", str(tmp_path / "q")]) == 0
    r = json.loads((tmp_path / "q" / "report.json").read_text())
    # --quick's recipe, the member count given beside it winning; the ARX lags as given.
    assert r["recipe"]["configs"] == [[3, 3, 3]] and r["recipe"]["members_per_config"] == 1
    assert r["recipe"]["curriculum"] == [[10, 10], [None, 20]]
    assert (r["arx"]["input_lags"], r["arx"]["output_lags"], r["arx"]["why"]) == (2, 1, "given (--arx-lags)")
    capsys.readouterr()
    for option, value, message in [
        ("--configs", "5:3", "INPUT_LAGS:OUTPUT_LAGS:HIDDEN"),
        ("--configs", "0:0:3", "a lag >= 1"),
        ("--curriculum", "0:5", "at least 1 sample"),
        ("--curriculum", "10:full", "HORIZON:EPOCHS"),
        ("--arx-lags", "6", "INPUT_LAGS,OUTPUT_LAGS"),
        ("--members", "0", "must be positive"),
        ("--input", "u,,y", "column names"),
    ]:
        with pytest.raises(SystemExit) as e:
            cli.main([*base, option, value])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert option in err and message in err, (option, err)
