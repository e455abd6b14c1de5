"""The one way into the data roots and the one YAML loader, against hostile files.

Real files and real symbolic links: the store's defaults as links out, a failed or
refused save (nothing of the store changes), a read-only store for root, duplicate
keys, an alias bomb in drift_model, unknown keys, error text without the file's.
"""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from xyt_core.records import safe_files
from xyt_core.records.calibration import (
    Calibration,
    CalibrationFileError,
    calibration_yaml,
    read_calibration,
)
from xyt_core.records.data_roots import DataPathError, DataRoots
from xyt_core.records.safe_files import FileWrite, open_beneath, write_files
from xyt_core.records.store import CalibrationStore
from xyt_core.records.yaml_files import YamlFileError, load_yaml

SECRET = "s3cr3t-content-of-another-file"


def cal(length: float = 0.012) -> Calibration:
    return Calibration(method="self", gamma=0.01, length=length, tau=1.0, scale=1.2e-6)


def snapshot(folder: Path) -> dict[str, bytes | str]:
    """Every entry below `folder`: file bytes, link targets, folders (no link followed)."""
    out: dict[str, bytes | str] = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(folder))
            if p.is_symlink():
                out[rel] = "-> " + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = p.read_bytes()
    return out


@pytest.fixture
def lab(tmp_path):
    store, outside = tmp_path / "store", tmp_path / "outside"
    store.mkdir()
    outside.mkdir()
    (outside / "secret.yaml").write_text(calibration_yaml(cal(0.5)))
    return store, outside


# -- the store's defaults: never through a link out (a node serves them at start, Load(""))


def test_an_active_calibration_that_links_out_is_refused(lab):
    store, outside = lab
    (store / "calibration.yaml").symlink_to(outside / "secret.yaml")
    with pytest.raises(CalibrationFileError, match="outside the data roots"):
        CalibrationStore(store).load()
    # a link inside the store's folder is still followed (a root's own layout)
    (store / "calibration.yaml").unlink()
    (store / "v1.yaml").write_text(calibration_yaml(cal(0.02)))
    (store / "calibration.yaml").symlink_to(store / "v1.yaml")
    assert CalibrationStore(store).load().length == pytest.approx(0.02)


def test_a_history_folder_that_links_out_gets_nothing_and_the_store_is_unchanged(lab):
    store, outside = lab
    (store / "history").symlink_to(outside, target_is_directory=True)
    before, outside_before = snapshot(store), snapshot(outside)
    with pytest.raises(DataPathError, match="outside the data roots"):
        CalibrationStore(store).save(cal())
    assert snapshot(store) == before and snapshot(outside) == outside_before


def test_open_beneath_refuses_a_link_on_every_component_hidden_names_too(tmp_path):
    (tmp_path / ".hidden" / "deep").mkdir(parents=True)
    (tmp_path / ".hidden" / "deep" / ".f").write_text("x")
    fd = open_beneath(tmp_path, tmp_path / ".hidden" / "deep" / ".f")
    assert os.read(fd, 10) == b"x"
    os.close(fd)
    (tmp_path / ".l").symlink_to(tmp_path / ".hidden")
    (tmp_path / ".hidden" / ".lf").symlink_to(tmp_path / ".hidden" / "deep" / ".f")
    for path in (tmp_path / ".l" / "deep" / ".f", tmp_path / ".hidden" / ".lf"):
        with pytest.raises(OSError) as err:
            open_beneath(tmp_path, path)
        assert err.value.errno in (errno.ELOOP, errno.ENOTDIR), path


# -- a save is all or nothing


@pytest.mark.parametrize("failing", [1, 2, 3])
def test_a_save_failing_at_any_file_changes_nothing(lab, monkeypatch, failing):
    """The write of the history version, calibration.yaml or the URDF fails (EFBIG)."""
    store, _ = lab
    s = CalibrationStore(store)
    s.save(cal(0.02))
    before = snapshot(store)
    real, calls = safe_files._write_temp, []

    def write_temp(dfd, item, k):
        calls.append(item.name)
        if len(calls) == failing:
            raise OSError(errno.EFBIG, "File too large")
        return real(dfd, item, k)

    monkeypatch.setattr(safe_files, "_write_temp", write_temp)
    with pytest.raises(DataPathError, match="File too large"):
        s.save(cal(0.03))
    assert snapshot(store) == before
    assert s.load().length == pytest.approx(0.02) and len(s.history()) == 1


def test_a_rename_failing_midway_puts_back_what_was_renamed(tmp_path, monkeypatch):
    (tmp_path / "a").write_text("old a")
    items = [FileWrite(tmp_path, "new", b"n", False), FileWrite(tmp_path, "a", b"new a"),
             FileWrite(tmp_path, "b", b"b")]  # fmt: skip
    real, count = os.link, []

    def link(*args, **kwargs):
        count.append(1)
        if len(count) == 3:  # new (link), a (backup link), b (link): the last one fails
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*args, **kwargs)

    monkeypatch.setattr(safe_files.os, "link", link)
    with pytest.raises(OSError, match="No space"):
        write_files(tmp_path, items)
    monkeypatch.undo()
    assert snapshot(tmp_path) == {"a": b"old a"}


@pytest.mark.ros  # a child process: RLIMIT_FSIZE applies to the whole process
def test_a_save_under_a_file_size_limit_is_refused_and_changes_nothing(lab):
    store, _ = lab
    CalibrationStore(store).save(cal(0.02))
    before = snapshot(store)
    script = textwrap.dedent(
        f"""
        import resource, signal, sys
        from xyt_core.records.calibration import Calibration
        from xyt_core.records.store import CalibrationStore
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))  # ulimit -f 2
        try:
            CalibrationStore({str(store)!r}).save(
                Calibration(method="self", gamma=0.01, length=0.03, tau=1.0, scale=1.2e-6))
        except ValueError as exc:
            print("refused:", exc)
            sys.exit(0)
        print("saved")
        """
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("refused:") and "File too large" in done.stdout, done.stdout
    assert snapshot(store) == before
    assert CalibrationStore(store).load().length == pytest.approx(0.02)


@pytest.mark.parametrize("folder", ["store", "history"])
def test_a_read_only_store_is_refused_for_the_default_path_also_for_root(lab, folder):
    store, _ = lab
    s = CalibrationStore(store)
    s.save(cal(0.02))
    target = store if folder == "store" else store / "history"
    before = snapshot(store)
    target.chmod(0o555)
    try:
        with pytest.raises(DataPathError, match="read-only") as err:
            s.save(cal(0.03))
        assert err.value.kind == "read_only"
        assert snapshot(store) == before
        # a named path in the same folder is refused alike
        with pytest.raises(DataPathError, match="read-only"):
            DataRoots({"store": store}).write_text("x.yaml" if folder == "store" else
                                                   "history/x.yaml", "x")  # fmt: skip
    finally:
        target.chmod(0o755)


def test_a_missing_store_is_made_but_not_inside_a_read_only_folder(tmp_path):
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        with pytest.raises(DataPathError):
            CalibrationStore(parent / "store").save(cal())
        assert list(parent.iterdir()) == []
    finally:
        parent.chmod(0o755)
    assert CalibrationStore(tmp_path / "none").load() is None
    s = CalibrationStore(tmp_path / "new" / "store")
    s.save(cal())
    assert stat.S_IMODE((tmp_path / "new" / "store" / "history").stat().st_mode) == 0o755


# -- one YAML loader: duplicate keys, alias bombs, unknown keys, no file text in errors


def test_a_duplicate_key_is_refused_with_the_key_and_the_file_named(lab):
    store, _ = lab
    text = calibration_yaml(cal(0.012))
    twice = text + "parameters:\n  length: 0.5\n"
    assert yaml.safe_load(twice)["parameters"]["length"] == 0.5  # PyYAML: the last one wins
    (store / "dup.yaml").write_text(twice)
    with pytest.raises(CalibrationFileError) as err:
        read_calibration("dup.yaml", DataRoots({"store": store}))
    assert "'parameters' given twice" in str(err.value) and "dup.yaml" in str(err.value)
    with pytest.raises(YamlFileError, match="'x' given twice at line 3"):
        load_yaml("a:\n  x: 1\n  x: 2\n", "f.yaml")
    # merge keys (<<) are not duplicates; an own key overrides a merged one
    assert load_yaml("b: &b {x: 1}\nc: {<<: *b, x: 2}\n", "f.yaml")["c"] == {"x": 2}


def test_a_billion_laughs_drift_model_is_refused_before_it_expands(lab):
    store, _ = lab
    levels = ["    a0: &a0 [" + ", ".join(["lol"] * 9) + "]"]
    levels += [f"    a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 9) + "]" for k in range(1, 9)]
    drift = "drift_model:\n  version: xyt_drift_model/1\n  unknown:\n" + "\n".join(levels) + "\n"
    (store / "calibration.yaml").write_text(calibration_yaml(cal()) + drift)
    with pytest.raises(CalibrationFileError, match="aliases expanded"):
        CalibrationStore(store).load()
    with pytest.raises(YamlFileError, match="refers to itself"):
        load_yaml("a: &a [1, *a]\n", "loop.yaml")


def test_unknown_keys_of_a_section_are_dropped_never_written_back(lab):
    store, _ = lab
    drift = (
        "drift_model:\n  version: xyt_drift_model/1\n  t_ref_s: 5.0\n  observations: []\n"
        "  planted: {deep: [1, 2, 3]}\n"
    )
    (store / "calibration.yaml").write_text(calibration_yaml(cal()) + drift)
    s = CalibrationStore(store)
    loaded = s.load()
    assert "planted" not in loaded.drift_model and loaded.drift_model["t_ref_s"] == 5.0
    s.save(loaded)
    assert "planted" not in (store / "calibration.yaml").read_text()
    assert "planted" not in s.history()[-1].read_text()


def test_yaml_errors_name_the_file_never_its_text(tmp_path):
    for text in (f"a: [{SECRET}\n", f"x: !!python/name:{SECRET}\n",
                 f"\x00{SECRET}", f"- !!binary {SECRET}\n"):  # fmt: skip
        with pytest.raises(YamlFileError) as err:
            load_yaml(text, tmp_path / "f.yaml")
        message = str(err.value)
        assert "f.yaml" in message and SECRET[:6] not in message, message
