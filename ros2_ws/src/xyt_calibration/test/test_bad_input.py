"""Standing bad-input suite of calibration_node over DDS: each bad request refused, with a reason.

One calibration_node process (no driver: every bad goal must be refused before a
move) with data roots full of hostile files (xyt_testing.bad_input): a few
hundred bad requests to each of its services and actions. Each must get a
refusal with a short reason; nothing may be written outside the data roots
(the folders beside them, the node's HOME and /etc/passwd are compared before
and after); the node must still answer afterwards, and a physical request
must still work.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from xyt_calibration.drills import bad_input_node, killed_bag  # noqa: E402
from xyt_core.records.calibration import Calibration
from xyt_core.records.calibration_checks import CalibrationError
from xyt_interfaces.srv import GetCalibration, Identify, LoadCalibration  # noqa: E402
from xyt_testing.bad_input import (  # noqa: E402
    SECRET,
    FileSnapshot,
    calibration_corpus,
    make_bad_files,
    send_all,
)
from xyt_testing.ros import RosHarness, wait_for  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = "/xyt_calibration"


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    files = make_bad_files(tmp_path_factory.mktemp("bad_input"), killed_bag)
    snapshot = FileSnapshot(
        [files.outside, files.home, files.work / "data" / "store" / "read-only"],
        [Path("/etc/passwd"), files.work / "victim.txt", files.work / "x.yaml"],
    )
    node = bad_input_node(files)
    ros = RosHarness("bad_input_test")
    try:
        ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request(), timeout=60.0)
        yield files, node, ros, snapshot
    finally:
        ros.close()
        code = node.stop()
        assert code in (None, 0), node.output()[-3000:]


def test_a_stored_non_physical_calibration_is_not_made_active(bench):
    _files, node, ros, _ = bench
    got = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    assert not got.success and got.message == "no active calibration"
    wait_for(lambda: "stored calibration not made active" in node.output(), 30, "the reason")
    assert "length" in node.output()


def test_calibration_checks_refuse_a_negative_or_non_finite_scale():
    """Identify(apply=true) builds its calibration through these checks (NaN = unknown)."""
    for scale in (-1.0, 0.0, math.inf, -math.inf):
        with pytest.raises(CalibrationError, match="scale"):
            Calibration(method="self", gamma=0.01, length=0.012, tau=1.0, scale=scale)


def test_every_bad_request_is_refused_with_a_reason_and_the_node_lives(bench):
    files, node, ros, snapshot = bench
    corpus = calibration_corpus(files)
    setup = send_all(ros, corpus["setup"])
    assert setup.answered == 1 and not setup.problems, setup.problems
    tally = send_all(ros, corpus["bad"], timeout=30.0)
    assert tally.sent >= 200
    assert tally.hangs == 0, tally.problems
    assert tally.problems == [], "\n".join(tally.problems)
    assert tally.answered == tally.sent and node.returncode is None
    # the active calibration is still the physical one: nothing bad was applied
    got = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    assert got.success and got.calibration.length == pytest.approx(0.012)
    assert got.calibration.scale == pytest.approx(1.2e-6)
    # nothing written outside the roots, nothing created in the read-only folder
    changed = snapshot.changed()
    assert changed == [], changed
    for victim in ("victim.txt", "x.yaml", "new.yaml"):
        assert not (files.work / victim).exists()
    assert not (files.store / "new-folder").exists()
    assert SECRET not in node.output()


def test_refusals_name_the_problem(bench):
    files, _node, ros, _ = bench

    def load(path: str) -> str:
        r = ros.call(LoadCalibration, f"{NS}/load_calibration", LoadCalibration.Request(path=path))
        assert not r.success
        return r.message

    assert "outside the data roots" in load("/etc/passwd")
    assert "root:" not in load("/etc/passwd")
    assert "outside the data roots" in load("../../outside/victim.txt")
    assert "outside the data roots" in load("~/x.yaml")
    assert "outside the data roots" in load("link-out.yaml")  # a symlink out
    assert "regular file" in load("fifo.yaml")
    assert "UTF-8" in load("non-utf8.yaml")
    assert "length" in load("neg-length.yaml")
    assert "length" in load("nan-length.yaml")
    assert "length" in load("bigint.yaml")
    assert "limit" in load("huge.yaml")
    r = ros.call(
        Identify,
        f"{NS}/identify",
        Identify.Request(
            method="self", dataset_path=str(files.valid_dataset), scale=-1.0, apply=True
        ),
    )
    assert not r.success and "scale" in r.message


def test_a_minimal_csv_and_a_recovered_bag_identify_through_the_service(bench):
    files, node, ros, _ = bench
    r = ros.call(
        Identify,
        f"{NS}/identify",
        Identify.Request(method="self", dataset_path="minimal.csv", seed=2),
        timeout=120.0,
    )
    assert r.success, r.message
    assert r.calibration.measurement_count == 12
    bag = ros.call(
        Identify,
        f"{NS}/identify",
        Identify.Request(method="self", dataset_path="killed-bag", seed=2),
        timeout=120.0,
    )
    assert bag.success, bag.message
    assert "recovered bag" in bag.message
    assert 3 <= bag.calibration.measurement_count <= 12  # what was before the cut
    assert node.returncode is None


def test_the_data_folders_cannot_be_moved_at_run_time(bench):
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    _files, _node, ros, _ = bench
    for name, value in (("store_dir", "/"), ("data_dir", "/var"), ("report_dir", "/etc")):
        param = ParameterMsg(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
        )
        r = ros.call(
            SetParameters,
            "/calibration_node/set_parameters",
            SetParameters.Request(parameters=[param]),
        )
        assert not r.results[0].successful and "read-only" in r.results[0].reason
    frac = ParameterMsg(
        name="max_failed_fraction",
        value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=5.0),
    )
    r = ros.call(
        SetParameters, "/calibration_node/set_parameters", SetParameters.Request(parameters=[frac])
    )
    assert not r.results[0].successful and "<= 1" in r.results[0].reason


def test_an_unidentifiable_result_is_reported_but_never_applied(bench):
    """20 identical poses: Identify answers the verdict, and apply=true is refused."""
    files, node, ros, _ = bench
    rows = ["theta_rad,x_m,y_m"] + ["0.5,1.0e-4,-2.0e-4"] * 20
    (files.sessions / "identical.csv").write_text("\n".join(rows) + "\n")
    before = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    r = ros.call(
        Identify,
        f"{NS}/identify",
        Identify.Request(method="self", dataset_path="identical.csv", seed=2, apply=True),
        timeout=120.0,
    )
    assert not r.success
    assert r.message.startswith("refused to apply: not identifiable"), r.message
    after = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    assert (after.success, after.message) == (before.success, before.message)
    assert node.returncode is None
