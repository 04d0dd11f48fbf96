"""The version of the code this process runs, recorded in what it makes (datasets,
checkpoints, exported policies). No torch, no package import: a neutral module."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path

import cotrainctl


def _read_code_version() -> str:
    """Package version plus the git commit of the source tree when there is one (``.dirty``
    when tracked files of the package differ from it)."""
    try:
        version = metadata.version("cotrainctl")
    except metadata.PackageNotFoundError:
        version = getattr(cotrainctl, "__version__", "unknown")
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here,
                                capture_output=True, text=True, timeout=5,
                                check=True).stdout.strip()
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                  "--", str(here)], cwd=here, capture_output=True,
                                 text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return version
    if not commit:
        return version
    return f"{version}+g{commit}" + (".dirty" if changed else "")


#: Read once, when the process first imports this module: the code that runs is the code
#: imported then, whatever the source tree's HEAD is by the time a long training publishes.
_CODE_VERSION = _read_code_version()


def code_version() -> str:
    """The version of the code this process runs (see :func:`_read_code_version`)."""
    return _CODE_VERSION
