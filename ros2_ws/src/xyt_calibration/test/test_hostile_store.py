"""calibration_node's Load/Save/Identify on a store whose defaults are links out of the roots.

The store's `calibration.yaml` a link to an outside calibration (never served, at start
or by Load("")), its `history` a link to an outside folder (Save("") writes nothing
there), a session bag whose hidden `.x.mcap` links to an outside bag (Identify refuses
it), a calibration with a duplicate `parameters:` block (refused, the key named), and
`race.yaml` swapped by this process between a regular file and a link out while the
node loads it (never served).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from xyt_bags.bag_dataset import write_session_bag  # noqa: E402
from xyt_calibration.drills import bad_input_node  # noqa: E402
from xyt_core.protocol.synthetic import self_calibration_dataset  # noqa: E402
from xyt_core.records.dataset import read_dataset  # noqa: E402
from xyt_interfaces.srv import (  # noqa: E402
    GetCalibration,
    Identify,
    LoadCalibration,
    SaveCalibration,
)
from xyt_testing.hostile_files import (  # noqa: E402
    OUTSIDE_LENGTH,
    calibration_text,
    swapping,
)
from xyt_testing.ros import RosHarness, wait_for  # noqa: E402

pytestmark = pytest.mark.ros

NS = "/xyt_calibration"
#: Loads of the swapped file over DDS (~0.2 s each on a loaded 2-core machine); the 500
#: of the path check itself run without ROS (xyt_testing/test/test_hostile_files.py)
LOADS = 100


class Files:
    """The node's roots under work/data, an outside folder beside them."""

    def __init__(self, work: Path) -> None:
        self.work = work
        data = work / "data"
        self.store, self.sessions, self.reports = (
            data / "store",
            data / "sessions",
            data / "reports",
        )
        self.outside, self.home = work / "outside", work / "home"
        for d in (self.store, self.sessions, self.reports, self.outside, self.home):
            d.mkdir(parents=True)
        (self.outside / "secret.yaml").write_text(calibration_text(OUTSIDE_LENGTH))
        (self.store / "calibration.yaml").symlink_to(self.outside / "secret.yaml")
        (self.store / "valid.yaml").write_text(calibration_text())
        (self.store / ".race.master").write_text(calibration_text())
        (self.store / "dup.yaml").write_text(calibration_text() + "parameters:\n  length: 0.5\n")
        syn = self_calibration_dataset(thetas=np.radians(np.arange(12) * 30.0), seed=4)
        ds = read_dataset(syn.write_csv(work / "self.csv"))
        outside_bag = write_session_bag(self.outside / "bag", ds)
        b = write_session_bag(self.sessions / "b", ds)
        (mcap,) = b.glob("*.mcap")
        mcap.unlink()
        (b / ".x.mcap").symlink_to(next(outside_bag.glob("*.mcap")))
        meta = b / "metadata.yaml"
        meta.write_text(meta.read_text().replace(mcap.name, ".x.mcap"))
        nometa = write_session_bag(self.sessions / "c", ds)
        (nometa / "metadata.yaml").unlink()
        (mcap,) = nometa.glob("*.mcap")
        mcap.unlink()
        (nometa / ".x.mcap").symlink_to(next(outside_bag.glob("*.mcap")))


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    files = Files(tmp_path_factory.mktemp("hostile_store"))
    process = bad_input_node(files)
    ros = RosHarness("hostile_store_test")
    try:
        ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request(), timeout=60.0)
        yield files, process, ros
    finally:
        ros.close()
        code = process.stop()
        assert code in (None, 0), process.output()[-3000:]


def load(ros: RosHarness, path: str) -> LoadCalibration.Response:
    return ros.call(LoadCalibration, f"{NS}/load_calibration", LoadCalibration.Request(path=path))


def test_a_linked_active_calibration_is_not_served_at_start_nor_by_load(node):
    _files, process, ros = node
    got = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    assert not got.success and got.message == "no active calibration"
    wait_for(lambda: "stored calibration not made active" in process.output(), 30, "the log")
    r = load(ros, "")
    assert not r.success and "outside the data roots" in r.message, r.message
    got = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    assert not got.success


def test_save_to_the_default_path_never_writes_through_a_linked_history(node):
    files, _process, ros = node
    r = load(ros, "valid.yaml")
    assert r.success and r.calibration.length == pytest.approx(0.012), r.message
    (files.store / "calibration.yaml").unlink()
    (files.store / "history").symlink_to(files.outside, target_is_directory=True)
    before = sorted(os.listdir(files.outside))
    try:
        s = ros.call(SaveCalibration, f"{NS}/save_calibration", SaveCalibration.Request(path=""))
        assert not s.success and "outside the data roots" in s.message, s.message
        assert sorted(os.listdir(files.outside)) == before
        assert not (files.store / "calibration.yaml").exists()  # all or nothing
    finally:
        (files.store / "history").unlink()
    s = ros.call(SaveCalibration, f"{NS}/save_calibration", SaveCalibration.Request(path=""))
    assert s.success, s.message
    assert (files.store / "history").is_dir() and not (files.store / "history").is_symlink()
    assert load(ros, "").calibration.length == pytest.approx(0.012)


def test_a_duplicate_key_is_refused_by_load(node):
    _files, _process, ros = node
    r = load(ros, "dup.yaml")
    assert not r.success and "'parameters' given twice" in r.message, r.message


@pytest.mark.parametrize("bag", ["b", "c"])
def test_identify_refuses_a_bag_whose_hidden_file_links_out(node, bag):
    _files, _process, ros = node
    r = ros.call(
        Identify, f"{NS}/identify", Identify.Request(method="self", dataset_path=bag, seed=2)
    )
    assert not r.success and "x.mcap" in r.message and "not a regular file" in r.message, r.message


def test_a_file_swapped_for_a_link_out_while_the_node_loads_it_is_never_served(node):
    files, _process, ros = node
    answers = {"inside": 0, "refused": 0, "escaped": 0}
    with swapping(
        files.store,
        "race.yaml",
        files.store / ".race.master",
        files.outside / "secret.yaml",
        pause=0.0002,  # the harness's executor needs the interpreter too
    ) as swaps:
        for _ in range(LOADS):
            r = load(ros, "race.yaml")
            if not r.success:
                answers["refused"] += 1
            elif r.calibration.length == pytest.approx(OUTSIDE_LENGTH):
                answers["escaped"] += 1
            else:
                answers["inside"] += 1
    assert answers["escaped"] == 0, answers
    assert swaps.swaps >= 50 and sum(answers.values()) == LOADS, (answers, swaps)
