"""Fixtures of the analysis tests: a builder of fabricated policy results with known answers."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest

from cotrainctl.analysis.results import PolicyResult
from cotrainctl.settings.coords import CellCoords

MakePolicy = Callable[..., PolicyResult]


@pytest.fixture
def make_policy() -> MakePolicy:
    """``make_policy(target, sim, alpha, n_success, n_trials=100, label=None, real=False, **cell)``."""
    counter = itertools.count()

    def build(
        target: int | None,
        sim: int | None,
        alpha: float,
        n_success: int,
        n_trials: int = 100,
        label: str | None = None,
        real: bool = False,
        **cell: object,
    ) -> PolicyResult:
        index = next(counter)
        finetune = cell.pop("finetune", None)
        variant = cell.pop("variant", None)
        coords = CellCoords(
            target_demos=target, sim_demos=sim, alpha=alpha, alpha_label=label or f"{alpha:g}",
            natural_alpha=target / (target + sim) if target and sim else None,
            **cell,  # type: ignore[arg-type]
        )
        return PolicyResult(
            policy_id=f"p{index}",
            eval_id=f"e{index}",
            coords=coords,
            finetune=finetune,  # type: ignore[arg-type]
            variant=variant,  # type: ignore[arg-type]
            n_trials=n_trials,
            n_success=n_success,
            real=real,
        )

    return build
