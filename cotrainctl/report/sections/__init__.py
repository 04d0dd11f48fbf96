"""The report's sections, in the order the report shows them.

Each module builds the sections of one analysis module of :mod:`cotrainctl.analysis` (e.g.
:mod:`.alpha` those of :mod:`cotrainctl.analysis.alpha`); :func:`build_sections` below is the
one list of what the report holds and in which order. Every builder returns a
:class:`~cotrainctl.report.section.Section` even without data; its ``missing`` list then says
what the sweep lacks for it, so the report always has the same outline.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from cotrainctl.analysis.alpha import alpha_cells, is_primary
from cotrainctl.analysis.results import SweepResults
from cotrainctl.analysis.scaling import METRICS
from cotrainctl.report.section import Section
from cotrainctl.report.sections.adaptive import compute_section
from cotrainctl.report.sections.alpha import alpha_curves_section, best_alpha_section
from cotrainctl.report.sections.behaviour import behaviour_section
from cotrainctl.report.sections.checkpoints import checkpoint_success_section
from cotrainctl.report.sections.claims import claims_section
from cotrainctl.report.sections.comparisons import (
    ablations_section,
    alpha_search_section,
    finetune_section,
    real_vs_sim_section,
    shifts_section,
)
from cotrainctl.report.sections.failures import failures_section
from cotrainctl.report.sections.knn import knn_section
from cotrainctl.report.sections.offline import offline_section
from cotrainctl.report.sections.overview import overview_section
from cotrainctl.report.sections.power_laws import power_laws_section
from cotrainctl.report.sections.probes import probes_section
from cotrainctl.report.sections.recipe import recipe_section
from cotrainctl.report.sections.reproducibility import reproducibility_section
from cotrainctl.report.sections.scaling import plateaus_section
from cotrainctl.report.sections.training import training_section
from cotrainctl.report.videos import videos_section


def _turned_off(section_id: str, title: str, flag: str) -> Section:
    return Section(
        id=section_id,
        title=title,
        missing=[f"turned off by the recipe (`report.{flag}: false`)"],
    )


def report_options(results: SweepResults) -> dict[str, object]:
    """The recipe's ``report:`` block with defaults: best_alpha, plateaus, power_laws and
    ``all_checkpoints`` (from ``power_law_points``)."""
    options = dict(results.recipe.get("report") or {})
    metrics = options.get("power_laws", list(METRICS))
    unknown = [m for m in metrics if m not in METRICS]
    if unknown:
        raise ValueError(
            f"recipe report.power_laws must list metrics of {', '.join(METRICS)}, got {unknown}"
        )
    points = options.get("power_law_points", "chosen")
    if points not in ("chosen", "all_checkpoints"):
        raise ValueError(
            f"recipe report.power_law_points must be chosen or all_checkpoints, got {points!r}"
        )
    return {
        "best_alpha": bool(options.get("best_alpha", True)),
        "plateaus": bool(options.get("plateaus", True)),
        "power_laws": list(metrics),
        "all_checkpoints": points == "all_checkpoints",
    }


def build_sections(
    results: SweepResults,
    n_bootstrap: int = 1000,
    environment: Mapping[str, str] | None = None,
) -> list[Section]:
    """Every section of the report, in order, honouring the recipe's ``report:`` block.

    Args:
        results: The sweep's results.
        n_bootstrap: Bootstrap resamples of the power-law intervals.
        environment: What the Reproducibility section records as the report's environment;
            None collects this process's (versions, torch threads, platform).

    Returns:
        The sections.
    """
    options = report_options(results)
    every_cell = alpha_cells(results.policies)
    cells = alpha_cells(results.policies, where=is_primary)
    metrics: list[str] = options["power_laws"]  # type: ignore[assignment]
    all_checkpoints = bool(options["all_checkpoints"])

    def power_laws() -> Section:
        if not metrics:
            return _turned_off("power-laws", "Power laws", "power_laws")
        return power_laws_section(results, n_bootstrap=n_bootstrap, metrics=metrics,
                                  all_checkpoints=all_checkpoints)

    builders: list[Callable[[], Section]] = [
        lambda: overview_section(results),
        lambda: claims_section(results, metrics=metrics, n_bootstrap=n_bootstrap,
                               all_checkpoints=all_checkpoints),
        lambda: (
            best_alpha_section(results, cells, every_cell)
            if options["best_alpha"]
            else _turned_off("best-alpha", "Best α", "best_alpha")
        ),
        lambda: offline_section(results),
        lambda: training_section(results),
        lambda: checkpoint_success_section(results),
        lambda: alpha_curves_section(cells),
        lambda: (
            plateaus_section(results, cells)
            if options["plateaus"]
            else _turned_off("plateaus", "Plateaus and equivalent target data", "plateaus")
        ),
        lambda: finetune_section(results),
        lambda: shifts_section(results),
        lambda: ablations_section(results),
        power_laws,
        lambda: real_vs_sim_section(results),
        lambda: probes_section(results),
        lambda: knn_section(results),
        lambda: behaviour_section(results),
        lambda: videos_section(results),
        lambda: alpha_search_section(results, cells),
        lambda: failures_section(results),
        lambda: compute_section(results),
        lambda: reproducibility_section(results, environment),
        lambda: recipe_section(results),
    ]
    return [build() for build in builders]
