"""A read-only store: read commands work, write commands say the store is read-only (exit 2),
and nothing in it changes. The store is mounted read-only in a private mount namespace
(``unshare -m``), so the check holds for root too (chmod does not stop root)."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.store.test_lifecycle import built  # noqa: F401 (fixture)

CLI = Path(sys.executable).with_name("cotrainctl")

READS = [["status"], ["verify"], ["store", "info"], ["store", "du"],
         ["results", "tiny", "-o", "{out}/r.csv"],
         ["report", "tiny", "--format", "md", "-o", "{out}/report"]]
WRITES = [["store", "gc", "--yes"], ["sweep", "delete", "tiny", "--yes"],
          ["retry", "--failed"], ["tag", "tiny", "--add", "x"],
          ["report", "tiny", "--format", "md"]]


def _can_mount_read_only(tmp: Path) -> bool:
    if shutil.which("unshare") is None:
        return False
    (tmp / "a").mkdir()
    (tmp / "b").mkdir()
    probe = subprocess.run(["unshare", "-m", "sh", "-c",
                            f"mount --bind {tmp / 'a'} {tmp / 'b'} && "
                            f"mount -o remount,ro,bind {tmp / 'b'}"], capture_output=True)
    return probe.returncode == 0


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def run_read_only(store: Path, mount: Path, commands: list[list[str]], out: Path
                  ) -> list[tuple[int, str]]:
    """Each command against ``store`` mounted read-only at ``mount``: (exit code, output)."""
    script = [f"mount --bind {store} {mount}", f"mount -o remount,ro,bind {mount}", "set +e"]
    for command in commands:
        args = " ".join(a.format(out=out) for a in command)
        script.append(f"{CLI} {args} --store {mount} > {out}/log 2>&1; echo \"$? $(base64 -w0 "
                      f"{out}/log)\"")
    done = subprocess.run(["unshare", "-m", "sh", "-ec", "\n".join(script)], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    import base64

    results = []
    for line in done.stdout.splitlines():
        code, _, encoded = line.partition(" ")
        results.append((int(code), base64.b64decode(encoded).decode()))
    return results


def test_reads_work_and_writes_are_refused_on_a_read_only_store(built: Path,  # noqa: F811
                                                                tmp_path: Path) -> None:
    if not _can_mount_read_only(tmp_path):
        pytest.skip("needs unshare -m and bind mounts (root in a sandbox that allows them)")
    store = tmp_path / "store"
    shutil.copytree(built, store)
    before = digest(store)
    mount, out = tmp_path / "mounted", tmp_path / "out"
    mount.mkdir()
    out.mkdir()
    for command, (code, text) in zip(READS, run_read_only(store, mount, READS, out), strict=True):
        assert code == 0 and "Traceback" not in text, (command, code, text)
    assert (out / "r.csv").is_file() and (out / "report" / "report.md").is_file()
    for command, (code, text) in zip(WRITES, run_read_only(store, mount, WRITES, out), strict=True):
        assert code == 2 and "is read-only" in text and "Traceback" not in text, \
            (command, code, text)
    assert digest(store) == before
