"""The command line starts fast: ``--help`` and shell completion import no command module and
no heavy library, and the one-line help table of ``cli/app.py`` tells the truth.

Nothing here times a start against a fixed number of seconds, so no test fails because the
machine is busy: what the tests assert is which modules a fresh process imports (the same on an
idle and on a loaded machine) and how many. The import times themselves are measured
(``python -X importtime``) and printed, for reading with ``pytest -s``, never asserted.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from cotrainctl.cli import app as app_module
from cotrainctl.cli.common import reflow_help

#: never imported to import the app or to print the root help
HEAVY = ("numpy", "scipy", "torch", "sqlalchemy", "pydantic", "matplotlib", "pandas", "yaml",
         "pydrake", "cotrainctl.analysis")
#: the packages the root help may import: the standard library, typer and what its help needs
HELP_PACKAGES = {"cotrainctl", "typer", "click", "rich", "shellingham", "annotated_doc",
                 "markdown_it", "mdurl", "pygments", "colorama", "typing_extensions"}
#: the cotrainctl modules that importing the app (and printing the root help) imports
APP_MODULES = {"cotrainctl", "cotrainctl.cli", "cotrainctl.cli.app", "cotrainctl.cli.common",
               "cotrainctl.cli.complete", "cotrainctl.errors"}
#: the root help imports about 320 modules (with typer 0.29 and rich 15; building the whole app,
#: as before the commands were made on demand, imported about 730): this bound leaves room
#: for other versions of typer and rich, not for a command module's libraries
MAX_HELP_MODULES = 450

#: run in a fresh interpreter: the command line of argv, then what it imported, as JSON
PROBE = """
import contextlib, io, json, sys
sys.argv = ["cotrainctl", *sys.argv[1:]]
from cotrainctl.cli.app import main
shown = io.StringIO()
with contextlib.redirect_stdout(shown):
    try:
        main()
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "out": shown.getvalue(), "modules": sorted(sys.modules)}))
"""


def _probe(*args: str, env: dict[str, str] | None = None) -> dict:  # type: ignore[type-arg]
    done = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "COLUMNS": "100", **(env or {})})
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _heavy(modules: list[str]) -> list[str]:
    return [m for m in modules if m.split(".")[0] in HEAVY or m.startswith(HEAVY)]


def _stdlib(name: str) -> bool:
    return name in sys.stdlib_module_names or name.startswith(("_", "__editable__"))


def test_importing_the_app_imports_no_heavy_library_nor_any_command() -> None:
    code = "import sys, json; import cotrainctl.cli.app; print(json.dumps(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    modules = json.loads(done.stdout)
    assert _heavy(modules) == []
    assert {m for m in modules if m.startswith("cotrainctl")} == APP_MODULES
    assert "rich" not in modules  # rich is imported when something is printed


def test_root_help_imports_no_heavy_library_and_a_bounded_number_of_modules() -> None:
    shown = _probe("--help")
    assert shown["code"] == 0 and "Commands" in shown["out"]
    modules = shown["modules"]
    assert _heavy(modules) == [], _heavy(modules)
    assert {m for m in modules if m.startswith("cotrainctl")} == APP_MODULES
    outside = sorted({m.split(".")[0] for m in modules} - HELP_PACKAGES
                     - {m.split(".")[0] for m in modules if _stdlib(m.split(".")[0])})
    assert outside == [], f"the root help imports {outside}"
    print(f"\nroot --help imports {len(modules)} modules (bound {MAX_HELP_MODULES})")
    assert len(modules) <= MAX_HELP_MODULES


def test_completing_a_command_name_imports_no_command_module() -> None:
    """One Tab after ``cotrainctl st``: the names come from the table in app.py. (typer 0.29
    itself imports pydantic to read the root's options, so pydantic is not checked here.)"""
    env = {"_COTRAINCTL_COMPLETE": "complete_bash", "COMP_WORDS": "cotrainctl st",
           "COMP_CWORD": "1"}
    shown = _probe(env=env)
    assert shown["code"] == 0
    assert shown["out"].split() == ["status", "store"]
    modules = shown["modules"]
    assert {m for m in modules if m.startswith("cotrainctl")} == APP_MODULES
    assert [m for m in _heavy(modules) if not m.startswith("pydantic")] == []
    assert "rich" not in modules


def test_a_command_help_imports_only_its_module() -> None:
    shown = _probe("report", "--help")
    assert shown["code"] == 0 and "Best-α tables" in shown["out"]
    commands = {m for m in shown["modules"] if m.startswith("cotrainctl.cli.")}
    # report is in results_cmd, which takes --store from run
    assert commands - APP_MODULES == {
        "cotrainctl.cli.results_cmd", "cotrainctl.cli.run", "cotrainctl.cli.console"}
    assert [m for m in _heavy(shown["modules"]) if not m.startswith("pydantic")] == []


def test_import_time_of_the_app_is_reported() -> None:
    """``python -X importtime -c 'import cotrainctl.cli.app'``: the self time of cotrainctl's
    own modules and typer's cumulative time, printed. Only the module counts are asserted: a
    time depends on the machine's load, the list of modules imported does not."""
    done = subprocess.run([sys.executable, "-X", "importtime", "-c", "import cotrainctl.cli.app"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    own_us, typer_us, names = 0, 0, []
    for line in done.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, cumulative_us, name = (part.strip() for part in
                                        line.removeprefix("import time:").split("|"))
        names.append(name)
        if name.startswith("cotrainctl"):
            own_us += int(self_us)
        if name == "typer":
            typer_us = int(cumulative_us)
    print(f"\nimport cotrainctl.cli.app: {len(names)} modules; cotrainctl's own modules "
          f"{own_us / 1000:.1f} ms self time; typer {typer_us / 1000:.1f} ms cumulative; "
          f"load average {os.getloadavg()[0]:.2f}")
    assert set(n for n in names if n.startswith("cotrainctl")) == APP_MODULES
    assert typer_us > 0
    assert len(names) <= MAX_HELP_MODULES


# -- the table of one-line help texts ---------------------------------------------------------
def test_the_table_names_every_command_of_every_module() -> None:
    """Each module's commands are in the table, under that module, and nothing else is;
    commands come before groups, as typer lists them."""
    listed: dict[str, str] = {}
    for module in app_module.COMMAND_MODULES:
        for name in app_module.load_commands(module):
            listed[name] = module
    assert listed == {name: module for name, (module, _) in app_module.COMMANDS.items()}
    root = typer.main.get_command(app_module.build_app())
    kinds = [hasattr(root.commands[name], "commands")  # type: ignore[attr-defined]
             for name in app_module.COMMANDS]
    assert kinds == sorted(kinds), "a group is listed before a command"


@pytest.mark.parametrize("name", list(app_module.COMMANDS))
def test_the_table_line_is_the_first_paragraph_of_the_command_help(name: str) -> None:
    module, line = app_module.COMMANDS[name]
    command = app_module.load_commands(module)[name]
    assert line == reflow_help(command.help or "").split("\n\n")[0]


def test_status_states_match_the_store() -> None:
    from cotrainctl.cli.status import STATE_STYLE, TASK_STATES
    from cotrainctl.store.models import TaskState

    assert TASK_STATES == TaskState.ALL
    assert set(STATE_STYLE) == set(TaskState.ALL)


# -- every command still there ----------------------------------------------------------------
def _paths() -> list[list[str]]:
    root = typer.main.get_command(app_module.build_app())
    paths = []
    for name, command in root.commands.items():  # type: ignore[attr-defined]
        paths.append([name])
        paths += [[name, sub] for sub in getattr(command, "commands", {})]
    return paths


def test_every_command_is_listed_in_the_root_help() -> None:
    result = CliRunner().invoke(app_module.build_app(), ["--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    listed = [line.strip("│ ").split(" ")[0] for line in result.output.splitlines()]
    for name in app_module.COMMANDS:
        assert name in listed, name


@pytest.mark.parametrize("path", _paths(), ids=" ".join)
def test_every_command_prints_its_help(path: list[str]) -> None:
    result = CliRunner().invoke(app_module.build_app(), [*path, "--help"],
                                env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert f"Usage: cotrainctl {' '.join(path)}" in " ".join(result.output.split())


def test_an_unknown_command_still_suggests_a_known_one() -> None:
    result = CliRunner().invoke(app_module.build_app(), ["statu"])
    assert result.exit_code == 2
    assert "No such command" in result.output and "'status'" in result.output
