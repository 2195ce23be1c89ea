"""The paper's study: the train/sweep commands, the ARX baseline and the figures."""

import json

import numpy as np
import pytest
from arx_reference import ArxModel

from servo_pendulum.cli import main
from servo_pendulum.identify import NarxModel, collect, study
from servo_pendulum.identify.arx import regressor_matrix


def test_regressor_matrix_uses_toolbox_order():
    u = np.arange(5.0)
    y = np.column_stack([10 + np.arange(5.0), 20 + np.arange(5.0)])
    x, t = regressor_matrix(u, y, 2, [2, 1])
    # k = 2: u(1), u(0), y1(1), y2(1), y1(0)
    np.testing.assert_array_equal(x[0], [1, 0, 11, 21, 10])
    np.testing.assert_array_equal(t[0], [12, 22])
    assert x.shape == (3, 5)


def test_arx_holds_the_linear_closed_loop_and_matches_the_narx_interface():
    data, heldout = collect(20.0, seed=0), collect(10.0, seed=1000)
    arx = ArxModel.fit([(data.u, data.y)], 2, 2)
    fit = study.free_run_fit(study.free_run(arx, heldout))
    assert min(fit) > 99.0, fit  # 5 V data is nearly linear: ARX free run holds
    # With teacher-forcing-free closed loop the ARX and a NARX run through the same code path.
    narx = NarxModel.fit_dataset(data, hidden=3, max_epochs=5)
    runs = study.free_run(narx, heldout)
    assert runs[0][1].shape == (len(heldout) - 2, 4)


def test_train_command_compares_candidates_and_keeps_the_best(tmp_path, capsys):
    pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")
    rc = main(
        [
            "train",
            "--duration",
            "20",
            "--validation-duration",
            "10",
            "--heldout-duration",
            "5",
            "--hidden",
            "3",
            "--epochs",
            "20",
            "--refine-steps",
            "10",
            "--refine-epochs",
            "3",
            "--no-progress",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    table = json.loads((tmp_path / "table.json").read_text())
    cands = table["candidates"]
    assert list(cands) == ["arx", "paper", "linear+tansig", "linear+tansig+refined"]
    chosen = table["chosen"]
    assert cands[chosen]["criterion"] == min(c["criterion"] for c in cands.values())
    assert 0.97 < table["plant_spectral_radius"] < 0.99
    for name, c in cands.items():
        assert len(c["closed_loop_fit_test"]) == 4 and c["spectral_radius"] > 0
        assert set(c["k_step_rmse_wide"]) == {"1", "10", "50"} and all(
            len(v) == 4 for v in c["k_step_rmse_wide"].values()
        )
        assert NarxModel.load(tmp_path / "models" / f"{name}.npz").n_params == c["n_params"]
    assert cands["arx"]["n_params"] == 4 * 6 and cands["paper"]["n_params"] == 3 * 11 + 4 * 4
    assert cands["linear+tansig"]["n_params"] == 3 * 6 + 4 * (3 + 1 + 5)
    model = NarxModel.load(tmp_path / "model.npz")
    same = NarxModel.load(tmp_path / "models" / f"{chosen}.npz")
    assert np.array_equal(model._net.state()["weights"], same._net.state()["weights"])
    md = (tmp_path / "table.md").read_text()
    assert f"**{chosen}** (chosen)" in md and "rho (plant 0.97" in md and "50-step RMSE theta [rad]" in md
    for png in ("regression.png", "validation.png", "kstep.png"):
        assert (tmp_path / png).read_bytes()[:4] == b"\x89PNG"
    assert f"chosen: {chosen}" in capsys.readouterr().out


def test_train_command_with_a_named_structure(tmp_path):
    rc = main(
        [
            "train",
            "--structure",
            "paper",
            "--recipe",
            "paper",
            "--duration",
            "10",
            "--validation-duration",
            "5",
            "--heldout-duration",
            "5",
            "--hidden",
            "2",
            "--epochs",
            "5",
            "--refine-steps",
            "10",
            "--refine-epochs",
            "2",
            "--no-progress",
            "--no-plot",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    table = json.loads((tmp_path / "table.json").read_text())
    assert list(table["candidates"]) == ["arx", "paper", "paper+refined"] and table["chosen"].startswith("paper")
    stages = NarxModel.load(tmp_path / "models" / "paper+refined.npz").provenance["refinement"]["stages"]
    assert [s["horizon"] for s in stages] == [1, 4, 10] and all(s["closed_loop"] for s in stages)
    assert (
        main(
            [
                "train",
                "--structure",
                "arx",
                "--recipe",
                "paper",
                "--duration",
                "5",
                "--validation-duration",
                "5",
                "--heldout-duration",
                "5",
                "--refine-steps",
                "0",
                "--no-progress",
                "--no-plot",
                "--out",
                str(tmp_path / "a"),
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "a" / "table.json").read_text())["chosen"] == "arx"
    assert table["data"]["source"] == "servo_pendulum.identify.collect"
    assert not (tmp_path / "validation.png").exists()


def test_sweep_command_compares_sizes(tmp_path):
    pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")
    data = collect(8.0, seed=3)
    data.save(tmp_path / "d.npz")
    rc = main(
        [
            "sweep",
            "--data",
            str(tmp_path / "d.npz"),
            "--heldout-duration",
            "4",
            "--hidden",
            "2,3",
            "--epochs",
            "10",
            "--division",
            "block",
            "--no-progress",
            "--out",
            str(tmp_path / "s"),
        ]
    )
    assert rc == 0
    table = json.loads((tmp_path / "s" / "table.json").read_text())
    assert table["format"] == "servo-pendulum-sweep-table" and table["format_version"] == 1
    assert [r["hidden"] for r in table["rows"]] == [2, 3, None]
    assert all(r["spectral_radius"] > 0 for r in table["rows"]) and 0.97 < table["plant_spectral_radius"] < 0.99
    assert "rho (plant 0.97" in (tmp_path / "s" / "table.md").read_text()
    assert table["data"]["seed"] == 3
    assert (tmp_path / "s" / "models" / "narx_3.npz").exists() and (tmp_path / "s" / "sweep.png").exists()


def test_study_commands_reject_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--hidden", "10,x"])
    with pytest.raises(SystemExit):
        main(["train", "--division", "sometimes"])


def test_missing_or_wrong_dataset_file_is_a_clear_error(tmp_path, capsys):
    assert main(["train", "--data", str(tmp_path / "missing.npz"), "--out", str(tmp_path)]) == 2
    assert "missing.npz" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_text("nope")
    assert main(["train", "--data", str(tmp_path / "bad.npz"), "--out", str(tmp_path)]) == 2
    assert "not a servo-pendulum dataset" in capsys.readouterr().err


def test_train_on_logged_data_needs_its_own_validation_and_test_data(tmp_path, capsys):
    d = collect(6.0, seed=4)
    from servo_pendulum.identify import Dataset

    Dataset(d.u, d.y, d.dt).save(tmp_path / "rig.npz")  # logged data: no preset, no gain
    assert main(["train", "--data", str(tmp_path / "rig.npz"), "--no-progress", "--out", str(tmp_path / "o")]) == 2
    assert "--validation is needed" in capsys.readouterr().err
    d.save(tmp_path / "val.npz")
    assert (
        main(
            [
                "train",
                "--data",
                str(tmp_path / "rig.npz"),
                "--validation",
                str(tmp_path / "val.npz"),
                "--no-progress",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "--heldout is needed" in capsys.readouterr().err
    collect(4.0, seed=5).save(tmp_path / "test.npz")
    rc = main(
        [
            "train",
            "--data",
            str(tmp_path / "rig.npz"),
            "--validation",
            str(tmp_path / "val.npz"),
            "--heldout",
            str(tmp_path / "test.npz"),
            "--structure",
            "linear+tansig",
            "--hidden",
            "2",
            "--epochs",
            "3",
            "--refine-steps",
            "5",
            "--refine-epochs",
            "1",
            "--no-progress",
            "--no-plot",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert rc == 0
    table = json.loads((tmp_path / "o" / "table.json").read_text())
    assert list(table["candidates"]) == ["arx", "linear+tansig", "linear+tansig+refined"]
    assert "k_step_rmse_wide" not in table["candidates"]["arx"]  # no wide-range test data to judge on
