"""Renderers: sections to Markdown, self-contained HTML, CSV files and rich tables."""

from __future__ import annotations

import base64
import csv
import html
import re
from collections.abc import Sequence
from pathlib import Path

from rich.table import Table as RichTable

from cotrainctl.analysis.table import Table, format_cell
from cotrainctl.report.section import Section

HTML_STYLE = """
body { font-family: -apple-system, 'DejaVu Sans', Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1200px; color: #222; padding: 0 1em; }
h1 { border-bottom: 2px solid #444; } h2 { border-bottom: 1px solid #bbb; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; white-space: nowrap; }
th { background: #f0f0f0; } td:first-child, th:first-child { text-align: left; }
.missing { background: #fff6e0; border-left: 4px solid #e6a817; padding: 0.4em 1em; }
.note { color: #555; font-size: 0.85em; }
figure { margin: 1em 0; } figcaption { color: #555; font-size: 0.85em; }
img { max-width: 100%; border: 1px solid #eee; }
nav li { display: inline; margin-right: 1em; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; }
.absent { color: #555; }
.videos { display: flex; flex-wrap: wrap; gap: 1em; }
.videos figure { max-width: 560px; } video { max-width: 100%; border: 1px solid #eee; }
"""

#: Anchor and title of the closing section that lists the sections without data.
ABSENT_ID = "not-in-sweep"
ABSENT_TITLE = "Not in this sweep"
ABSENT_TEXT = "Sections this sweep has no data for, each with what it would need."
ABSENT_MARK = "not in this sweep"


def split_absent(sections: Sequence[Section]) -> tuple[list[Section], list[Section]]:
    """The sections rendered in full and those listed under "Not in this sweep"."""
    return [s for s in sections if not s.absent], [s for s in sections if s.absent]


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def markdown_table(table: Table) -> str:
    """A GitHub pipe table with its title and notes."""
    lines = [f"**{table.title}**", ""]
    if not table.rows:
        return "\n".join([*lines, "_(no rows)_", ""])
    lines.append("| " + " | ".join(_md_escape(c) for c in table.columns) + " |")
    lines.append("|" + "|".join("---" for _ in table.columns) + "|")
    for row in table.rows:
        lines.append("| " + " | ".join(_md_escape(format_cell(v)) for v in row) + " |")
    lines.append("")
    lines.extend(f"_{_md_escape(note)}_" for note in table.notes)
    lines.append("")
    return "\n".join(lines)


def _is_gif(path: str) -> bool:
    return path.lower().endswith(".gif")


def render_markdown(title: str, sections: Sequence[Section], figure_paths: dict[str, str],
                    video_paths: dict[str, str] | None = None) -> str:
    """The Markdown report; figures and videos are referenced by the relative paths given
    (GIF videos shown as images, MP4 linked; a video without a path is left out).

    The contents list every section in order; a section with nothing but Missing notes is one
    line under a closing "Not in this sweep" section (its anchor still works).
    """
    shown, absent = split_absent(sections)
    parts = [f"# {title}", ""]
    parts.extend(
        f"- [{s.title}](#{s.id})" + (f" — _{ABSENT_MARK}_" if s.absent else "") for s in sections
    )
    if absent:
        parts.append(f"- [{ABSENT_TITLE}](#{ABSENT_ID})")
    parts.append("")
    for section in shown:
        parts.extend([f'<a id="{section.id}"></a>', "", f"## {section.title}", ""])
        for paragraph in section.text:
            parts.extend([paragraph, ""])
        if section.missing:
            parts.append("> **Missing:**")
            parts.extend(f"> - {_md_escape(m)}" for m in section.missing)
            parts.append("")
        parts.extend(markdown_table(t) for t in section.tables if t.display)
        if section.code:
            parts.extend(["```yaml", section.code.rstrip(), "```", ""])
        for item in section.figures:
            parts.extend([f"![{item.caption}]({figure_paths[item.name]})", ""])
        for video in section.videos:
            path = (video_paths or {}).get(video.name)
            if path is not None:
                shown_as = f"![{video.caption}]({path})" if _is_gif(path) else ""
                parts.extend([f"- [{_md_escape(video.caption)}]({path})", ""]
                             + ([shown_as, ""] if shown_as else []))
    if absent:
        parts.extend([f'<a id="{ABSENT_ID}"></a>', "", f"## {ABSENT_TITLE}", "", ABSENT_TEXT, ""])
        parts.extend(
            f'- <a id="{s.id}"></a>**{s.title}**: ' + "; ".join(_md_escape(m) for m in s.missing)
            for s in absent
        )
        parts.append("")
    return "\n".join(parts)


def html_table(table: Table) -> str:
    """An HTML table with its title and notes."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in table.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(format_cell(v))}</td>" for v in row) + "</tr>"
        for row in table.rows
    )
    rows = (
        f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
        if table.rows
        else "<p><em>(no rows)</em></p>"
    )
    notes = "".join(f'<p class="note">{html.escape(n)}</p>' for n in table.notes)
    return f"<h3>{html.escape(table.title)}</h3>{rows}{notes}"


_BACKSLASHED = re.compile(r"\\([\\`*_{}\[\]<>()#+\-!|~])")


def _inline_markdown(text: str) -> str:
    """Escape text and turn **bold** and `code` spans into HTML; a backslash-escaped character
    (``\\*``) is shown as itself."""
    kept: list[str] = []

    def hide(match: re.Match[str]) -> str:
        kept.append(match.group(1))
        return f"\x00{len(kept) - 1}\x00"

    escaped = html.escape(_BACKSLASHED.sub(hide, text))
    escaped = _spans(escaped)
    return re.sub("\x00(\\d+)\x00", lambda m: html.escape(kept[int(m.group(1))]), escaped)


def _spans(escaped: str) -> str:
    for marker, tag in (("**", "strong"), ("`", "code")):
        pieces = escaped.split(marker)
        escaped = (
            "".join(
                piece if i % 2 == 0 or i == len(pieces) - 1 else f"<{tag}>{piece}</{tag}>"
                for i, piece in enumerate(pieces)
            )
            if len(pieces) >= 3
            else escaped
        )
    return escaped


def html_videos(section: Section, video_paths: dict[str, str]) -> str:
    """The section's videos side by side: ``<video>`` for MP4, ``<img>`` for GIF, referencing
    the files written next to the page."""
    items = []
    for video in section.videos:
        path = video_paths.get(video.name)
        if path is None:
            continue
        src, caption = html.escape(path, quote=True), html.escape(video.caption)
        media = (f'<img alt="{caption}" src="{src}">' if _is_gif(path) else
                 f'<video src="{src}" controls loop muted playsinline preload="metadata">'
                 f'<a href="{src}">{caption}</a></video>')
        items.append(f'<figure>{media}<figcaption><a href="{src}">{caption}</a>'
                     "</figcaption></figure>")
    return f'<div class="videos">{"".join(items)}</div>' if items else ""


def render_html(title: str, sections: Sequence[Section], figure_png: dict[str, bytes],
                video_paths: dict[str, str] | None = None) -> str:
    """A self-contained HTML page: CSS inline and every figure embedded as base64 PNG; rollout
    videos reference their files beside the page (``video_paths``: name → relative path).

    Sections with nothing but Missing notes are listed under "Not in this sweep", as in
    :func:`render_markdown`.
    """
    shown, absent = split_absent(sections)
    nav = "".join(
        f'<li><a href="#{s.id}">{html.escape(s.title)}</a>'
        + (f' <span class="absent">({ABSENT_MARK})</span>' if s.absent else "")
        + "</li>"
        for s in sections
    )
    if absent:
        nav += f'<li><a href="#{ABSENT_ID}">{html.escape(ABSENT_TITLE)}</a></li>'
    body = []
    for section in shown:
        body.append(f'<section id="{section.id}"><h2>{html.escape(section.title)}</h2>')
        body.extend(f"<p>{_inline_markdown(t)}</p>" for t in section.text)
        if section.missing:
            items = "".join(f"<li>{_inline_markdown(m)}</li>" for m in section.missing)
            body.append(f'<div class="missing"><strong>Missing:</strong><ul>{items}</ul></div>')
        body.extend(html_table(t) for t in section.tables if t.display)
        if section.code:
            body.append(f"<pre>{html.escape(section.code)}</pre>")
        for item in section.figures:
            data = base64.b64encode(figure_png[item.name]).decode("ascii")
            body.append(
                f'<figure><img alt="{html.escape(item.caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(item.caption)}</figcaption></figure>"
            )
        if section.videos:
            body.append(html_videos(section, video_paths or {}))
        body.append("</section>")
    if absent:
        items = "".join(
            f'<li id="{s.id}"><strong>{html.escape(s.title)}</strong>: '
            + "; ".join(_inline_markdown(m) for m in s.missing)
            + "</li>"
            for s in absent
        )
        body.append(
            f'<section id="{ABSENT_ID}"><h2>{html.escape(ABSENT_TITLE)}</h2>'
            f'<p class="absent">{html.escape(ABSENT_TEXT)}</p><ul class="absent">{items}</ul>'
            "</section>"
        )
    return (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{HTML_STYLE}</style></head>"
        f"<body><h1>{html.escape(title)}</h1><nav><ul>{nav}</ul></nav>{''.join(body)}</body></html>"
    )


def write_csv(table: Table, directory: Path) -> Path:
    """Write ``<name>.csv`` into ``directory`` and return its path."""
    directory.mkdir(parents=True, exist_ok=True)
    header, rows = table.csv_table()
    path = directory / f"{table.name}.csv"
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def rich_table(table: Table) -> RichTable:
    """The table for the terminal."""
    out = RichTable(title=table.title, caption=" ".join(table.notes) or None)
    for index, column in enumerate(table.columns):
        out.add_column(column, justify="left" if index == 0 else "right")
    for row in table.rows:
        out.add_row(*(format_cell(v) for v in row))
    return out
