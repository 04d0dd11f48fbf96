"""The evaluation settings: where, on which trials and how policies are rolled out."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, field_validator

from cotrainctl.settings.common import (
    MAX_ENVS,
    MAX_SECONDS,
    MAX_SEED,
    MAX_SHIFT,
    MAX_TRIALS,
    MAX_WEIGHT,
    Device,
    Settings,
    Trials,
    environments,
)

#: the paper's evaluation: 200 trials in rounds of 50, 50 and 100, 75 s each
DEFAULT_TRIALS = 200
DEFAULT_ROUNDS: tuple[int, ...] = (50, 50, 100)
DEFAULT_TIME_LIMIT_S = 75.0
#: an evaluation's shift levels are numbers (an integer level is read as a float) or names
EvalShift = Annotated[float, Field(ge=-MAX_SHIFT, le=MAX_SHIFT, allow_inf_nan=False)] | str


class EvalSettings(Settings):
    """How a policy is evaluated: where, on which trials, with which pruning.

    The recipe's ``eval:`` section, and, with what the planner resolves (image size, rendering,
    an adaptive round's end), the ``eval`` task params."""

    #: fields an ``eval`` task's params name only when they differ from their default (a new
    #: knob goes here, so that the plans made before it keep their task ids)
    named_when_set: ClassVar[tuple[str, ...]] = ()

    env: str = Field("target", description="Environment to roll policies out in.",
                     json_schema_extra=environments())
    shifts: dict[str, EvalShift] = Field(default_factory=dict)
    trials: int = Field(DEFAULT_TRIALS, gt=0, le=MAX_TRIALS)
    seed: int = Field(0, ge=0, le=MAX_SEED,
                      description="Initial-condition set seed (same trials for every policy).")
    time_limit_s: float = Field(DEFAULT_TIME_LIMIT_S, gt=0, le=MAX_SECONDS, allow_inf_nan=False)
    checkpoints: Literal["all", "latest"] = "all"
    prune: Literal["none", "bayesian"] = "bayesian"
    rounds: list[Trials] = Field(default_factory=lambda: list(DEFAULT_ROUNDS), min_length=1)
    cfg_weight: float | None = Field(None, ge=0, le=MAX_WEIGHT, allow_inf_nan=False,
                                     description="CFG guidance weight w.")
    n_envs: int = Field(1, gt=0, le=MAX_ENVS, description="Environments stepped in parallel.")
    video_trials: int = Field(0, ge=0, le=MAX_TRIALS)
    device: Device = "cpu"

    @field_validator("rounds")
    @classmethod
    def _positive_rounds(cls, rounds: list[int]) -> list[int]:
        if not rounds or any(r < 1 for r in rounds):
            raise ValueError(f"rounds must be a non-empty list of positive trial counts, "
                             f"got {rounds}")
        return rounds

    def planned(self) -> dict[str, Any]:
        """This model's fields as an ``eval`` task's params take them."""
        return {name: getattr(self, name) for name in EvalSettings.model_fields}
