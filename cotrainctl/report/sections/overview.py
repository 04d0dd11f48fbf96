"""The Overview section: what the sweep holds and what it still lacks."""

from __future__ import annotations

from cotrainctl.analysis.results import SweepResults
from cotrainctl.report.section import Section

_MARKDOWN_SPECIAL = "\\`*_{}[]<>()#+-!|~"


def _plain_markdown(text: str) -> str:
    """User text that Markdown shows as written (no emphasis, links or HTML from it)."""
    return "".join(f"\\{c}" if c in _MARKDOWN_SPECIAL else c for c in " ".join(text.split()))


def overview_section(results: SweepResults) -> Section:
    """Counts of what the sweep holds and the notes on unfinished work."""
    policies = results.policies
    real = [p for p in policies if p.real]
    section = Section(id="overview", title="Overview", always_shown=True)
    section.text.append(
        f"Sweep **{results.name}**: {len({p.policy_id for p in policies})} policies, "
        f"{len({p.eval_id for p in policies})} evaluations ({len(real)} real-world), "
        f"{sum(p.n_trials for p in policies)} trials; {len(results.probes)} probe results, "
        f"{len(results.knn)} kNN attributions, {len(results.alpha_searches)} α searches."
    )
    if results.tags:
        section.text.append("Tags: " + ", ".join(f"`{tag}`" for tag in results.tags) + ".")
    if results.note:
        section.text.append(f"Note: {_plain_markdown(results.note)}")
    section.missing.extend(results.missing)
    if not policies:
        section.missing.append("no evaluated policies yet")
    empty = [p for p in policies if not p.n_trials]
    if empty:
        section.missing.append(f"{len(empty)} evaluations have no finished trials")
    return section
