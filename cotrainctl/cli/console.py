"""The consoles every command prints with (``cli.common.out`` and ``err``).

Kept apart from :mod:`cotrainctl.cli.common` so that the command line's start (``--help``,
shell completion) does without rich until a command prints: ``common`` makes these on first
use.
"""

from __future__ import annotations

from typing import Any

from rich.console import Console, Group
from rich.measure import Measurement
from rich.table import Table


class CliConsole(Console):
    """A console that stays readable off a terminal (``| tee log``, ``| less``, a file).

    On a terminal, tables fit the window as usual. Elsewhere a table is printed at its natural
    width (the width its cells need), so no cell is cut to ``…`` or wrapped at 80 columns;
    other output keeps the console's width (``$COLUMNS`` if set, else 80), and lines are never
    wrapped (``soft_wrap``). A closed pipe (``| head``) raises :class:`BrokenPipeError` for
    :func:`cotrainctl.cli.app.main` to end quietly.
    """

    #: no table is printed wider than this, whatever its cells hold
    MAX_TABLE_WIDTH = 100_000

    def _natural_width(self, objects: Any) -> int:
        """The widest natural width of the tables among ``objects`` (and in their groups)."""
        options = self.options.update_width(self.MAX_TABLE_WIDTH)
        widths = [0]
        for item in objects:
            if isinstance(item, Table):
                widths.append(Measurement.get(self, options, item).maximum)
            elif isinstance(item, Group):
                widths.append(self._natural_width(item.renderables))
        return max(widths)

    def print(self, *objects: Any, **kwargs: Any) -> None:
        wide = 0 if self.is_terminal or kwargs.get("width") else self._natural_width(objects)
        if wide <= self.width:
            super().print(*objects, **kwargs)
            return
        with self._lock:  # the width of this one print only
            saved = self._width
            self._width = wide
            try:
                super().print(*objects, **kwargs)
            finally:
                self._width = saved

    def on_broken_pipe(self) -> None:
        self.quiet = True
        raise BrokenPipeError(32, "Broken pipe")


#: data goes to stdout, diagnostics to stderr
out = CliConsole(soft_wrap=True)
err = CliConsole(stderr=True, soft_wrap=True)
