"""The report's "Paper claims" section: the four claims of :mod:`cotrainctl.analysis.claims`."""

from __future__ import annotations

from collections.abc import Sequence

from cotrainctl.analysis.claims import NOT_TESTABLE, Claim, check_claims
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.scaling import METRICS
from cotrainctl.analysis.stats import PLATEAU_MAX_RISE
from cotrainctl.analysis.table import Table
from cotrainctl.report.section import Section

CLAIMS_TEXT = (
    "Four claims of the paper, checked on this sweep's plain vanilla policies (simulated "
    "evaluations; real ones only where the sweep has no simulated ones). Each **holds**, "
    "**fails** or is **undecided** by its evidence, or is **not testable** when the sweep lacks "
    "the data (the verdict then says what it needs)."
)
RULE_TEXT = (
    "Rule: a difference of success rates counts only when it exceeds 2 × its standard error "
    "sqrt(SE₁² + SE₂²) (SEs from p̃ = (s+1)/(n+2)); otherwise the comparison is undecided and "
    "says how many trials per rate would decide it if the rates stayed as observed, from "
    "n = 4·Σ p̃(1−p̃) / Δ². Claims a–c hold when at least one comparison holds and none fails "
    "(fail when one fails and none holds); claim d holds only when every exponent's 95% "
    "bootstrap interval lies below 0 (from at least 6 points) and fails when one lies above 0. (a) best cotrained α (0 < α < 1) vs target-only (α = 1) at "
    "the smallest |D_T|, per |D_S|: the best α is picked from the same trials, so the gain is "
    "slightly optimistic; (b) the gain at the smallest minus the gain at the largest |D_T| of "
    "each |D_S|; (c) the plateau test over the largest |D_S| (slope ± 2 SE below "
    f"+{PLATEAU_MAX_RISE:g} per decade: holds, above 0: fails); (d) the joint power-law fits."
)
CSV_COLUMNS = [
    "claim",
    "statement",
    "claim_verdict",
    "scope",
    "verdict",
    "estimate",
    "se",
    "needed_count",
    "evidence",
    "needed",
    "summary",
]


def claims_table(claims: Sequence[Claim]) -> Table:
    """One row per claim (verdict and summary); its CSV ``claims.csv`` has every comparison."""
    csv_rows: list[list[object]] = []
    for claim in claims:
        head = [claim.key, claim.statement, claim.verdict]
        if not claim.evidence:
            csv_rows.append([*head, "", "", None, None, None, "", "", claim.summary])
        for item in claim.evidence:
            csv_rows.append(
                [
                    *head,
                    item.scope,
                    item.verdict,
                    item.estimate,
                    item.se,
                    item.needed_count,
                    item.text,
                    item.needed,
                    claim.summary,
                ]
            )
    return Table(
        name="claims",
        title="Paper claims",
        columns=["claim", "statement", "verdict", "why"],
        rows=[[c.key, c.statement, c.verdict, c.summary] for c in claims],
        notes=[RULE_TEXT],
        csv_columns=CSV_COLUMNS,
        csv_rows=csv_rows,
    )


def claims_evidence_table(claims: Sequence[Claim]) -> Table:
    """Every comparison behind the claims: its numbers and, if undecided, what would decide it."""
    return Table(
        name="claims_evidence",
        title="Evidence per claim",
        columns=["claim", "compared", "verdict", "numbers", "would decide it"],
        rows=[
            [claim.key, item.scope, item.verdict, item.text, item.needed or None]
            for claim in claims
            for item in claim.evidence
        ],
    )


def claims_headline_table(claims: Sequence[Claim]) -> Table:
    """The compact table printed in the terminal: claim, verdict, why."""
    return Table(
        name="headline_claims",
        title="Paper claims",
        columns=["claim", "verdict", "why"],
        rows=[[f"{c.key}. {c.statement}", c.verdict, c.summary] for c in claims],
        notes=["holds / fails only beyond 2 SE; see the report's Paper claims section."],
    )


def claims_section(
    results: SweepResults, metrics: Sequence[str] = METRICS, n_bootstrap: int = 1000
) -> Section:
    """The "Paper claims" section: a verdict per claim, its evidence and a CSV.

    Args:
        results: The sweep's results.
        metrics: The offline metrics whose power laws claim d reads.
        n_bootstrap: Bootstrap resamples of the power-law intervals.

    Returns:
        The section; a claim the sweep cannot test is also listed under Missing.
    """
    claims = check_claims(results, metrics=metrics or METRICS, n_bootstrap=n_bootstrap)
    section = Section(id="claims", title="Paper claims", text=[CLAIMS_TEXT])
    section.missing.extend(
        f"claim {c.key} ({c.statement}): {c.summary}" for c in claims if c.verdict == NOT_TESTABLE
    )
    if all(claim.verdict == NOT_TESTABLE for claim in claims):
        return section  # nothing to show but what is missing: listed under "Not in this sweep"
    section.tables.append(claims_table(claims))
    section.tables.append(claims_evidence_table(claims))
    return section
