"""The command line starts without the heavy libraries: building the app (what every
``--help`` and every Tab of shell completion does) imports neither torch nor SciPy nor the
analyses, so they cost nothing until a command needs them."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("torch", "scipy", "pydrake", "matplotlib", "cotrainctl.analysis")


def test_building_the_app_imports_no_heavy_library() -> None:
    code = ("import sys; import cotrainctl.cli.app as a; a.build_app(); "
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]", done.stdout


def test_the_dashboard_package_still_offers_its_names() -> None:
    import cotrainctl.dashboard as dashboard

    assert dashboard.DashboardConfig.__name__ == "DashboardConfig"
    assert callable(dashboard.create_app)


def test_version_prints_and_exits_0(monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    from cotrainctl import __version__
    from tests.cli.test_cli_core import cli

    code, out, _ = cli(monkeypatch, capsys, "--version")
    assert code == 0 and out.startswith(f"cotrainctl {__version__} (Python ")
