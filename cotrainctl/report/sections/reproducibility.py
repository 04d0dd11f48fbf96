"""The report's "Reproducibility" section: what the report was built on and where training ran.

The report process records its own environment (package versions, torch threads, platform);
the training environment comes from each policy's training task (``device`` and
``torch_threads`` in :attr:`~cotrainctl.analysis.results.PolicyResult.training`), shown as
"not recorded" where a training task did not write them.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
from collections import Counter
from collections.abc import Mapping, Sequence

from cotrainctl.analysis.results import PolicyResult, SweepResults
from cotrainctl.analysis.table import Table
from cotrainctl.report.section import Section

NOT_RECORDED = "not recorded"
#: (shown name, distribution name) of the packages whose versions the report records.
PACKAGES = (
    ("cotrainctl", "cotrainctl"),
    ("numpy", "numpy"),
    ("torch", "torch"),
    ("drake", "drake"),
)


def package_version(distribution: str) -> str:
    """The installed version of a distribution, ``"not installed"`` when it is absent."""
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def torch_threads() -> str:
    """``torch.get_num_threads()`` of this process (imports torch if needed)."""
    try:
        import torch
    except ImportError:
        return "torch not installed"
    return str(torch.get_num_threads())


def collect_environment() -> dict[str, str]:
    """The environment this process builds the report in, as readable strings.

    Returns:
        ``cotrainctl``, ``Python``, ``numpy``, ``torch``, ``drake`` versions, ``torch threads``,
        ``platform``, ``machine`` and ``CPU count``, in that order.
    """
    versions = {name: package_version(distribution) for name, distribution in PACKAGES}
    return {
        "cotrainctl": versions["cotrainctl"],
        "Python": f"{platform.python_version()} ({sys.implementation.name})",
        "numpy": versions["numpy"],
        "torch": versions["torch"],
        "drake": versions["drake"],
        "torch threads": torch_threads(),
        "platform": platform.platform(),
        "machine": platform.machine() or "unknown",
        "CPU count": str(os.cpu_count() or "unknown"),
    }


def training_environments(policies: Sequence[PolicyResult]) -> list[tuple[str, str, int]]:
    """(device, torch threads, number of policies) per distinct training environment.

    A policy evaluated several times counts once; a key its training task did not record reads
    :data:`NOT_RECORDED`.
    """
    unique = {p.policy_id: p for p in policies}
    counts: Counter[tuple[str, str]] = Counter(
        (_device_text(p.training), str(p.training.get("torch_threads", NOT_RECORDED)))
        for p in unique.values()
    )
    return [(device, threads, n) for (device, threads), n in sorted(counts.items())]


def _device_text(training: Mapping[str, object]) -> str:
    """``"cuda (NVIDIA H100)"``: the device and, where recorded, its name."""
    device = training.get("device")
    if device is None:
        return NOT_RECORDED
    name = training.get("device_name")
    return f"{device} ({name})" if name else str(device)


def environment_table(environment: Mapping[str, str]) -> Table:
    """The report's environment, one row per item."""
    return Table(
        name="environment",
        title="Report built on",
        columns=["item", "value"],
        rows=[[key, value] for key, value in environment.items()],
    )


def training_table(policies: Sequence[PolicyResult]) -> Table:
    """Where the sweep's policies were trained, one row per (device, torch threads)."""
    return Table(
        name="training_environment",
        title="Training environment",
        columns=["device", "torch threads", "policies"],
        rows=[list(row) for row in training_environments(policies)],
        notes=[
            "From each training task's recorded `device` and `torch_threads` (its summary or "
            f"policy.json); '{NOT_RECORDED}' where the task did not write them."
        ],
    )


def reproducibility_section(
    results: SweepResults, environment: Mapping[str, str] | None = None
) -> Section:
    """The "Reproducibility" section.

    Args:
        results: The sweep's results (for the training environment of its policies).
        environment: The report's environment; None collects this process's
            (:func:`collect_environment`).

    Returns:
        The section, always rendered in full.
    """
    section = Section(
        id="reproducibility",
        title="Reproducibility",
        always_shown=True,
        text=[
            "The software and machine this report was built on, and where the sweep's policies "
            "were trained. The numbers come from the store; only the power-law intervals are "
            "resampled (with a fixed seed)."
        ],
    )
    section.tables.append(environment_table(environment or collect_environment()))
    if results.policies:
        section.tables.append(training_table(results.policies))
    else:
        section.missing.append("no evaluated policies: no training environment to show")
    return section
