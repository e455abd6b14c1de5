"""Data roots: requests cannot reach files outside the configured folders, block or leak."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest
from xyt_core.records.data_roots import (
    DIR_MODE,
    FILE_MODE,
    MAX_MESSAGE_CHARS,
    DataPathError,
    DataRoots,
)


@pytest.fixture
def lab(tmp_path):
    """Three roots inside tmp_path/lab and a victim file beside them."""
    base = tmp_path / "lab"
    for name in ("store", "runs", "sessions"):
        (base / name).mkdir(parents=True)
    (tmp_path / "victim.txt").write_text("secret victim content\n")
    roots = DataRoots(
        {"store": base / "store", "runs": base / "runs", "sessions": base / "sessions"},
        default="store",
    )
    return roots, tmp_path


def refused(kind: str, call, *args, **kwargs) -> DataPathError:
    with pytest.raises(DataPathError) as err:
        call(*args, **kwargs)
    assert err.value.kind == kind, str(err.value)
    assert len(str(err.value)) <= MAX_MESSAGE_CHARS
    return err.value


def files_under(path: Path) -> set[str]:
    return {str(p.relative_to(path)) for p in path.rglob("*")}


# ------------------------------------------------------------------ resolution


def test_relative_paths_are_taken_in_the_named_root(lab):
    roots, base = lab
    store = base / "lab" / "store"
    assert roots.resolve("cal.yaml") == store / "cal.yaml"
    assert roots.resolve("a/../cal.yaml") == store / "cal.yaml"
    assert roots.resolve("s1/x.csv", root="runs") == base / "lab" / "runs" / "s1" / "x.csv"
    assert roots.resolve(base / "lab" / "runs" / "r.csv") == base / "lab" / "runs" / "r.csv"
    assert roots.root_of(store / "cal.yaml") == "store"
    assert roots.root_of(base / "victim.txt") is None


@pytest.mark.parametrize(
    "requested", ["../../victim.txt", "../victim.txt", "sub/../../../victim.txt"]
)
def test_dot_dot_escapes_are_refused(lab, requested):
    roots, base = lab
    err = refused("outside", roots.resolve, requested)
    assert "outside the data roots" in str(err)
    refused("outside", roots.write_text, requested, "pwned")
    assert (base / "victim.txt").read_text() == "secret victim content\n"


def test_home_and_absolute_paths_outside_are_refused(lab, monkeypatch):
    roots, base = lab
    home = base / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    refused("outside", roots.write_text, "~/x.yaml", "pwned")
    assert not (home / "x.yaml").exists()
    refused("outside", roots.resolve, str(base / "victim.txt"))
    refused("outside", roots.read_text, "/etc/passwd", max_bytes=1 << 20)


def test_within_restricts_the_roots(lab):
    roots, base = lab
    path = base / "lab" / "runs" / "r.csv"
    assert roots.resolve(path, within=["runs"]) == path
    refused("outside", roots.resolve, path, within=["store"])
    refused("invalid", roots.resolve, "x", root="nowhere")
    refused("invalid", roots.resolve, "x", within=["nowhere"])


@pytest.mark.parametrize("requested", ["", "   ", "a\x00b", "x" * 5000, 42, None, b"x"])
def test_malformed_requests_are_refused(lab, requested):
    roots, _ = lab
    err = refused("invalid", roots.resolve, requested)
    assert "x" * 200 not in str(err)


def test_a_root_itself_is_not_a_file(lab):
    roots, _ = lab
    refused("not_regular", roots.resolve, ".")
    refused("not_regular", roots.resolve, "../runs")


def test_symlink_escapes_are_refused(lab):
    roots, base = lab
    store = base / "lab" / "store"
    (store / "link.txt").symlink_to(base / "victim.txt")
    (store / "dirlink").symlink_to(base)
    refused("outside", roots.read_text, "link.txt", max_bytes=1000)
    refused("outside", roots.read_text, "dirlink/victim.txt", max_bytes=1000)
    refused("outside", roots.write_text, "link.txt", "pwned")
    refused("outside", roots.write_text, "dirlink/new.txt", "pwned")
    assert (base / "victim.txt").read_text() == "secret victim content\n"
    assert not (base / "new.txt").exists()
    # a link inside the roots pointing inside the roots is followed
    (base / "lab" / "runs" / "r.csv").write_text("a,b\n")
    (store / "inside").symlink_to(base / "lab" / "runs" / "r.csv")
    assert roots.read_text("inside", max_bytes=100) == "a,b\n"


def test_a_root_may_be_a_link_and_the_filesystem_root_is_refused(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "alias").symlink_to(real)
    roots = DataRoots({"store": tmp_path / "alias"})
    assert roots.resolve("a.yaml") == real / "a.yaml"
    with pytest.raises(DataPathError, match="filesystem root"):
        DataRoots({"all": "/"})
    with pytest.raises(DataPathError, match="not an existing folder"):
        DataRoots({"store": tmp_path / "missing"})
    made = DataRoots({"store": tmp_path / "new" / "store"}, create=True)
    assert stat.S_IMODE(os.stat(made.roots["store"]).st_mode) & 0o777 in (DIR_MODE, 0o755)
    with pytest.raises(DataPathError, match="default root"):
        DataRoots({"store": real}, default="runs")


# ------------------------------------------------------------------ reading


def test_fifo_is_refused_at_once(lab):
    roots, base = lab
    fifo = base / "lab" / "store" / "pipe.yaml"
    os.mkfifo(fifo)
    outcome: list[BaseException | str] = []

    def read() -> None:
        try:
            roots.read_bytes("pipe.yaml", max_bytes=1000)
            outcome.append("read returned")
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            outcome.append(exc)

    worker = threading.Thread(target=read, daemon=True)
    worker.start()
    worker.join(10.0)  # guard only: a blocking open would hang here, not the suite
    if worker.is_alive():
        with open(fifo, "wb"):  # unblock the reader so the thread ends
            pass
        pytest.fail("reading a FIFO blocked")
    (exc,) = outcome
    assert isinstance(exc, DataPathError) and exc.kind == "not_regular"
    assert "FIFO" in str(exc)


def test_directories_and_devices_are_refused(lab):
    roots, base = lab
    (base / "lab" / "store" / "folder").mkdir()
    err = refused("not_regular", roots.read_bytes, "folder", max_bytes=10)
    assert "directory" in str(err)
    (base / "lab" / "store" / "null").symlink_to("/dev/null")
    refused("outside", roots.read_bytes, "null", max_bytes=10)


def test_file_contents_never_appear_in_errors(lab, tmp_path):
    roots, base = lab
    etc = DataRoots({"etc": "/etc"})
    with pytest.raises(DataPathError) as err:
        etc.read_bytes("/etc/passwd", max_bytes=3)
    assert "root:" not in str(err.value) and "limit of 3 bytes" in str(err.value)
    binary = base / "lab" / "store" / "cal.yaml"
    binary.write_bytes(b"length: 0.1\n\xff\xfe secret \x80" + b"A" * 3000)
    err = refused("encoding", roots.read_text, "cal.yaml", max_bytes=1 << 20)
    assert "secret" not in str(err) and "AAAA" not in str(err) and "offset 12" in str(err)
    assert refused("missing", roots.read_text, "nope.yaml", max_bytes=10)


def test_size_limit_is_named(lab):
    roots, base = lab
    (base / "lab" / "store" / "big.csv").write_bytes(b"x" * 1001)
    err = refused("too_large", roots.read_bytes, "big.csv", max_bytes=1000)
    assert "1001 bytes" in str(err) and "limit of 1000 bytes" in str(err)
    assert roots.read_bytes("big.csv", max_bytes=1001) == b"x" * 1001
    refused("invalid", roots.read_bytes, "big.csv", max_bytes=-1)


def test_long_binary_paths_are_cut_in_errors(lab):
    roots, _ = lab
    requested = "../" + "\x1b[31m\xff" * 500
    err = refused("outside", roots.resolve, requested)
    assert "\x1b" not in str(err)  # escaped by repr
    cut = DataPathError("y" * 1000)
    assert str(cut).endswith("…") and len(str(cut)) == MAX_MESSAGE_CHARS


# ------------------------------------------------------------------ writing


def test_write_is_atomic_with_lab_permissions(lab, monkeypatch):
    roots, base = lab
    old = os.umask(0o077)
    try:
        path = roots.write_text("cal.yaml", "length: 0.1\n")
    finally:
        os.umask(old)
    assert path == base / "lab" / "store" / "cal.yaml"
    assert path.read_text() == "length: 0.1\n"
    assert stat.S_IMODE(path.stat().st_mode) == FILE_MODE
    roots.write_text("cal.yaml", "length: 0.2\n")
    assert path.read_text() == "length: 0.2\n"
    refused("exists", roots.write_text, "cal.yaml", "x", overwrite=False)
    assert path.read_text() == "length: 0.2\n"

    # a write failing half-way leaves the old file whole and no temporary file
    real_write = os.write
    calls = {"n": 0}

    def failing_write(fd, data):
        calls["n"] += 1
        if calls["n"] > 1:
            raise OSError(28, "No space left on device")
        return real_write(fd, bytes(data[:5]))

    monkeypatch.setattr(os, "write", failing_write)
    err = refused("os", roots.write_bytes, "cal.yaml", b"length: 0.3\n" * 100)
    monkeypatch.undo()
    assert "No space left" in str(err)
    assert path.read_text() == "length: 0.2\n"
    assert files_under(base / "lab" / "store") == {"cal.yaml"}


def test_parent_folders_only_on_request_and_inside(lab):
    roots, base = lab
    refused("missing", roots.write_text, "new/deeper/cal.yaml", "x")
    assert files_under(base / "lab" / "store") == set()
    path = roots.write_text("new/deeper/cal.yaml", "x", parents=True)
    assert path.read_text() == "x"
    for folder in (path.parent, path.parent.parent):
        assert stat.S_IMODE(folder.stat().st_mode) == DIR_MODE
    refused("outside", roots.write_text, "../../elsewhere/cal.yaml", "x", parents=True)
    assert not (base / "elsewhere").exists()
    made = roots.make_dirs("s1/images", root="sessions")
    assert made.is_dir() and stat.S_IMODE(made.stat().st_mode) == DIR_MODE


def test_read_only_folder_and_file_are_refused_even_for_root(lab):
    roots, base = lab
    folder = base / "lab" / "store" / "frozen"
    folder.mkdir()
    (folder / "old.yaml").write_text("kept")
    folder.chmod(0o555)
    try:
        err = refused("read_only", roots.write_text, "frozen/new.yaml", "x")
        assert "read-only" in str(err) and "555" in str(err)
        assert files_under(folder) == {"old.yaml"}
    finally:
        folder.chmod(0o755)
    ro = base / "lab" / "store" / "ro.yaml"
    ro.write_text("kept")
    ro.chmod(0o444)
    refused("read_only", roots.write_text, "ro.yaml", "x")
    assert ro.read_text() == "kept"


def test_special_targets_are_not_replaced(lab):
    roots, base = lab
    os.mkfifo(base / "lab" / "store" / "pipe")
    (base / "lab" / "store" / "dir.yaml").mkdir()
    refused("not_regular", roots.write_text, "pipe", "x")
    refused("not_regular", roots.write_text, "dir.yaml", "x")
    refused("too_large", roots.write_bytes, "big", b"x" * 11, max_bytes=10)
    refused("invalid", roots.write_bytes, "s", "not bytes")
    assert not (base / "lab" / "store" / "big").exists()
