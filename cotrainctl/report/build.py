"""Assemble a sweep's report: Markdown, self-contained HTML, PNG figures and CSV tables."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rich.table import Table as RichTable

from cotrainctl.analysis.alpha import AlphaCell, alpha_cells, is_plain, is_primary
from cotrainctl.analysis.claims import check_claims
from cotrainctl.analysis.offline import offline_cells
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.scaling import METRICS, plateau_curves, power_law_summary
from cotrainctl.analysis.stats import two_proportion_z
from cotrainctl.analysis.table import Table
from cotrainctl.report import figures
from cotrainctl.report.render import render_html, render_markdown, rich_table, write_csv
from cotrainctl.report.section import FigureItem, Section
from cotrainctl.report.sections import build_sections
from cotrainctl.report.sections.claims import claims_headline_table
from cotrainctl.report.sections.common import (
    NO_SIGNAL_NOTE,
    TIE_NOTE,
    best_alpha_text,
    pooled_measure,
)
from cotrainctl.report.sections.offline import offline_headline_table
from cotrainctl.report.sections.power_laws import power_laws_section
from cotrainctl.report.sections.scaling import plateau_tables
from cotrainctl.report.videos import write_videos

FORMATS = ("md", "html", "csv")
FIGURE_DIR = "figures"
CSV_DIR = "csv"


@dataclass
class ReportFiles:
    """What :func:`build_report` (or :func:`compare`) wrote.

    Attributes:
        out_dir: The report's folder.
        markdown: ``report.md`` (None unless "md" was asked for).
        html: ``report.html``, self-contained (None unless "html" was asked for).
        csv: One CSV per table.
        figures: One PNG per figure (written with the Markdown report).
        videos: One MP4 (or GIF) per rollout video (written with the Markdown or HTML report).
        missing: Section id → what the sweep lacks for it (empty lists for complete sections).
    """

    out_dir: Path
    markdown: Path | None = None
    html: Path | None = None
    csv: list[Path] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    missing: dict[str, list[str]] = field(default_factory=dict)
    videos: list[Path] = field(default_factory=list)


def _check_formats(formats: Sequence[str] | str) -> tuple[str, ...]:
    """The formats asked for; a string is split at commas (``"md,html"``)."""
    if isinstance(formats, str):
        formats = [f for f in formats.split(",") if f.strip()]
    chosen = tuple(dict.fromkeys(f.strip().lower() for f in formats))
    unknown = [f for f in chosen if f not in FORMATS]
    if unknown or not chosen:
        raise ValueError(
            f"formats must be a non-empty subset of {', '.join(FORMATS)}, got {', '.join(formats) or 'none'}"
        )
    return chosen


def _unique_names(sections: Sequence[Section]) -> None:
    """Make figure and table names unique across sections (they become file names)."""
    for kind in ("figures", "tables"):
        seen: set[str] = set()
        for section in sections:
            for item in getattr(section, kind):
                base, name, index = item.name, item.name, 2
                while name in seen:
                    name, index = f"{base}_{index}", index + 1
                item.name = name
                seen.add(name)


def write_report(
    title: str, sections: list[Section], out_dir: Path, formats: Sequence[str] | str = FORMATS
) -> ReportFiles:
    """Render sections into ``out_dir`` in the given formats and close their figures."""
    chosen = _check_formats(formats)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _unique_names(sections)
    video_paths = _write_videos(sections, out_dir) if {"md", "html"} & set(chosen) else {}
    files = ReportFiles(out_dir=out_dir, missing={s.id: list(s.missing) for s in sections},
                        videos=[out_dir / path for path in video_paths.values()])
    items: list[FigureItem] = [item for s in sections for item in s.figures]
    png = {item.name: figures.png_bytes(item.figure) for item in items}
    if "md" in chosen:
        figure_dir = out_dir / FIGURE_DIR
        figure_dir.mkdir(exist_ok=True)
        paths = {}
        for item in items:
            path = figure_dir / f"{item.name}.png"
            path.write_bytes(png[item.name])
            files.figures.append(path)
            paths[item.name] = f"{FIGURE_DIR}/{item.name}.png"
        files.markdown = out_dir / "report.md"
        files.markdown.write_text(render_markdown(title, sections, paths, video_paths),
                                  encoding="utf-8")
    if "html" in chosen:
        files.html = out_dir / "report.html"
        files.html.write_text(render_html(title, sections, png, video_paths), encoding="utf-8")
    if "csv" in chosen:
        files.csv = [write_csv(t, out_dir / CSV_DIR) for s in sections for t in s.tables]
    for item in items:
        item.figure.clear()
    return files


def _write_videos(sections: Sequence[Section], out_dir: Path) -> dict[str, str]:
    """Write the sections' rollout videos beside the report, with a progress bar; a video whose
    recording cannot be read becomes a Missing note of its section."""
    from rich.console import Console
    from rich.progress import Progress

    items = [video for section in sections for video in section.videos]
    if not items:
        return {}
    with Progress(console=Console(stderr=True), transient=True) as progress:
        bar = progress.add_task("rollout videos", total=len(items))
        written = write_videos(items, out_dir, on_video=lambda _: progress.advance(bar))
    for section in sections:
        for video in section.videos:
            if video.name not in written:
                section.missing.append(f"video {video.name}: cannot read or encode "
                                       f"{video.source}")
    return written


def build_report(
    results: SweepResults,
    out_dir: Path,
    formats: Sequence[str] | str = FORMATS,
    n_bootstrap: int = 1000,
    environment: Mapping[str, str] | None = None,
) -> ReportFiles:
    """Compute every analysis of a sweep and write its report.

    Args:
        results: The sweep's results.
        out_dir: Folder to write into (created).
        formats: Any of "md" (Markdown + PNG figures), "html" (self-contained), "csv"; a
            comma-separated string ("md,html") works too.
        n_bootstrap: Bootstrap resamples of the power-law intervals.
        environment: The environment the Reproducibility section records; None collects this
            process's (package versions, torch threads, platform).

    Returns:
        The files written and, per section, what is missing.
    """
    sections = build_sections(results, n_bootstrap=n_bootstrap, environment=environment)
    return write_report(f"Report: {results.name}", sections, out_dir, formats)


def _headline_best(cells: Sequence[AlphaCell]) -> Table:
    rows = []
    for cell in cells:
        natural, target = cell.natural, cell.target_only
        rows.append(
            [
                cell.config,
                "real" if cell.real else "sim",
                cell.target_demos,
                cell.sim_demos,
                best_alpha_text(cell),
                pooled_measure(cell.best.pooled) if cell.rankable else None,
                pooled_measure(natural.pooled) if natural else None,
                pooled_measure(target) if target and target.n_trials else None,
                cell.improvement if cell.rankable else None,
            ]
        )
    return Table(
        name="headline_best_alpha",
        title="Best α per cell",
        columns=[
            "config",
            "eval",
            "|D_T|",
            "|D_S|",
            "best α",
            "best",
            "natural α",
            "target-only",
            "improvement ×",
        ],
        rows=rows,
        notes=[TIE_NOTE] + ([] if all(cell.rankable for cell in cells) else [NO_SIGNAL_NOTE]),
    )


def headline_tables(results: SweepResults) -> list[RichTable]:
    """The tables ``cotrainctl report`` prints: best α per cell, target action MSE per α,
    plateaus, power laws."""
    cells = alpha_cells(results.policies, where=is_primary)
    offline = offline_cells(results.policies, "action_mse", where=is_primary)
    tables: list[Table] = []
    if cells:
        tables.append(_headline_best(cells))
    if offline:
        tables.append(offline_headline_table(offline))
    if cells:
        plateau, _ = plateau_tables(plateau_curves(cells, results.policies))
        if plateau.rows:
            tables.append(plateau)
    tables.extend(
        t for t in power_laws_section(results, n_bootstrap=200).tables if t.name == "power_laws"
    )
    if results.policies:
        tables.append(claims_headline_table(check_claims(results, n_bootstrap=200)))
    if not tables:
        tables.append(
            Table(
                name="empty",
                title=f"{results.name}: no evaluated cotrained cells yet",
                columns=["missing"],
                rows=[[m] for m in results.missing] or [["no results"]],
            )
        )
    return [rich_table(t) for t in tables]


# -- compare ----------------------------------------------------------------------------------
def _cell_key(cell: AlphaCell) -> tuple:
    return (cell.config, cell.real, cell.target_demos, cell.sim_demos)


def _compare_best(
    name_a: str, cells_a: list[AlphaCell], name_b: str, cells_b: list[AlphaCell]
) -> tuple[Table, list[str]]:
    by_a = {_cell_key(c): c for c in cells_a}
    by_b = {_cell_key(c): c for c in cells_b}
    rows, missing = [], []
    for key in sorted(set(by_a) | set(by_b), key=lambda k: (k[0] != "vanilla", k)):
        config, real, target, sim = key
        a, b = by_a.get(key), by_b.get(key)
        if a is None or b is None:
            missing.append(
                f"{config}, |D_T|={target}, |D_S|={sim}: only in {name_a if a else name_b}"
            )
            continue
        z, p_value = two_proportion_z(
            b.best.pooled.n_success,
            b.best.pooled.n_trials,
            a.best.pooled.n_success,
            a.best.pooled.n_trials,
        )
        rows.append(
            [
                config,
                "real" if real else "sim",
                target,
                sim,
                best_alpha_text(a),
                pooled_measure(a.best.pooled),
                best_alpha_text(b),
                pooled_measure(b.best.pooled),
                b.best.success - a.best.success,
                p_value,
            ]
        )
    table = Table(
        name="compare_best_alpha",
        title=f"Best α: {name_a} vs {name_b}",
        columns=[
            "config",
            "eval",
            "|D_T|",
            "|D_S|",
            f"{name_a} best α",
            f"{name_a} success",
            f"{name_b} best α",
            f"{name_b} success",
            "Δ (B − A)",
            "p (z-test)",
        ],
        rows=rows,
        notes=[
            "Δ and p compare the best-α success rates with an unpooled two-proportion z-test; "
            "picking the best α of each sweep biases both upwards by the same mechanism.",
            "best α follows the tie rule of the report: " + TIE_NOTE,
        ],
    )
    return table, missing


def _compare_power_laws(
    results_a: SweepResults, results_b: SweepResults
) -> tuple[Table, list[str]]:
    rows, missing = [], []
    for metric in METRICS:
        for results in (results_a, results_b):
            summary = power_law_summary(results.policies, metric, n_bootstrap=500)
            if summary.joint is None:
                missing.append(f"{results.name} {metric}: {summary.problem}")
                continue
            fit = summary.joint
            rows.append([metric, results.name, fit.a, fit.b, fit.r2, fit.n_points])
    table = Table(
        name="compare_power_laws",
        title="Power-law exponents side by side",
        columns=["metric", "sweep", "a (|D_S|)", "b (|D_T|)", "R²", "points"],
        rows=rows,
    )
    return table, missing


def compare(
    results_a: SweepResults,
    results_b: SweepResults,
    out_dir: Path,
    formats: Sequence[str] | str = FORMATS,
) -> ReportFiles:
    """Write a side-by-side report of two sweeps (``cotrainctl report --compare A B``).

    Args:
        results_a: The first sweep (A).
        results_b: The second sweep (B).
        out_dir: Folder to write into.
        formats: As for :func:`build_report`.

    Returns:
        The files written.
    """
    name_a, name_b = results_a.name, results_b.name
    if name_a == name_b:
        name_a, name_b = f"A:{name_a}", f"B:{name_b}"
    cells_a = alpha_cells(results_a.policies, where=is_primary)
    cells_b = alpha_cells(results_b.policies, where=is_primary)
    best = Section(
        id="compare-best-alpha",
        title="Best α side by side",
        text=[f"Cells present in both **{name_a}** (A) and **{name_b}** (B)."],
    )
    table, missing = _compare_best(name_a, cells_a, name_b, cells_b)
    best.tables.append(table)
    best.missing.extend(missing)
    if not table.rows:
        best.missing.append("no (configuration, |D_T|, |D_S|) cell evaluated in both sweeps")
    series = {
        name: [
            c for c in plateau_curves([x for x in cells if x.config == "vanilla"], results.policies)
        ]
        for name, cells, results in ((name_a, cells_a, results_a), (name_b, cells_b, results_b))
    }
    if any(series.values()):
        best.figures.append(
            FigureItem(
                name="compare_best",
                caption="Best-α success vs |D_S|",
                figure=figures.compare_best_figure(series),
            )
        )
    laws = Section(id="compare-power-laws", title="Power laws side by side")
    table, missing = _compare_power_laws(results_a, results_b)
    laws.tables.append(table)
    laws.missing.extend(missing)
    overview = Section(
        id="compare-overview",
        title="Sweeps",
        text=[
            f"**{r.name}**: {len(r.policies)} evaluations, "
            f"{sum(1 for p in r.policies if is_plain(p))} of plain vanilla cotraining."
            for r in (results_a, results_b)
        ],
        missing=[f"{r.name}: {m}" for r in (results_a, results_b) for m in r.missing],
    )
    return write_report(f"Compare: {name_a} vs {name_b}", [overview, best, laws], out_dir, formats)
