"""Run the ``cotrainctl`` command line in-process, as a test does: argv set, errors handled as
the installed entry point handles them, output captured."""

from __future__ import annotations

import sys
from typing import Any


def run_cli(monkeypatch: Any, capsys: Any, *args: str) -> tuple[int, str, str]:
    """``cotrainctl ARGS`` with pytest's ``monkeypatch`` and ``capsys``: (exit code, stdout,
    stderr)."""
    from cotrainctl.cli import app as app_module

    monkeypatch.setattr(sys, "argv", ["cotrainctl", *args])
    code = app_module.handle_errors(app_module.build_app())
    captured = capsys.readouterr()
    return code, captured.out, captured.err
