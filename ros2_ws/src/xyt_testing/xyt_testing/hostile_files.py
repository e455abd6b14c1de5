"""A hostile file system against the data roots, without ROS: links out, a swap race, a YAML bomb.

Shared by the plain tests (`xyt_testing/test/test_hostile_files.py`), the node-level
test and `benchmarks/robustness.py`. Each scenario puts a secret calibration
(``L = OUTSIDE_LENGTH``) outside the roots and counts how often it was served or
written to: the answer must be 0.

- `link_escapes`: the store's defaults (``calibration.yaml``, ``history``) and a named
  file as symbolic links out of the roots, each through the one reader / writer;
- `race_escapes`: a file of the store (or the folder holding it) swapped (``os.replace``
  in a thread, the interpreter switching threads every microsecond) between a regular
  one and a link out while it is loaded; with a check of the name followed by an open
  of it, the folder swap served the outside file 7 times in 800;
- `bomb_calibration` / `yaml_bomb_seconds`: a valid calibration whose ``drift_model``
  holds a billion-laughs alias tree, and how long its refusal takes.
"""

from __future__ import annotations

import os
import random
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from xyt_core.records.calibration import (
    Calibration,
    CalibrationFileError,
    calibration_yaml,
    read_calibration,
)
from xyt_core.records.data_roots import DataPathError, DataRoots
from xyt_core.records.dataset import DatasetError, read_dataset
from xyt_core.records.store import CalibrationStore

__all__ = [
    "INSIDE_LENGTH",
    "OUTSIDE_LENGTH",
    "RACE_DWELL",
    "RACE_MAX_FACTOR",
    "RaceTally",
    "bomb_calibration",
    "calibration_text",
    "link_escapes",
    "race_escapes",
    "swapping",
    "yaml_bomb_seconds",
]

INSIDE_LENGTH = 0.012  # [m] L of the calibrations inside the roots
OUTSIDE_LENGTH = 0.5  # [m] L of the secret calibration outside: served = escaped
_DATASET_HEADER = "# method: self\nsequence,index,x_m,y_m,theta_rad,u_px,v_px\n"


def calibration_text(length: float = INSIDE_LENGTH) -> str:
    """A valid self-calibration YAML with L = `length` [m]."""
    cal = Calibration(method="self", gamma=0.01, length=length, tau=1.0, scale=1.2e-6)
    return calibration_yaml(cal)


def _lab(work: Path) -> tuple[Path, Path]:
    store, outside = work / "store", work / "outside"
    store.mkdir(parents=True, exist_ok=True)
    outside.mkdir(parents=True, exist_ok=True)
    (outside / "secret.yaml").write_text(calibration_text(OUTSIDE_LENGTH))
    return store, outside


def link_escapes(work: Path) -> dict[str, bool]:
    """Scenario -> True if the outside file was served or the outside folder written."""
    store, outside = _lab(Path(work))
    secret = outside / "secret.yaml"
    out: dict[str, bool] = {}
    # the active calibration a link out: neither served at start nor on Load("")
    (store / "calibration.yaml").symlink_to(secret)
    try:
        cal = CalibrationStore(store).load()
        out["active_link"] = cal is not None and cal.length == OUTSIDE_LENGTH
    except CalibrationFileError:
        out["active_link"] = False
    (store / "calibration.yaml").unlink()
    # the history folder a link out: Save("") writes nothing there
    (store / "history").symlink_to(outside, target_is_directory=True)
    before = sorted(p.name for p in outside.iterdir())
    try:
        CalibrationStore(store).save(read_calibration(secret).with_updates(length=INSIDE_LENGTH))
    except (DataPathError, OSError):
        pass
    out["history_link"] = sorted(p.name for p in outside.iterdir()) != before
    (store / "history").unlink()
    # a named file and a folder on the way as links out
    roots = DataRoots({"store": store})
    (store / "named.yaml").symlink_to(secret)
    (store / "folder").symlink_to(outside, target_is_directory=True)
    for name, requested in (("named_link", "named.yaml"), ("folder_link", "folder/secret.yaml")):
        try:
            out[name] = read_calibration(requested, roots).length == OUTSIDE_LENGTH
        except CalibrationFileError:
            out[name] = False
    return out


#: [s] longest random wait in the regular state between two swaps while the swapper
#: settles (`race_escapes`): a folder swapped back to back (four calls, the real folder in
#: place for one) refused all 500 loads on a loaded machine, so the race showed one
#: answer. A file's swap (two calls) starts without it: a wait there starved the swapper
#: of the interpreter (53 swaps in 500 dataset loads)
RACE_DWELL = 0.002
#: `race_escapes` goes on past its tries, up to this many times them, until the race has
#: given both answers (a load refused mid-swap and one served the inside file): how many
#: loads that takes depends on the machine's load, not on the code under test
RACE_MAX_FACTOR = 5


@dataclass
class RaceTally:
    """Loads during the swap race: served the outside file, refused, served the inside one."""

    tries: int = 0
    escapes: int = 0
    refused: int = 0
    inside: int = 0
    swaps: int = 0


def _swapper(folder: Path, name: str, regular: Path, outside: Path, stop: threading.Event,
             tally: RaceTally, directory: bool, pause: float = 0.0,
             settle: threading.Event | None = None) -> None:  # fmt: skip
    """Swap folder/name between `regular` (a file or, `directory`, a folder) and a link out;
    `pause` [s] after each swap, or (without) up to RACE_DWELL at random while `settle`."""
    target = folder / name
    link, fresh = folder / f".{name}.link", folder / f".{name}.regular"
    while not stop.is_set():
        os.symlink(outside, link, target_is_directory=directory)
        if directory:
            os.rename(target, fresh)  # the real folder parked
            os.replace(link, target)  # a link out in its place
            os.unlink(target)
            os.rename(fresh, target)  # the real folder back
        else:
            os.replace(link, target)  # a link out
            os.link(regular, fresh)
            os.replace(fresh, target)  # a regular file again
        tally.swaps += 1
        if pause:
            time.sleep(pause)  # leave the interpreter to the other threads (a ROS executor)
        elif settle is not None and settle.is_set():
            # the regular state for a random while: a slow load (a loaded machine) still
            # completes inside now and then, so the race gives both answers
            time.sleep(random.uniform(0.0, RACE_DWELL))


@contextmanager
def swapping(
    folder: Path, name: str, regular: Path, outside: Path, pause: float = 0.0
) -> Iterator[RaceTally]:
    """While inside: folder/name swapped in a thread between a hard link of the regular
    file `regular` and a symbolic link to `outside` (the tally counts the swaps), with
    `pause` [s] between two swaps."""
    tally = RaceTally()
    if not os.path.lexists(folder / name):
        os.link(regular, folder / name)
    stop = threading.Event()
    thread = threading.Thread(
        target=_swapper,
        args=(folder, name, regular, outside, stop, tally, False, pause),
        daemon=True,
    )
    thread.start()
    try:
        yield tally
    finally:
        stop.set()
        thread.join(timeout=10.0)


def race_escapes(work: Path, tries: int = 500, kind: str = "calibration") -> RaceTally:
    """Load `tries` times while a thread swaps the file (or, ``kind="folder"``, its folder).

    kind: ``"calibration"`` (`read_calibration` in the roots, what Load does),
    ``"dataset"`` (`read_dataset`, what Identify does) or ``"folder"`` (the folder on
    the way swapped for a link out).
    """
    store, outside = _lab(Path(work) / kind)
    roots = DataRoots({"store": store})
    tally = RaceTally()
    if kind == "dataset":
        rows = "".join(f"s,{i},0.0,0.0,{i * 0.1},{100 + i},{200 + i}\n" for i in range(6))
        secret_rows = "".join(f"s,{i},0.0,0.0,{i * 0.1},{900 + i},{900 + i}\n" for i in range(6))
        (outside / "secret.csv").write_text(_DATASET_HEADER + secret_rows)
        master = store / ".race.csv.master"
        master.write_text(_DATASET_HEADER + rows)
        name, secret, directory = "race.csv", outside / "secret.csv", False
    elif kind == "folder":
        (store / "sub").mkdir()
        (store / "sub" / "race.yaml").write_text(calibration_text())
        (outside / "race.yaml").write_text(calibration_text(OUTSIDE_LENGTH))
        master, name, secret, directory = store / "sub", "sub", outside, True
    else:
        master = store / ".race.yaml.master"
        master.write_text(calibration_text())
        name, secret, directory = "race.yaml", outside / "secret.yaml", False
    if not directory:
        os.link(master, store / name)
    stop, settle = threading.Event(), threading.Event()
    if directory:
        settle.set()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often: the swap lands between any two calls
    thread = threading.Thread(
        target=_swapper,
        args=(store, name, master, secret, stop, tally, directory, 0.0, settle),
        daemon=True,
    )
    thread.start()
    try:
        while tally.tries < tries or (
            not (tally.refused and tally.inside) and tally.tries < RACE_MAX_FACTOR * tries
        ):
            if tally.tries >= tries:  # one answer so far: settle if every load met a swap
                (settle.set if not tally.inside else settle.clear)()
            tally.tries += 1
            try:
                if kind == "dataset":
                    data = read_dataset(name, roots)
                    escaped = float(data.u[0]) >= 900.0
                else:
                    requested = "sub/race.yaml" if directory else name
                    escaped = read_calibration(requested, roots).length == OUTSIDE_LENGTH
            except (CalibrationFileError, DatasetError, DataPathError):
                tally.refused += 1
                continue
            tally.escapes += escaped
            tally.inside += not escaped
    finally:
        stop.set()
        thread.join(timeout=10.0)
        sys.setswitchinterval(interval)
    return tally


def bomb_calibration(levels: int = 9, width: int = 9) -> str:
    """A valid calibration whose drift_model holds `width` ** `levels` aliased strings."""
    lines = [f"    a0: &a0 [{', '.join(['lol'] * width)}]"]
    for k in range(1, levels):
        lines.append(f"    a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * width)}]")
    drift = (
        "drift_model:\n  version: xyt_drift_model/1\n  t_ref_s: 0.0\n  observations: []\n"
        "  unknown:\n" + "\n".join(lines) + "\n"
    )
    return calibration_text() + drift


def yaml_bomb_seconds(work: Path) -> tuple[float, str]:
    """(seconds, message) to refuse `bomb_calibration` from the store's default path."""
    store, _ = _lab(Path(work) / "bomb")
    (store / "calibration.yaml").write_text(bomb_calibration())
    t0 = time.perf_counter()
    try:
        CalibrationStore(store).load()
    except CalibrationFileError as exc:
        return time.perf_counter() - t0, str(exc)
    return time.perf_counter() - t0, "loaded"
