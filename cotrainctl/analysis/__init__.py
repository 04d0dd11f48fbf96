"""Analyses of a sweep's results: best α, offline metrics, plateaus, power laws, SE, probes, kNN.

Everything here works on plain records (:mod:`cotrainctl.analysis.results`) and arrays, so it
runs from a notebook as well as from ``cotrainctl report``.
"""

from cotrainctl.analysis.alpha import AlphaCell, AlphaPoint, Pooled, alpha_cells, config_label
from cotrainctl.analysis.behaviour import BehaviourCurve, mean_behaviour_curve
from cotrainctl.analysis.knn import knn_target_shares, pair_distances
from cotrainctl.analysis.offline import OfflineCell, last_checkpoint_value, offline_cells
from cotrainctl.analysis.power_laws import PowerLawFit, fit_line_loglog, fit_power_law
from cotrainctl.analysis.probes import ProbeFit, fit_probe
from cotrainctl.analysis.results import (
    AlphaSearchResult,
    AlphaSearchTrial,
    KnnResult,
    PolicyResult,
    ProbeResult,
    SweepResults,
)
from cotrainctl.analysis.scaling import PlateauCurve, plateau_curves, power_law_summary
from cotrainctl.analysis.stats import (
    EquivalentData,
    PlateauTest,
    equivalent_target_data,
    plateau_test,
    standard_error,
)
from cotrainctl.analysis.table import Measure, Table
from cotrainctl.analysis.task_outputs import policy_result_from_eval

__all__ = [
    "AlphaCell",
    "AlphaPoint",
    "AlphaSearchResult",
    "AlphaSearchTrial",
    "BehaviourCurve",
    "EquivalentData",
    "KnnResult",
    "Measure",
    "OfflineCell",
    "PlateauCurve",
    "PlateauTest",
    "PolicyResult",
    "Pooled",
    "PowerLawFit",
    "ProbeFit",
    "ProbeResult",
    "SweepResults",
    "Table",
    "alpha_cells",
    "config_label",
    "equivalent_target_data",
    "fit_line_loglog",
    "fit_power_law",
    "fit_probe",
    "knn_target_shares",
    "last_checkpoint_value",
    "mean_behaviour_curve",
    "offline_cells",
    "pair_distances",
    "plateau_curves",
    "plateau_test",
    "policy_result_from_eval",
    "power_law_summary",
    "standard_error",
]
