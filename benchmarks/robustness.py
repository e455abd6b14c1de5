"""Robustness of the graph to bad input and to a crash.

* bad_requests / answered / hangs: the corpora of `xyt_testing.bad_input` sent
  over DDS to calibration_node (every service and action, hostile data roots),
  to sim_stage and to driver_node on the controller emulators, plus the
  malformed images of `xyt_testing.bad_input.BAD_FRAMES` to vision_node; a
  request unanswered within 30 s is a hang. ``refused`` counts the answers that
  are a refusal with a short reason where one was due; ``problems`` lists the rest.
* node_deaths: nodes of the above that were not running at the end.
* written_outside_roots: files and folders created or changed outside
  calibration_node's data roots (the folder beside them, its HOME, /etc/passwd).
* kill9: calibration_node killed (SIGKILL) at sample 6 of a 12-pose
  self-calibration; samples the CSV lost and seconds of messages the recovered
  session bag lost (`xyt_calibration.drills.kill9_session`).
* identify_100k: benchmarks/identification.py's size_benchmark(100 000,
  "polished"): the slower method's seconds and the larger peak RSS.
* burst: calibration_node (`xyt_calibration.busy_drills`) under 300 simultaneous
  ForwardKinematics calls and 60 IdentifyDataset goals from 4 client nodes
  (`xyt_testing.bursts`): per server {requests, answered, refused_busy, max_latency_s}
  (answered counts the busy refusals too; target: every request answered).
* second_instance: a second calibration_node on the same store: "refused" (the target:
  it ends at start naming the holder) or "served".
* links_escaped: of the store's defaults (`calibration.yaml`, `history`), a named file
  and a folder on the way, each a symbolic link out of the roots
  (`xyt_testing.hostile_files.link_escapes`), and a bag's hidden `.x.mcap` linking to an
  outside bag (listed, or found by the recovery scan): how many were served or written
  to (0).
* race_escapes / race_tries: loads that returned the outside file while a thread swapped
  the file, a dataset and a folder between a regular one and a link out (500 loads
  each, also with --quick; `race_escapes`), and how many loads were made.
* yaml_bomb_s: seconds to refuse a calibration whose drift_model is a billion-laughs
  alias tree (9 ** 9 strings expanded), from the store's default path.

    source scripts/env.sh && python benchmarks/robustness.py [--quick] [--no-kill9] [--no-size]

`--quick`: every 10th request of each corpus, a 6-pose session killed at sample 3 and
`identify_100k` at 10 000 measurements (its `n`): the same code paths (the bursts and the
second instance are cheap and run in full).

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path


def _calibration(work: Path, ros, every: int = 1) -> tuple:
    from xyt_calibration.drills import bad_input_node, killed_bag
    from xyt_interfaces.srv import GetCalibration
    from xyt_testing.bad_input import FileSnapshot, calibration_corpus, make_bad_files, send_all

    files = make_bad_files(work / "calibration", killed_bag)
    snapshot = FileSnapshot(
        [files.outside, files.home, files.store / "read-only"],
        [Path("/etc/passwd"), files.work / "victim.txt", files.work / "x.yaml"],
    )
    node = bad_input_node(files)
    try:
        ros.call(GetCalibration, "/xyt_calibration/get_calibration", GetCalibration.Request(), 60.0)
        corpus = calibration_corpus(files)
        send_all(ros, corpus["setup"])
        tally = send_all(ros, corpus["bad"][::every], timeout=30.0)
        ros.call(GetCalibration, "/xyt_calibration/get_calibration", GetCalibration.Request())
        alive = node.returncode is None
    finally:
        node.stop()
    return tally, alive, snapshot.changed()


def _stage(ros, executable: str, params: dict | None = None, every: int = 1):
    from xyt_testing.bad_input import send_all, stage_corpus
    from xyt_testing.ros import NodeProcess

    node = NodeProcess("xyt_driver", executable, params=params or {})
    try:
        from xyt_interfaces.srv import GetControllerInfo

        ros.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request(), 60.0)
        tally = send_all(ros, stage_corpus()[::every], timeout=30.0)
        ros.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request())
        alive = node.returncode is None
    finally:
        node.stop()
    return tally, alive


def _driver(ros, every: int = 1):
    from xyt_testing.ros import NodeProcess, wait_for

    link_dir = os.path.join(tempfile.gettempdir(), f"xyt-robust-{os.getpid()}")
    emulators = NodeProcess("xyt_driver", "emulate_controllers", ["--link-dir", link_dir])
    try:
        wait_for(lambda: os.path.exists(os.path.join(link_dir, "control.sock")), 60, "emulators")
        params = {
            "x_port": os.path.join(link_dir, "pi_x"),
            "y_port": os.path.join(link_dir, "pi_y"),
            "theta_port": os.path.join(link_dir, "mcs"),
            "command_timeout": 1.0,
        }
        return _stage(ros, "driver_node", params, every)
    finally:
        emulators.stop()


def _vision(ros, every: int = 1):
    from xyt_testing.bad_input import BAD_FRAMES, Tally
    from xyt_testing.image_exchange import Exchange
    from xyt_testing.ros import NodeProcess

    node = NodeProcess("xyt_vision", "vision_node", params={"reliable": True})
    tally = Tally()
    try:
        exchange = Exchange(ros)
        for label, fields in list(BAD_FRAMES.items())[::every]:
            tally.sent += 1
            try:
                c = exchange.ask(exchange.image(fields), timeout=30.0)
            except TimeoutError:
                tally.hangs += 1
                tally.problems.append(f"image {label}: no centroid")
                continue
            tally.answered += 1
            if not c.found and c.reason and len(c.reason) <= 400:
                tally.refused += 1
            else:
                tally.problems.append(f"image {label}: found={c.found} reason={c.reason[:80]!r}")
        alive = node.returncode is None
    finally:
        node.stop()
    return tally, alive


#: the bursts: simultaneous requests per server, from this many client nodes
FK_BURST, GOAL_BURST, BURST_CLIENTS = 300, 60, 4


def _burst(work: Path, ros) -> tuple[dict, str]:
    """calibration_node under the bursts, then a second instance on its store."""
    from xyt_calibration.busy_drills import DATASET, busy_files, busy_node, second_instance
    from xyt_interfaces.action import IdentifyDataset
    from xyt_interfaces.srv import ForwardKinematics, GetCalibration
    from xyt_testing.bursts import ClientPool, goal_burst, service_burst

    ns = "/xyt_calibration"
    files = busy_files(work / "busy")
    node = busy_node(files)
    try:
        ros.call(GetCalibration, f"{ns}/get_calibration", GetCalibration.Request(), 120.0)
        pool = ClientPool(ros.context, BURST_CLIENTS, "robustness_burst")
        try:
            fk = service_burst(
                pool, ForwardKinematics, f"{ns}/forward_kinematics",
                ForwardKinematics.Request(x=1e-3, y=-2e-3, theta=0.3), FK_BURST, 120.0,
            )  # fmt: skip
            goals = goal_burst(
                pool, IdentifyDataset, f"{ns}/identify_dataset",
                IdentifyDataset.Goal(method="self", dataset_path=DATASET, seed=1), GOAL_BURST,
                240.0, warm_up=IdentifyDataset.Goal(method="warm-up"),
            )  # fmt: skip
        finally:
            pool.close()
        verdict, _ = second_instance(
            files,
            lambda: ros.call(GetCalibration, f"{ns}/get_calibration", GetCalibration.Request()),
        )
    finally:
        node.stop()
    return {"forward_kinematics": fk.as_dict(), "identify_dataset": goals.as_dict()}, verdict


def _bag_links(work: Path) -> dict[str, bool]:
    """A session bag whose hidden `.x.mcap` links to an outside bag, listed in its
    metadata.yaml or found by the recovery scan: True where the outside bag was read."""
    import numpy as np
    from xyt_bags.bag_dataset import read_session, write_session_bag
    from xyt_bags.bag_format import BagError
    from xyt_core.protocol.synthetic import self_calibration_dataset
    from xyt_core.records.dataset import read_dataset

    syn = self_calibration_dataset(thetas=np.radians(np.arange(12) * 30.0), seed=4)
    work.mkdir(parents=True)
    ds = read_dataset(syn.write_csv(work / "self.csv"))
    outside = next(write_session_bag(work / "outside-bag", ds).glob("*.mcap"))
    out = {}
    for name, listed in (("bag_listed", True), ("bag_scanned", False)):
        bag = write_session_bag(work / name, ds)
        (mcap,) = bag.glob("*.mcap")
        mcap.unlink()
        (bag / ".x.mcap").symlink_to(outside)
        meta = bag / "metadata.yaml"
        if listed:
            meta.write_text(meta.read_text().replace(mcap.name, ".x.mcap"))
        else:
            meta.unlink()
        try:
            out[name] = len(read_session(bag, recover=True).dataset.x) > 0
        except BagError:
            out[name] = False
    return out


def _hostile_files(work: Path, tries: int = 500) -> dict:
    """links_escaped, race_escapes, race_tries, yaml_bomb_s (no ROS: the one reader)."""
    from xyt_testing.hostile_files import link_escapes, race_escapes, yaml_bomb_seconds

    links = {**link_escapes(work / "links"), **_bag_links(work / "bags")}
    kinds = ("calibration", "dataset", "folder")
    races = [race_escapes(work / "race", tries, kind) for kind in kinds]
    seconds, message = yaml_bomb_seconds(work)
    print(f"links out: {links}", flush=True)
    for kind, r in zip(kinds, races, strict=True):
        print(f"race {kind}: {r}", flush=True)
    print(f"yaml bomb: {message} ({seconds:.4f} s)", flush=True)
    return {
        "links_escaped": sum(links.values()),
        "race_escapes": sum(r.escapes for r in races),
        "race_tries": sum(r.tries for r in races),
        "yaml_bomb_s": round(seconds, 4) if message != "loaded" else None,
    }


def _identify_size(n: int) -> dict:
    """benchmarks/identification.py --size n, run as its command (a benchmark imports no
    other): its per-method figures, {} when it failed."""
    import subprocess

    script = Path(__file__).with_name("identification.py")
    cmd = [sys.executable, str(script), "--size", str(n), "--cost", "polished"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=1800)
    lines = proc.stdout.strip().splitlines()
    print("\n".join(lines[:-1]), flush=True)
    if proc.returncode != 0 or not lines:
        print(f"identification --size {n} failed: {proc.stderr.strip()[-300:]}", flush=True)
        return {}
    return json.loads(lines[-1])["size"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-kill9", action="store_true", help="skip the kill -9 session")
    parser.add_argument("--no-size", action="store_true", help="skip identify_100k")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="every 10th request of each corpus, a 6-pose kill -9, 10 000 measurements",
    )
    args = parser.parse_args(argv)
    every = 10 if args.quick else 1

    from xyt_common.ros_domain import claim_domain_id

    claim_domain_id()
    from xyt_testing.bad_input import Tally
    from xyt_testing.ros import RosHarness

    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="xyt-robustness-") as tmp:
        work = Path(tmp)
        total, deaths = Tally(), 0
        ros = RosHarness("robustness_benchmark")
        try:
            tally, alive, outside = _calibration(work, ros, every)
            print(f"calibration_node: {tally.sent} sent, {tally.refused} refused", flush=True)
            total.add(tally)
            deaths += not alive
            burst, second = _burst(work, ros)
            print(f"burst: {json.dumps(burst)}; second instance {second}", flush=True)
            out.update(burst=burst, second_instance=second)
            for name, run in (("sim_stage", lambda: _stage(ros, "sim_stage", every=every)),
                              ("driver_node", lambda: _driver(ros, every)),
                              ("vision_node", lambda: _vision(ros, every))):  # fmt: skip
                tally, alive = run()
                print(f"{name}: {tally.sent} sent, {tally.refused} refused", flush=True)
                total.add(tally)
                deaths += not alive
        finally:
            ros.close()
        out.update(
            bad_requests=total.sent,
            answered=total.answered,
            refused=total.refused,
            node_deaths=deaths,
            hangs=total.hangs,
            written_outside_roots=len(outside),
            problems=total.problems[:10],
        )
        if not args.no_kill9:
            from xyt_calibration.drills import kill9_session

            poses, kill_at = (6, 3) if args.quick else (12, 6)
            k = kill9_session(work / "kill9", poses=poses, kill_at=kill_at)
            print(f"kill9: {json.dumps(k)}", flush=True)
            out["kill9"] = {
                "csv_samples_lost": k["csv_samples_lost"],
                "bag_seconds_lost": k["bag_seconds_lost"],
                "bag_measurements_lost": k["bag_measurements_lost"],
            }
        out.update(_hostile_files(work / "files"))
    if not args.no_size:
        n = 10_000 if args.quick else 100_000
        res = _identify_size(n)
        ok = [r for r in res.values() if "s" in r]
        out["identify_100k"] = {
            "s": max(r["s"] for r in ok) if ok else None,
            "peak_mb": max(r["peak_mb"] for r in ok) if ok else None,
            "methods": sorted(res),
            "n": n,
        }
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
