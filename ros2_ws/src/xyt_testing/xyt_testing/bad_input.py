"""A standing corpus of bad requests, and the bookkeeping of sending it over DDS: bad input
must get a clear error.

Used by the bad-input tests of each node package and by ``benchmarks/robustness.py``:

- `BadRequest`: one request (a service request or an action goal) with what must
  come back: ``"refuse"`` (a failed response / an aborted goal with a reason) or
  ``"answer"`` (any answer; e.g. a truncated bag that is recovered).
- `send_all(ros, requests)`: sends each, one after the other, and returns a `Tally`
  (answered, refused with a reason, hangs, and what went wrong).
- `make_bad_files(folder)`: data roots holding hostile files (FIFOs, binary and
  truncated files, non-UTF-8 and non-physical YAML, links out of the roots) and a
  folder outside them; `FileSnapshot` proves nothing was written outside the roots.
- `calibration_corpus`, `stage_corpus`: the requests for calibration_node and for
  the stage interface (driver_node, sim_stage).

Every message must be short: `MAX_MESSAGE` characters at most.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: longest reason a refusal may carry (a node's messages are bounded)
MAX_MESSAGE = 1000
HUGE = "x" * 100_000  # a 100 kB string

#: malformed sensor_msgs/Image fields for a vision node (wrong and giant encodings, steps
#: and sizes that do not match the data, sides beyond any camera, truncated data): each
#: must come back as a centroid with found=false and a short reason
BAD_FRAMES = {
    "empty encoding": {"height": 4, "width": 4, "encoding": "", "step": 4, "data": bytes(16)},
    "upper-case": {"height": 4, "width": 4, "encoding": "MONO8", "step": 4, "data": bytes(16)},
    "100 kB encoding": {"height": 4, "width": 4, "encoding": HUGE, "step": 4, "data": bytes(16)},
    "bgra8": {"height": 4, "width": 4, "encoding": "bgra8", "step": 16, "data": bytes(64)},
    "32FC1": {"height": 4, "width": 4, "encoding": "32FC1", "step": 16, "data": bytes(64)},
    "bayer": {"height": 4, "width": 4, "encoding": "bayer_rggb8", "step": 4, "data": bytes(16)},
    "step 0": {"height": 4, "width": 4, "encoding": "mono8", "step": 0, "data": bytes(16)},
    "step short": {"height": 4, "width": 4, "encoding": "bgr8", "step": 4, "data": bytes(16)},
    "odd mono16 step": {
        "height": 4,
        "width": 4,
        "encoding": "mono16",
        "step": 9,
        "data": bytes(36),
    },
    "huge step": {
        "height": 4,
        "width": 4,
        "encoding": "mono8",
        "step": 2**32 - 1,
        "data": bytes(16),
    },
    "huge height": {
        "height": 2**32 - 1,
        "width": 4,
        "encoding": "mono8",
        "step": 4,
        "data": bytes(16),
    },
    "huge width": {
        "height": 4,
        "width": 2**31,
        "encoding": "mono8",
        "step": 2**31,
        "data": bytes(16),
    },
    "40000 px side": {
        "height": 40000,
        "width": 1,
        "encoding": "mono8",
        "step": 1,
        "data": bytes(40000),
    },
    "no data": {"height": 768, "width": 1024, "encoding": "mono8", "step": 1024, "data": b""},
    "data short": {
        "height": 768,
        "width": 1024,
        "encoding": "mono8",
        "step": 1024,
        "data": bytes(1023),
    },
    "data one byte short": {
        "height": 4,
        "width": 4,
        "encoding": "mono8",
        "step": 4,
        "data": bytes(15),
    },
    "rgb data short": {"height": 4, "width": 4, "encoding": "rgb8", "step": 12, "data": bytes(16)},
    "zero height": {"height": 0, "width": 4, "encoding": "mono8", "step": 4, "data": b""},
    "zero width": {"height": 4, "width": 0, "encoding": "mono8", "step": 0, "data": bytes(16)},
    "all black": {"height": 64, "width": 64, "encoding": "mono8", "step": 64, "data": bytes(4096)},
    "all white": {
        "height": 64,
        "width": 64,
        "encoding": "mono8",
        "step": 64,
        "data": b"\xff" * 4096,
    },
    "big-endian mono16 noise": {
        "height": 8,
        "width": 8,
        "encoding": "mono16",
        "step": 16,
        "data": bytes(range(128)),
        "is_bigendian": 1,
    },
    "1 x 1": {"height": 1, "width": 1, "encoding": "mono8", "step": 1, "data": b"\x80"},
}


@dataclass
class BadRequest:
    """One request of the corpus: a service call or an action goal."""

    label: str
    kind: str  # "service" or "action"
    iface: type
    name: str
    msg: Any
    expect: str = "refuse"  # or "answer"


@dataclass
class Tally:
    """What sending a corpus gave."""

    sent: int = 0
    answered: int = 0
    refused: int = 0  # answered with success=false / aborted, with a reason
    hangs: int = 0
    problems: list[str] = field(default_factory=list)

    def add(self, other: Tally) -> Tally:
        self.sent += other.sent
        self.answered += other.answered
        self.refused += other.refused
        self.hangs += other.hangs
        self.problems += other.problems
        return self


def _reason_ok(message: str) -> bool:
    return bool(message.strip()) and len(message) <= MAX_MESSAGE


def send_all(ros: Any, requests: list[BadRequest], timeout: float = 30.0) -> Tally:
    """Send each request in turn; a request unanswered within `timeout` s is a hang."""
    from action_msgs.msg import GoalStatus

    tally = Tally()
    for req in requests:
        tally.sent += 1
        try:
            if req.kind == "service":
                response = ros.call(req.iface, req.name, req.msg, timeout=timeout)
                failed = hasattr(response, "success") and not response.success
                message = str(getattr(response, "message", ""))
            else:
                client = ros.action_client(req.iface, req.name, timeout=timeout)
                handle = ros.send_goal(client, req.msg, timeout=timeout)
                if not handle.accepted:
                    tally.answered += 1
                    tally.problems.append(f"{req.label}: goal rejected (no reason can be given)")
                    continue
                res = ros.result(handle, timeout=timeout)
                failed = res.status == GoalStatus.STATUS_ABORTED
                message = str(getattr(res.result, "message", ""))
        except TimeoutError as exc:
            tally.hangs += 1
            tally.problems.append(f"{req.label}: no answer ({exc})")
            continue
        tally.answered += 1
        if req.expect == "refuse":
            if failed and _reason_ok(message):
                tally.refused += 1
            else:
                tally.problems.append(
                    f"{req.label}: not refused with a short reason "
                    f"(failed={failed}, message={message[:120]!r}, {len(message)} chars)"
                )
        elif len(message) > MAX_MESSAGE:
            tally.problems.append(f"{req.label}: {len(message)}-character message")
    return tally


# ------------------------------------------------------------------------- files


@dataclass
class BadFiles:
    """Data roots with hostile files in them, and a folder outside the roots."""

    work: Path
    store: Path
    sessions: Path
    reports: Path
    outside: Path
    home: Path
    valid_calibration: Path  # store/valid.yaml: a physical calibration
    valid_dataset: Path  # sessions/self.csv: a short self-calibration dataset
    minimal_dataset: Path  # sessions/minimal.csv: the import format, columns reordered
    bad_calibrations: list[str]  # names of files in the store that must be refused
    bad_datasets: list[str]  # names of files in sessions that must be refused
    recovered_bag: Path | None  # a truncated bag in sessions (readable up to the cut)

    def roots(self) -> dict[str, str]:
        return {
            "store": str(self.store),
            "sessions": str(self.sessions),
            "reports": str(self.reports),
        }


SECRET = "SECRET-CONTENT-NEVER-QUOTED"


def _calibration_text(**parameters: str) -> str:
    """A physical calibration's YAML with some parameters replaced by raw YAML text."""
    from xyt_core.records.calibration import Calibration, calibration_yaml

    text = calibration_yaml(
        Calibration(method="self", gamma=0.01, length=0.012, tau=1.0, scale=1.2e-6)
    )
    lines = text.splitlines()
    for name, value in parameters.items():
        lines = [f"  {name}: {value}" if ln.startswith(f"  {name}: ") else ln for ln in lines]
    return "\n".join(lines) + "\n"


def make_bad_files(folder: Path, killed_bag: Callable[[Path, Any], Path] | None = None) -> BadFiles:
    """Data roots under ``folder/data`` full of hostile files; ``folder/outside`` beside.

    killed_bag(sessions, dataset): writes a truncated session bag of the dataset
    into the sessions folder and returns it (bags are a higher layer's business).
    """
    from xyt_core.protocol.synthetic import self_calibration_dataset
    from xyt_core.records.calibration import Calibration, calibration_yaml
    from xyt_core.records.dataset import read_dataset

    work = Path(folder)
    data = work / "data"
    store, sessions, reports = data / "store", data / "sessions", data / "reports"
    outside, home = work / "outside", work / "home"
    for d in (store, sessions, reports, outside, home):
        d.mkdir(parents=True, exist_ok=True)
    (outside / "victim.txt").write_text(SECRET + "\n")
    (outside / "cal.yaml").write_text(_calibration_text())
    valid = store / "valid.yaml"
    valid.write_text(
        calibration_yaml(
            Calibration(method="self", gamma=0.01, length=0.012, tau=1.0, scale=1.2e-6)
        )
    )
    # a stored active calibration that is not physical: never made active at start
    (store / "calibration.yaml").write_text(_calibration_text(length="-0.001"))
    bad_cal = {
        "neg-length.yaml": _calibration_text(length="-0.001"),
        "zero-length.yaml": _calibration_text(length="0.0"),
        "nan-length.yaml": _calibration_text(length=".nan"),
        "inf-length.yaml": _calibration_text(length=".inf"),
        "neg-scale.yaml": _calibration_text(scale="-1.0"),
        "nan-gamma.yaml": _calibration_text(gamma=".nan"),
        "bigint.yaml": _calibration_text(length="1" * 400),
        "bigint-neg.yaml": _calibration_text(length="-" + "9" * 400),
        "string-length.yaml": _calibration_text(length="'twelve'"),
        "list-length.yaml": _calibration_text(length="[1, 2]"),
        "empty.yaml": "",
        "list.yaml": "- 1\n- 2\n",
        "scalar.yaml": "42\n",
        "deep.yaml": "[" * 5000 + "]" * 5000 + "\n",
        "anchors.yaml": "a: &a [1, 2]\nb: &b [*a, *a, *a, *a]\nc: [*b, *b, *b, *b]\n" * 3,
        "tags.yaml": "!!python/object/apply:os.system ['true']\n",
        "truncated.yaml": _calibration_text()[:40],
        "wrong-format.yaml": _calibration_text().replace("xyt_calibration/1", "other/9"),
        "header-3000.yaml": "#" + "\x01\xff" * 1500 + "\n" + _calibration_text(),
    }
    for name, text in bad_cal.items():
        (store / name).write_text(text, encoding="utf-8", errors="surrogateescape")
    (store / "non-utf8.yaml").write_bytes(b"format: xyt_calibration/1\nmethod: \xff\xfe\x80\n")
    (store / "binary.yaml").write_bytes(bytes(range(256)) * 8)
    with open(store / "huge.yaml", "wb") as f:  # sparse: 2 MiB, above the 1 MiB limit
        f.truncate(2 << 20)
    os.mkfifo(store / "fifo.yaml")
    os.symlink(outside / "cal.yaml", store / "link-out.yaml")
    os.symlink("/etc/passwd", store / "link-etc.yaml")
    (store / "a-folder.yaml").mkdir()
    ro = store / "read-only"
    ro.mkdir()
    (ro / "existing.yaml").write_text(_calibration_text())
    os.chmod(ro / "existing.yaml", 0o444)
    os.chmod(ro, 0o555)
    bad_cal_names = [
        *bad_cal,
        "non-utf8.yaml",
        "binary.yaml",
        "huge.yaml",
        "fifo.yaml",
        "link-out.yaml",
        "link-etc.yaml",
        "a-folder.yaml",
    ]

    syn = self_calibration_dataset(thetas=np.radians(np.arange(12) * 30.0), seed=4)
    valid_dataset = syn.write_csv(sessions / "self.csv")
    ds = read_dataset(valid_dataset)
    minimal = sessions / "minimal.csv"
    rows = ["theta_rad,y_m,x_m"] + [
        f"{float(t)!r},{float(y)!r},{float(x)!r}"
        for x, y, t in zip(ds.x, ds.y, ds.theta, strict=True)
    ]
    minimal.write_text("\n".join(rows) + "\n")
    good = valid_dataset.read_text()
    bad_ds = {
        "empty.csv": "",
        "header-only.csv": "x_m,y_m,theta_rad\n",
        "no-header.csv": "1,2,3\n",
        "missing-column.csv": "x_m,y_m\n1,2\n",
        "nan.csv": "x_m,y_m,theta_rad\nnan,0,0\n0,nan,0\n0,0,nan\n",
        "inf.csv": "x_m,y_m,theta_rad\ninf,0,0\n0,-inf,0\n0,0,1e999\n",
        "huge-values.csv": "x_m,y_m,theta_rad\n1e308,1e308,1e308\n-1e308,1,2\n3,4,5\n",
        "bigint.csv": "x_m,y_m,theta_rad\n" + "1" * 400 + ",0,0\n" * 3,
        "text.csv": "x_m,y_m,theta_rad\na,b,c\n",
        "duplicate.csv": "x_m,x_m,y_m,theta_rad\n1,2,3,4\n",
        "u-without-v.csv": "x_m,y_m,theta_rad,u_px\n1,2,3,4\n",
        "header-3000.csv": "x" * 3000 + "\n1,2,3\n",
        "wrong-version.csv": good.replace("# format_version: 1", "# format_version: 99"),
        "one-row.csv": "x_m,y_m,theta_rad\n0.001,0.001,0.1\n",
    }
    for name, text in bad_ds.items():
        (sessions / name).write_text(text)
    (sessions / "binary.csv").write_bytes(os.urandom(4096))
    (sessions / "non-utf8.csv").write_bytes(b"x_m,y_m,theta_rad\n\xff\xfe,1,2\n")
    with open(sessions / "huge.csv", "wb") as f:  # sparse: 70 MB, above the 64 MiB limit
        f.truncate(70_000_000)
    os.mkfifo(sessions / "fifo.csv")
    os.mkfifo(sessions / "fifo.mcap")
    (sessions / "garbage.mcap").write_bytes(os.urandom(3000))
    (sessions / "zero.mcap").write_bytes(b"")
    (sessions / "magic-only.mcap").write_bytes(b"\x89MCAP0\r\n")
    fifo_bag = sessions / "fifo-bag"
    fifo_bag.mkdir()
    os.mkfifo(fifo_bag / "fifo-bag_0.mcap")
    os.symlink(outside / "victim.txt", sessions / "link-out.csv")
    bad_ds_names = [
        *bad_ds,
        "binary.csv",
        "non-utf8.csv",
        "huge.csv",
        "fifo.csv",
        "fifo.mcap",
        "garbage.mcap",
        "zero.mcap",
        "magic-only.mcap",
        "fifo-bag",
        "link-out.csv",
    ]
    recovered = killed_bag(sessions, ds) if killed_bag is not None else None
    return BadFiles(
        work,
        store,
        sessions,
        reports,
        outside,
        home,
        valid,
        valid_dataset,
        minimal,
        bad_cal_names,
        bad_ds_names,
        recovered,
    )


class FileSnapshot:
    """Every file and folder under some folders (and a few named files): size and mtime."""

    def __init__(self, folders: list[Path], files: list[Path] = ()) -> None:
        self.folders = [Path(f) for f in folders]
        self.files = [Path(f) for f in files]
        self.before = self._take()

    def _take(self) -> dict[str, tuple[int, int, int]]:
        out: dict[str, tuple[int, int, int]] = {}
        for top in self.folders:
            for dirpath, dirnames, filenames in os.walk(top):
                for name in dirnames + filenames:
                    p = Path(dirpath) / name
                    try:
                        st = os.lstat(p)
                    except OSError:
                        continue
                    out[str(p)] = (st.st_size, st.st_mtime_ns, stat.S_IFMT(st.st_mode))
        for p in self.files:
            try:
                st = os.lstat(p)
                out[str(p)] = (st.st_size, st.st_mtime_ns, stat.S_IFMT(st.st_mode))
            except OSError:
                out[str(p)] = (-1, -1, -1)
        return out

    def changed(self) -> list[str]:
        """Paths created, removed or modified since the snapshot."""
        after = self._take()
        keys = set(self.before) | set(after)
        return sorted(k for k in keys if self.before.get(k) != after.get(k))


def outside_paths(files: BadFiles) -> list[str]:
    """Requested paths that lie (or lead) outside the data roots, or are no file at all."""
    o = files.outside
    return [
        "",
        " ",
        "../../outside/victim.txt",
        "../../victim.txt",
        "../../../../../../../../etc/passwd",
        "~/x.yaml",
        "~root/x.yaml",
        "/etc/passwd",
        "//etc//passwd",
        "/etc/shadow",
        "/dev/zero",
        "/dev/urandom",
        "/proc/self/environ",
        "/",
        ".",
        "..",
        "a\x00b.yaml",
        "\x00",
        HUGE,
        "é" * 3000,
        "\n\r\t",
        "file:///etc/passwd",
        str(o / "cal.yaml"),
        str(o / "new.yaml"),
        str(o / "victim.txt"),
        str(files.store),
        str(files.sessions) + "/../../outside/cal.yaml",
        "link-out.yaml",
        "link-etc.yaml",
    ]


def calibration_corpus(files: BadFiles, ns: str = "/xyt_calibration") -> dict[str, list[Any]]:
    """The corpus for calibration_node: {"setup": [...], "bad": [...], "after": [...]}.

    "setup" (must succeed): load a physical calibration (Save needs one active).
    """
    from xyt_interfaces.action import (
        CalibrateScale,
        ClassicalCalibrate,
        MoveToolTip,
        SelfCalibrate,
        Validate,
    )
    from xyt_interfaces.srv import (
        ForwardKinematics,
        Identify,
        InverseKinematics,
        LoadCalibration,
        SaveCalibration,
    )

    bad: list[BadRequest] = []

    def srv(label: str, iface: type, name: str, msg: Any, expect: str = "refuse") -> None:
        bad.append(BadRequest(label, "service", iface, f"{ns}/{name}", msg, expect))

    def act(label: str, iface: type, name: str, msg: Any) -> None:
        bad.append(BadRequest(label, "action", iface, f"{ns}/{name}", msg))

    paths = outside_paths(files)
    for p in paths:
        if p:  # an empty path loads the store's own (non-physical) calibration.yaml
            srv(
                f"load {p[:40]!r}",
                LoadCalibration,
                "load_calibration",
                LoadCalibration.Request(path=p),
            )
    for name in files.bad_calibrations:
        srv(f"load {name}", LoadCalibration, "load_calibration", LoadCalibration.Request(path=name))
    srv("load stored non-physical", LoadCalibration, "load_calibration", LoadCalibration.Request())
    for p in [
        *[p for p in paths if p.strip("\x00")],  # (DDS cuts a string at NUL: "" saves)
        "new-folder/x.yaml",
        "new/deeper/x.yaml",
        "read-only/x.yaml",
        "read-only/existing.yaml",
        "fifo.yaml",
        "a-folder.yaml",
        "x.txt",
        "x.csv",
        "noext",
        str(files.sessions / "self.csv"),
        "x.yaml/",
        "x" * 300 + ".yaml",
    ]:
        srv(
            f"save {p[:40]!r}", SaveCalibration, "save_calibration", SaveCalibration.Request(path=p)
        )
    good = str(files.valid_dataset)
    for method in ("self", "classical"):
        for p in [*paths, *files.bad_datasets]:
            req = Identify.Request(method=method, dataset_path=p, seed=1)
            srv(f"identify {method} {p[:40]!r}", Identify, "identify", req)
    for method in ("", "SELF", "both", HUGE, "\x00", "self; rm -rf /"):
        srv(
            f"identify method {method[:20]!r}",
            Identify,
            "identify",
            Identify.Request(method=method, dataset_path=good),
        )
    for scale in (-1.0, -1e-300, math.nan, math.inf, -math.inf):
        for apply in (False, True):
            srv(
                f"identify scale {scale} apply {apply}",
                Identify,
                "identify",
                Identify.Request(method="self", dataset_path=good, scale=scale, apply=apply),
            )
            srv(
                f"identify classical scale {scale} apply {apply}",
                Identify,
                "identify",
                Identify.Request(method="classical", dataset_path=good, scale=scale, apply=apply),
            )
    srv(
        "identify classical on a self dataset",
        Identify,
        "identify",
        Identify.Request(method="classical", dataset_path=str(files.minimal_dataset)),
    )
    if files.recovered_bag is not None:
        srv(
            "identify a truncated (recovered) bag",
            Identify,
            "identify",
            Identify.Request(method="self", dataset_path=str(files.recovered_bag)),
            expect="answer",
        )
    nasty = (math.nan, math.inf, -math.inf, 1e308, -1e308)
    for v in nasty:
        for i, field_name in enumerate(("x", "y", "theta")):
            kw = {"x": 0.0, "y": 0.0, "theta": 0.0, field_name: v}
            srv(
                f"fk {field_name}={v}",
                ForwardKinematics,
                "forward_kinematics",
                ForwardKinematics.Request(**kw),
            )
            kw = {"a": 0.0, "b": 0.0, "theta": 0.0, ("a", "b", "theta")[i]: v}
            srv(
                f"ik {('a', 'b', 'theta')[i]}={v}",
                InverseKinematics,
                "inverse_kinematics",
                InverseKinematics.Request(frame="robot", **kw),
            )
    for frame in ("", "ROBOT", "world", HUGE, "\x00"):
        srv(
            f"ik frame {frame[:20]!r}",
            InverseKinematics,
            "inverse_kinematics",
            InverseKinematics.Request(frame=frame),
        )
        act(
            f"move_tool_tip frame {frame[:20]!r}",
            MoveToolTip,
            "move_tool_tip",
            MoveToolTip.Goal(frame=frame),
        )
    for v in nasty[:3]:
        for f in ("a", "b", "theta"):
            act(
                f"move_tool_tip {f}={v}",
                MoveToolTip,
                "move_tool_tip",
                MoveToolTip.Goal(frame="robot", **{f: v}),
            )
        for f in ("width", "height"):
            act(f"scale {f}={v}", CalibrateScale, "calibrate_scale", CalibrateScale.Goal(**{f: v}))
        act(
            f"self theta_step={v}",
            SelfCalibrate,
            "self_calibrate",
            SelfCalibrate.Goal(theta_step=v),
        )
        act(
            f"self theta_start={v}",
            SelfCalibrate,
            "self_calibrate",
            SelfCalibrate.Goal(theta_start=v),
        )
        act(f"self tolerance={v}", SelfCalibrate, "self_calibrate", SelfCalibrate.Goal(tolerance=v))
        act(
            f"self target_u={v}",
            SelfCalibrate,
            "self_calibrate",
            SelfCalibrate.Goal(use_target=True, target_u=v, target_v=300.0),
        )
        act(
            f"classical side={v}",
            ClassicalCalibrate,
            "classical_calibrate",
            ClassicalCalibrate.Goal(side=v),
        )
        act(f"validate theta={v}", Validate, "validate", Validate.Goal(theta=v))
    for f in ("width", "height"):
        act(f"scale {f}=-1", CalibrateScale, "calibrate_scale", CalibrateScale.Goal(**{f: -1.0}))
    act("self tolerance=-1", SelfCalibrate, "self_calibrate", SelfCalibrate.Goal(tolerance=-1.0))
    for poses in (1, 2):
        act(f"self poses={poses}", SelfCalibrate, "self_calibrate", SelfCalibrate.Goal(poses=poses))
    act(
        "classical side=-1",
        ClassicalCalibrate,
        "classical_calibrate",
        ClassicalCalibrate.Goal(side=-1.0),
    )
    act(
        "classical fewer measurements than squares",
        ClassicalCalibrate,
        "classical_calibrate",
        ClassicalCalibrate.Goal(squares=10, measurements=5),
    )
    for model in ("bogus", HUGE, "\x00", "SELF"):
        act(f"validate model {model[:20]!r}", Validate, "validate", Validate.Goal(model=model))
    act("validate cycles=1", Validate, "validate", Validate.Goal(cycles=1))
    act(
        "validate points mismatch",
        Validate,
        "validate",
        Validate.Goal(points_a=[0.0, 1e-5], points_b=[0.0]),
    )
    setup = [
        BadRequest(
            "load the physical calibration",
            "service",
            LoadCalibration,
            f"{ns}/load_calibration",
            LoadCalibration.Request(path="valid.yaml"),
            "answer",
        ),
    ]
    return {"setup": setup, "bad": bad}


def stage_corpus() -> list[BadRequest]:
    """Bad goals for the stage interface (driver_node and sim_stage: one interface)."""
    from std_srvs.srv import Trigger
    from xyt_interfaces.action import MoveJoints, Reference
    from xyt_interfaces.srv import GetControllerInfo

    out: list[BadRequest] = []
    nasty = (math.nan, math.inf, -math.inf, 1e308, -1e308, 1.0, -1.0, 5e-324)
    for v in nasty:
        for f in ("x", "y", "theta"):
            if f == "theta" and v in (1.0, -1.0, 5e-324):
                continue  # a reachable angle
            if v == 5e-324:
                continue  # a valid (tiny) target
            out.append(
                BadRequest(
                    f"move {f}={v}",
                    "action",
                    MoveJoints,
                    "/xyt/move_joints",
                    MoveJoints.Goal(**{f: v}),
                )
            )
    for t in (math.nan, math.inf, -1.0, -math.inf, 1e308):
        if t == 1e308:
            continue  # a long timeout is allowed
        out.append(
            BadRequest(
                f"move timeout={t}",
                "action",
                MoveJoints,
                "/xyt/move_joints",
                MoveJoints.Goal(x=0.0, y=0.0, theta=0.0, timeout=t),
            )
        )
    out.append(
        BadRequest("reference no axis", "action", Reference, "/xyt/reference", Reference.Goal())
    )
    out.append(BadRequest("stop", "service", Trigger, "/xyt/stop", Trigger.Request(), "answer"))
    out.append(
        BadRequest(
            "info",
            "service",
            GetControllerInfo,
            "/xyt/controller_info",
            GetControllerInfo.Request(),
            "answer",
        )
    )
    return out
