"""The shipped test support: its kinds reach child processes anywhere, its helpers can fail,
and nothing in the product imports it."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

import cotrainctl
from cotrainctl.errors import UsageError
from cotrainctl.tasks.registry import PLUGINS_ENV
from cotrainctl.testing import kinds
from cotrainctl.testing.conformance.store import _raises

PACKAGE = Path(cotrainctl.__file__).resolve().parent


def test_plugins_env_adds_the_kinds_and_keeps_the_callers_plugins() -> None:
    env = kinds.plugins_env({PLUGINS_ENV: "my.kinds", "PYTHONPATH": "/opt/mine"})
    assert env[PLUGINS_ENV] == "my.kinds,cotrainctl.testing.kinds"
    assert env["PYTHONPATH"].split(os.pathsep) == [str(PACKAGE.parent), "/opt/mine"]
    again = kinds.plugins_env(env)  # naming them twice changes nothing
    assert again[PLUGINS_ENV] == env[PLUGINS_ENV] and again["PYTHONPATH"] == env["PYTHONPATH"]
    assert kinds.plugins_env({})[PLUGINS_ENV] == "cotrainctl.testing.kinds"


def test_a_child_process_elsewhere_runs_the_test_kinds(tmp_path: Path) -> None:
    """From an empty folder, with nothing but the environment from plugins_env."""
    code = ("from cotrainctl.tasks.registry import get_kind\n"
            "print(' '.join(get_kind(k).name for k in ('noop', 'steps', 'fsteps')))")
    env = kinds.plugins_env({"PATH": os.environ.get("PATH", "")})
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["noop", "steps", "fsteps"]
    # without the variable the kinds are unknown: the environment is what carries them
    bare = subprocess.run([sys.executable, "-c", code], cwd=tmp_path,
                          env={**env, PLUGINS_ENV: ""}, capture_output=True, text=True,
                          timeout=60)
    assert bare.returncode != 0 and "unknown task kind 'noop'" in bare.stderr


def test_raises_passes_only_on_the_expected_exception() -> None:
    with _raises(UsageError, match="--artifacts DIR") as caught:
        raise UsageError("give --artifacts DIR")
    assert isinstance(caught[0], UsageError)
    with pytest.raises(AssertionError, match="was not raised"), _raises(UsageError):
        pass
    with pytest.raises(AssertionError, match="does not match"), _raises(UsageError, match="x+y"):
        raise UsageError("something else")
    with pytest.raises(KeyError), _raises(UsageError):  # another exception goes through
        raise KeyError("k")


def _imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def test_nothing_in_the_product_imports_the_test_support() -> None:
    offenders = [
        str(path.relative_to(PACKAGE))
        for path in PACKAGE.rglob("*.py")
        if "testing" not in path.relative_to(PACKAGE).parts[:1]
        and any(m == "cotrainctl.testing" or m.startswith("cotrainctl.testing.")
                for m in _imported_modules(path))
    ]
    assert offenders == []


@pytest.mark.slow
def test_the_preview_report_command_runs_from_anywhere(tmp_path: Path) -> None:
    """``python -m cotrainctl.testing.sweeps OUT --images-to DIR``, as docs/reports.md says."""
    proc = subprocess.run(
        [sys.executable, "-m", "cotrainctl.testing.sweeps", "out", "--images-to", "images"],
        cwd=tmp_path, env=kinds.plugins_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    markdown = (tmp_path / "out" / "report.md").read_text()
    assert "Sweep **synthetic-preview**" in markdown and (tmp_path / "out" / "report.html").is_file()
    assert sorted(p.name for p in (tmp_path / "images").iterdir())[0].startswith("report_")
