"""Every command's ``--help`` wraps its description to the terminal, not to the source's width.

Rendered at 200 columns, a paragraph of a command's docstring must fill its lines: a line of a
paragraph that ends far short of the width (before the paragraph's last line) is a line break
left over from the docstring, the kind that cut sentences in two at any other width.
"""

from __future__ import annotations

import re

import pytest
import typer
from typer.testing import CliRunner

from cotrainctl.cli.app import build_app
from cotrainctl.cli.common import reflow_help

WIDTH = 200
#: docstring lines are at most 100 characters: a paragraph line this short before the
#: paragraph's end was broken by the source, not by the terminal
FILLED = 120

APP = build_app()
ROOT = typer.main.get_command(APP)


def _walk(command, path):  # type: ignore[no-untyped-def]
    yield path, command
    for name, sub in sorted(getattr(command, "commands", {}).items()):
        yield from _walk(sub, [*path, name])


COMMANDS = [(path, command) for path, command in _walk(ROOT, []) if path]


def _render(path: list[str]) -> list[str]:
    result = CliRunner().invoke(APP, [*path, "--help"], env={"COLUMNS": str(WIDTH)})
    assert result.exit_code == 0, result.output
    return [line.strip().strip("│").strip() for line in result.output.splitlines()]


def _words(text: str) -> list[str]:
    return re.sub(r"\[/?[a-z ]+\]|`", "", text).split()


def _paragraph_lines(lines: list[str], paragraph: str) -> list[str] | None:
    """The rendered lines that hold ``paragraph`` (None when it is not there as prose)."""
    words = _words(paragraph)
    for start, line in enumerate(lines):
        if _words(line)[:4] != words[:4]:
            continue
        taken: list[str] = []
        for candidate in lines[start:]:
            taken.append(candidate)
            joined = [w for piece in taken for w in _words(piece)]
            if joined == words:
                return taken
            if joined != words[:len(joined)]:
                break
    return None


@pytest.mark.parametrize("path, command", COMMANDS, ids=[" ".join(p) for p, _ in COMMANDS])
def test_help_paragraphs_wrap_to_the_terminal(path: list[str], command) -> None:  # type: ignore[no-untyped-def]
    lines = _render(path)
    paragraphs = [p for p in reflow_help(command.help or "").split("\n\n")
                  if p.strip() and "\n" not in p]
    assert paragraphs, f"{' '.join(path)} has no help text"
    for paragraph in paragraphs:
        found = _paragraph_lines(lines, paragraph)
        assert found is not None, f"{' '.join(path)}: paragraph not shown as written: " \
                                  f"{paragraph!r}\n" + "\n".join(lines)
        short = [line for line in found[:-1] if len(line) < FILLED]
        assert not short, f"{' '.join(path)}: a line breaks mid-paragraph: {short}"


@pytest.mark.parametrize("path", [[]] + [p for p, c in COMMANDS if getattr(c, "commands", None)],
                         ids=lambda p: " ".join(p) or "cotrainctl")
def test_command_lists_show_each_summary_on_one_line(path: list[str]) -> None:
    lines = _render(path) if path else _render_root()
    group = ROOT
    for name in path:
        group = group.commands[name]  # type: ignore[attr-defined]
    for name, command in group.commands.items():  # type: ignore[attr-defined]
        if command.hidden:
            continue
        summary = reflow_help(command.help or "").split("\n\n")[0]
        if len(summary) > WIDTH - 40:  # wraps in the table's column by necessity
            continue
        row = [line for line in lines if _words(line)[:1] == [name]]
        assert row and _words(row[0])[1:] == _words(summary), (name, row, summary)


def _render_root() -> list[str]:
    result = CliRunner().invoke(APP, ["--help"], env={"COLUMNS": str(WIDTH)})
    assert result.exit_code == 0, result.output
    return [line.strip().strip("│").strip() for line in result.output.splitlines()]


def test_reflow_keeps_paragraphs_lists_and_verbatim_blocks() -> None:
    text = """First line
    continues here.

    A paragraph broken
    over two lines.

    \b
    kept   as
    is

    Items:
    - one
    - two
    """
    assert reflow_help(text).split("\n\n") == [
        "First line continues here.", "A paragraph broken over two lines.",
        "\b\nkept   as\nis", "Items:\n- one\n- two"]


def test_shell_completion_is_offered(monkeypatch: pytest.MonkeyPatch) -> None:
    result = CliRunner().invoke(APP, ["--help"], env={"COLUMNS": str(WIDTH)})
    assert "--install-completion" in result.output and "--show-completion" in result.output
    # the shell named on the command line rather than detected from the parent processes:
    # a run under nohup or a service has no shell above it (Typer's own switch for its tests)
    monkeypatch.setenv("_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION", "1")
    shown = CliRunner().invoke(build_app(), ["--show-completion", "bash"])
    assert shown.exit_code == 0
    assert "complete -o default -F _cotrainctl_completion cotrainctl" in shown.output
