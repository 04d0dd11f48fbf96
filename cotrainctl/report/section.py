"""What every report section is made of: a :class:`Section` with tables, figures and videos."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from matplotlib.figure import Figure

from cotrainctl.analysis.table import Table


@dataclass
class FigureItem:
    """One figure of a section: a file-safe name, a caption and the matplotlib figure."""

    name: str
    caption: str
    figure: Figure


@dataclass
class VideoItem:
    """One rollout video of a section, made into a file next to the report when it is written.

    Attributes:
        name: File-safe name (the video's file name without suffix).
        caption: What the video shows.
        source: The recorded trial's video (the GIF an evaluation wrote).
        lines: Per frame, the text lines drawn under it, each with whether it holds (green) or
            not (red), None for neutral text; a single entry is drawn on every frame.
        heading: Short text drawn on every frame (e.g. "best: success").
    """

    name: str
    caption: str
    source: Path
    lines: list[list[tuple[str, bool | None]]] = field(default_factory=list)
    heading: str = ""


@dataclass
class Section:
    """One part of the report.

    Attributes:
        id: Anchor and file-name prefix.
        title: Heading.
        text: Paragraphs explaining what the section computes.
        tables: Tables shown (and written as CSV).
        figures: Figures shown (and written as PNG).
        missing: What the sweep lacks for this section; empty when complete.
        code: Preformatted text shown verbatim (the recipe), None for most sections.
        videos: Rollout videos shown (HTML) or linked (Markdown), written beside the report.
        always_shown: Render in full even with nothing but Missing notes (the overview);
            other such sections become one line under "Not in this sweep".
    """

    id: str
    title: str
    text: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[FigureItem] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    code: str | None = None
    always_shown: bool = False
    videos: list[VideoItem] = field(default_factory=list)

    def lacking(self, reason: str) -> Section:
        """The section with ``reason`` added to what the sweep lacks for it (a builder's early
        return when there is nothing to show)."""
        self.missing.append(reason)
        return self

    @property
    def has_content(self) -> bool:
        """True when the section shows a table, a figure or verbatim text."""
        return bool(self.figures or self.code or self.videos
                    or any(t.display for t in self.tables))

    @property
    def absent(self) -> bool:
        """True when the sweep has nothing for this section: only Missing notes to show."""
        return bool(self.missing) and not self.has_content and not self.always_shown
