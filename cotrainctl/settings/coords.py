"""A cell's place in its study: the coordinates plans record and reports group by."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any


@dataclass(frozen=True, slots=True)
class CellCoords:
    """Where one cell of a sweep sits, in the terms reports use.

    The planner makes one per cell (``plan/builder.coordinates``), the store keeps it as the
    JSON object :meth:`to_json` gives (the ``cells.coords`` column), and the results, reports
    and the dashboard read it back with :meth:`from_json`.

    Attributes:
        alpha: the mixing ratio trained on, P(sample from the target data).
        alpha_label: how the recipe named it: ``natural`` or the number.
        natural_alpha: |D_T| / (|D_T| + |D_S|) of the cell (None without sim data).
        target_demos: |D_T| (None for an imported dataset of unknown size).
        sim_demos: |D_S| (None without sim data).
        strategy: the cotraining strategy.
        seed: the training seed.
        loss_weight: λ of the strategy's extra loss, where it has one.
        cfg_weight: the evaluation's CFG guidance weight, where it has one.
        finetune_variant: ``sim_only`` or ``cotrain`` where the cell finetunes its policy.
        sim_shifts, target_shifts, eval_shifts: the datasets' and the evaluation's shifts, in
            canonical form.
        eval_env: the environment evaluated in (None without evaluation).
        axes: the sweep's axes as the recipe wrote them (name → value).
    """

    alpha: float
    alpha_label: str | None = None
    natural_alpha: float | None = None
    target_demos: int | None = None
    sim_demos: int | None = None
    strategy: str = "vanilla"
    seed: int = 0
    loss_weight: float | None = None
    cfg_weight: float | None = None
    finetune_variant: str | None = None
    sim_shifts: Mapping[str, Any] = field(default_factory=dict)
    target_shifts: Mapping[str, Any] = field(default_factory=dict)
    eval_env: str | None = None
    eval_shifts: Mapping[str, Any] = field(default_factory=dict)
    axes: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The JSON object the store keeps (every field, plain dicts)."""
        data = asdict(self)
        for name in ("sim_shifts", "target_shifts", "eval_shifts", "axes"):
            data[name] = dict(data[name])
        return data

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CellCoords:
        """The coordinates of a stored JSON object; ValueError naming a key that is not one,
        or a missing ``alpha``."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"cell coordinates: unknown key(s) {', '.join(unknown)}; known: "
                             f"{', '.join(sorted(names))}")
        if data.get("alpha") is None:
            raise ValueError("cell coordinates must give 'alpha'")
        values = {name: value for name, value in data.items() if value is not None}
        return cls(**{**values, "alpha": float(values["alpha"])})

    @property
    def alpha_text(self) -> str:
        """The α as reports write it: ``natural`` or the number (``0.5``)."""
        return self.alpha_label or f"{self.alpha:g}"
