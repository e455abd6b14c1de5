"""`calibrate` (alias `self_calib`) and the one home of offline identification.

`identify --bag`, `calibrate identify --bag` and the former `self_calib --bag` run the same
code (`identify_cli`) on a session bag: the recorded method, seed and λ, so the result is
the live identification's, which is the simulator's truth within its noise. No ROS graph.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from xyt_bags.bag_dataset import write_session_bag
from xyt_calibration import identify_cli
from xyt_calibration.self_calib import main, parse, program_name
from xyt_core.identification.solver import identify_classical, identify_self_calibration
from xyt_core.model.paper import PAPER_SELF_CALIBRATION
from xyt_core.protocol.synthetic import classical_dataset, self_calibration_dataset
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import read_dataset


def live(result, scale: float = float("nan")) -> Calibration:
    return Calibration.from_identification(result, scale=scale)


@pytest.fixture(scope="module")
def self_bag(tmp_path_factory):
    """A self-calibration session bag with its live result (seed 23 recorded)."""
    root = tmp_path_factory.mktemp("bags")
    csv = read_dataset(self_calibration_dataset(seed=5).write_csv(root / "self.csv"))
    result = identify_self_calibration(csv.x, csv.y, csv.theta, seed=23)
    path = write_session_bag(root / "self-bag", csv, live(result), custom_data={"self.seed": "23"})
    return path, result


def test_the_command_is_calibrate_and_self_calib_its_alias():
    assert program_name("/install/lib/xyt_calibration/calibrate") == "calibrate"
    assert program_name("/install/lib/xyt_calibration/self_calib") == "self_calib"
    assert program_name("anything-else") == "calibrate"
    assert parse(["classical", "--measurements", "10"]).command == "classical"
    assert parse(["--poses", "12"]).command == "self"  # the default subcommand
    args = parse(["identify", "--bag", "b", "--seed", "3"])
    assert (args.command, args.identify_args) == ("identify", ["--bag", "b", "--seed", "3"])
    legacy = parse(["--bag", "b", "--method", "self"])  # the former spelling
    assert legacy.command == "identify"
    assert legacy.identify_args == ["--bag", "b", "--method", "self"]


def _json(capsys, code: int) -> dict:
    assert code == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert len(out.strip().splitlines()) == 1
    return json.loads(out)


def test_identify_bag_reproduces_the_live_result_under_every_name(self_bag, capsys):
    path, result = self_bag
    outs = [
        _json(capsys, identify_cli.main(["--bag", str(path), "--json"])),
        _json(capsys, main(["calibrate", "identify", "--bag", str(path), "--json"])),
        _json(capsys, main(["self_calib", "--bag", str(path), "--json"])),
    ]
    for out in outs:
        assert out["method"] == "self" and out["seed"] == 23  # both as recorded
        assert out["bag"] == str(path)
        assert [out["values"][n] for n in result.names] == [float(v) for v in result.values]
    # the live result is the simulator's truth within its noise
    assert outs[0]["values"]["length"] == pytest.approx(PAPER_SELF_CALIBRATION.length, rel=0.02)
    again = _json(capsys, identify_cli.main(["--bag", str(path), "--json", "--seed", "24"]))
    assert again["seed"] == 24
    np.testing.assert_allclose(
        [again["values"][n] for n in result.names], result.values, rtol=1e-5
    )  # the same optimum from another seed


def test_identify_bag_classical_uses_the_recorded_scale_and_can_select_the_extended_model(
    tmp_path, capsys
):
    syn = classical_dataset(seed=2, n_measurements=300)
    csv = read_dataset(syn.write_csv(tmp_path / "c.csv"))
    scale = float(syn.camera.scale)
    result = identify_classical(csv.x, csv.y, csv.theta, csv.u, csv.v, scale, seed=4)
    path = write_session_bag(tmp_path / "bag", csv, live(result, scale))
    out = _json(capsys, identify_cli.main(["--bag", str(path), "--seed", "4", "--json"]))
    assert out["method"] == "classical" and out["scale_m_per_px"] == scale
    assert [out["values"][n] for n in result.names] == [float(v) for v in result.values]
    ext = _json(
        capsys, identify_cli.main(["--bag", str(path), "--seed", "4", "--json",
                                   "--error-model", "extended"])
    )  # fmt: skip
    assert "extended_model" in ext or "extended_model_note" in ext
    assert main(["calibrate", "identify", "--bag", str(path), "--seed", "4"]) == 0
    table = capsys.readouterr().out
    assert "classical calibration (eq. 3)" in table and str(path) in table


def test_identify_errors_are_one_line_naming_the_command(tmp_path, capsys):
    for argv, prog, pattern in (
        (["--bag", str(tmp_path / "none")], "identify", "does not exist"),
        (["--dataset", "x.csv"], "identify", "--method"),
        (["--method", "self"], "identify", "--dataset"),
    ):
        assert identify_cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"{prog}: error: ") and pattern in err[0], err
    assert main(["calibrate", "identify", "--bag", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("calibrate identify: error: ") and "does not exist" in err
