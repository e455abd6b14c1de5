"""The repository stands alone: no tracked file names a path of one machine.

An absolute path under /work, /home, /root or /tmp, or a reference to a
`shared/` folder beside the repository, points at something that does not ship
with the project (the wire protocols, say, live in docs/protocols.md). Temporary
files go through `tempfile` (which honours TMPDIR), never a literal /tmp.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: An absolute path under a machine's own directories (not part of a longer path or a URL).
MACHINE_PATH = re.compile(r"(?<![\w.~$/-])/(?:work|home|root|tmp)\b")
#: A folder shared beside the repository (`shared/…`, `../shared`).
SHARED_FOLDER = re.compile(r"(?<![\w-])shared/|\.\./shared\b")

#: (file, exact text) pairs that are legitimately absolute: paths inside the Docker image.
ALLOWED: dict[str, set[str]] = {
    # the image runs as root: its report directory is root's XDG data home
    "docker/compose.yaml": {"/root"},
}


def _tracked_files() -> list[Path]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    out = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True
    ).stdout
    return [ROOT / name for name in out.decode().split("\0") if name]


def _offences(path: Path) -> list[str]:
    rel = path.relative_to(ROOT).as_posix()
    if path == Path(__file__).resolve() or not path.is_file():
        return []
    text = path.read_bytes()[:2_000_000].decode("utf-8", errors="ignore")
    allowed = ALLOWED.get(rel, set())
    found = []
    for number, line in enumerate(text.splitlines(), start=1):
        for pattern in (MACHINE_PATH, SHARED_FOLDER):
            for match in pattern.finditer(line):
                if match.group(0) not in allowed:
                    found.append(f"{rel}:{number}: {match.group(0)!r} in {line.strip()[:100]!r}")
    return found


def test_the_patterns_catch_what_they_must():
    assert MACHINE_PATH.search("see /work/shared/protocols.md")
    assert MACHINE_PATH.search('dir="/tmp"')
    assert MACHINE_PATH.search("cd /home/user/xyt")
    assert SHARED_FOLDER.search("see ../shared/architecture.md")
    assert SHARED_FOLDER.search("the shared/protocols.md file")
    assert not MACHINE_PATH.search("docs/protocols.md, https://example.org/home/x, ~/tmp")
    assert not SHARED_FOLDER.search("rmw_fastrtps_shared_cpp/include, share/ament_index")


@pytest.mark.ros
def test_no_tracked_file_names_a_machine_path():
    offences = [o for path in _tracked_files() for o in _offences(path)]
    assert not offences, "machine-specific paths (use a repository-relative path):\n" + "\n".join(
        offences
    )
