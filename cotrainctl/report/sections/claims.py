"""The report's "Paper claims" section: the claims of :mod:`cotrainctl.analysis.claims` (a–f,
scaling) and :mod:`cotrainctl.analysis.claims_configs` (g–r, configurations)."""

from __future__ import annotations

from collections.abc import Sequence

from cotrainctl.analysis.claims import NOT_TESTABLE, Claim, check_claims
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.scaling import METRICS
from cotrainctl.analysis.stats import PLATEAU_MAX_RISE
from cotrainctl.analysis.table import Table
from cotrainctl.analysis.verdicts import NO_GAIN_MARGIN, RULE_SENTENCE
from cotrainctl.report.section import Section

CLAIMS_TEXT = (
    "The paper's claims, checked on this sweep: the scaling claims (a–f) on its plain vanilla "
    "policies (simulated evaluations; real ones only where the sweep has no simulated ones), "
    "the claims about configurations (g–r) on the arms they compare. Each **holds**, **fails** "
    "or is **undecided** by its evidence, or is **not testable** when the sweep lacks the "
    "cells; the verdict then says what it needs, and every claim names the shipped recipe "
    "that decides it at the paper's scale."
)
RULE_TEXT = (
    "Rule: a difference of success rates counts only when it exceeds 2 × its standard error "
    "sqrt(SE₁² + SE₂²) (SEs from p̃ = (s+1)/(n+2)); otherwise the comparison is undecided and "
    "says how many trials per rate would decide it if the rates stayed as observed, from "
    "n = 4·Σ p̃(1−p̃) / Δ². A claim of no gain (i, q, r) holds when the difference's upper "
    f"2-SE bound is below +{NO_GAIN_MARGIN:g} and fails when the difference is above 0 "
    f"beyond 2 SE. {RULE_SENTENCE} Claim d holds only when every exponent's 95% bootstrap "
    "interval lies below 0 (from at least 6 points) and fails when one lies above 0; claim f "
    "holds when the multiplier's 95% bootstrap interval lies above 1 and fails when it lies "
    "below 1. (a) best cotrained α (0 < α < 1) vs target-only (α = 1) at the smallest |D_T|, "
    "per |D_S|: the best α is picked from the same trials, so the gain is slightly "
    "optimistic; (b) the gain at the smallest minus the gain at the largest |D_T| of each "
    "|D_S|; (c) the plateau test over the largest |D_S| (slope ± 2 SE below "
    f"+{PLATEAU_MAX_RISE:g} per decade: holds, above 0: fails); (d) the joint power-law fits; "
    "(e) best-α success at the largest shared |D_S| of consecutive |D_T|; (f) the "
    "equivalent-target-data multiplier at the largest |D_S| of each |D_T|."
)
CSV_COLUMNS = [
    "claim",
    "statement",
    "claim_verdict",
    "recipe",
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
        head = [claim.key, claim.statement, claim.verdict, claim.recipe]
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
        columns=["claim", "statement", "verdict", "why", "decided at scale by"],
        rows=[[c.key, c.statement, c.verdict, c.summary, c.recipe] for c in claims],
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
    """The compact table printed in the terminal: claim, verdict, why (testable claims only;
    a note counts the others)."""
    testable = [c for c in claims if c.verdict != NOT_TESTABLE]
    untested = [c.key for c in claims if c.verdict == NOT_TESTABLE]
    notes = ["holds / fails only beyond 2 SE; see the report's Paper claims section."]
    if untested:
        notes.append(f"not testable in this sweep: claims {', '.join(untested)} (the report "
                     "says what each needs and which recipe has it).")
    return Table(
        name="headline_claims",
        title="Paper claims",
        columns=["claim", "verdict", "why"],
        rows=[[f"{c.key}. {c.statement}", c.verdict, c.summary] for c in testable],
        notes=notes,
    )


def claims_section(
    results: SweepResults, metrics: Sequence[str] = METRICS, n_bootstrap: int = 1000,
    all_checkpoints: bool = False,
) -> Section:
    """The "Paper claims" section: a verdict per claim, its evidence and a CSV.

    Args:
        results: The sweep's results.
        metrics: The offline metrics whose power laws claim d reads.
        n_bootstrap: Bootstrap resamples of the power-law intervals.
        all_checkpoints: Claim d fits every checkpoint (``report.power_law_points``).

    Returns:
        The section; a claim the sweep cannot test is also listed under Missing.
    """
    claims = check_claims(results, metrics=metrics or METRICS, n_bootstrap=n_bootstrap,
                          all_checkpoints=all_checkpoints)
    section = Section(id="claims", title="Paper claims", text=[CLAIMS_TEXT])
    untested = [c.key for c in claims if c.verdict == NOT_TESTABLE]
    if untested:
        section.missing.append(
            f"claims {', '.join(untested)}: not testable in this sweep (the Paper claims table "
            "says what each needs and which recipe has it)"
        )
    if len(untested) == len(claims):
        return section  # nothing to show but what is missing: listed under "Not in this sweep"
    section.tables.append(claims_table(claims))
    section.tables.append(claims_evidence_table(claims))
    return section
