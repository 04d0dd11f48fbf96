"""Pydantic models of a recipe: strict (unknown fields are errors), frozen, pure data.

A recipe names the datasets, the policy, training, optional finetuning, evaluation and the
sweep. Lists in ``datasets.*.demos`` and the mappings under ``sweep`` are the axes of the
grid; :mod:`cotrainctl.recipe.grid` expands them into cells, each a :class:`CellConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from cotrainctl.policy.config import STRATEGIES, check_alpha
from cotrainctl.settings.common import (
    MAX_CHECKPOINTS,
    MAX_DEMOS,
    MAX_LR,
    MAX_SECONDS,
    MAX_SEED,
    MAX_STEPS,
    MAX_TRIALS,
    MAX_WEIGHT,
    Settings,
    Trials,
    choices,
    known,
)
from cotrainctl.settings.data import DataSettings
from cotrainctl.settings.evaluation import EvalSettings
from cotrainctl.settings.policy import PolicySettings
from cotrainctl.settings.sweep import (
    MAX_SEARCH_TRIALS,
    PromotionSettings,
    SearchSettings,
    StoppingSettings,
)
from cotrainctl.settings.train import TrainSettings

MAX_LR_SCALE = 10.0
MAX_KNN_K = 10_000
MAX_KNN_TAU = 1e6
MAX_RETRIES = 100
#: a sweep name names folders of the store: ``reports/<name>`` and, for a comparison,
#: ``reports/<a>-vs-<b>`` (2 × 100 + 4 characters, below the 255 a file name may have)
MAX_NAME_LENGTH = 100

#: the rounds of ``sweep.adaptive.stop`` with rule sequential when the recipe gives none: eight
#: equal rounds (an anytime-valid test may look as often as it likes; each look is a task)
SEQUENTIAL_ROUNDS = (1, 1, 1, 1, 1, 1, 1, 1)
Alpha = float | Literal["natural"]


def _alpha(value: Alpha | None, name: str, open_interval: bool = False) -> Alpha | None:
    if isinstance(value, float):
        check_alpha(value, name, open_interval=open_interval, alternative="'natural'")
    return value


#: the recipe's own sections are as strict as the settings they hold
Strict = Settings


#: ``datasets.target`` and ``datasets.sim``
DatasetSpec = DataSettings


class TestSetSpec(Strict):
    """The held-out target test set for offline metrics: disjoint episodes of the target env."""

    demos: int = Field(20, gt=0, le=MAX_DEMOS, description="Test episodes.")
    seed: int = Field(10_000, ge=0, le=MAX_SEED,
                      description="Generator seed. The test set draws from its own "
                                  "stream, so it never repeats a training episode.")
    path: str | None = Field(None, description="Import the test set instead of generating it.")


class Datasets(Strict):
    target: DatasetSpec = Field(description="Target / real-world demonstrations (D_T, D_R).")
    sim: DatasetSpec | None = Field(None, description="Simulated demonstrations (D_S).")
    test: TestSetSpec = Field(default_factory=TestSetSpec, description="Held-out target test set.")


class PolicySection(PolicySettings):
    """The policy settings, and the λ of the strategy's extra loss.

    The planner gives λ to the ``train`` task as the weight its strategy names."""

    loss_weight: float | None = Field(
        None, ge=0, le=MAX_WEIGHT, allow_inf_nan=False,
        description="λ of the MMD or adversarial term.")

    @model_validator(mode="after")
    def _weights(self) -> PolicySection:
        if STRATEGIES.get(self.strategy).loss_weight and self.loss_weight is None:
            raise ValueError(f"strategy '{self.strategy}' needs 'loss_weight' (λ)")
        return self


class TrainSection(TrainSettings):
    """The training settings, and the mixing ratio and normalizer of each cell."""

    alpha: Alpha = Field("natural", description="Mixing ratio: P(sample from target).")
    normalizer: Literal["cell", "workspace", "sweep"] = Field(
        "cell", description="cell: min/max fitted on the cell's target and sim data (every α "
                            "of a cell trains on both); workspace: fixed by the table and "
                            "angle range of the scenarios of the cell's datasets and "
                            "evaluation, the same for every cell, "
                            "so one α = 1 policy per |D_T| and one α = 0 policy per |D_S| "
                            "serve every cell. workspace is part of the training task ids. "
                            "It lowered the state policy's success on the quickstart's "
                            "cells (docs/policy.md): not for studies yet. sweep: min/max "
                            "fitted on the sweep's largest target and sim datasets of the "
                            "cell's dataset specs (every smaller one is a prefix of them), "
                            "the same for every cell of those specs, so "
                            "the baselines are shared as with workspace, at the cell "
                            "normalizer's success on the quickstart's cells (docs/policy.md); "
                            "adding a larger dataset changes every training's id.")

    @field_validator("alpha")
    @classmethod
    def _alpha_range(cls, value: Alpha) -> Alpha:
        _alpha(value, "alpha")
        return value


class FinetuneSection(Strict):
    steps: int = Field(10_000, gt=0, le=MAX_STEPS)
    lr_scale: float = Field(0.1, gt=0, le=MAX_LR_SCALE, allow_inf_nan=False,
                            description="Finetuning lr = training lr × this.")
    checkpoints: int = Field(4, gt=0, le=MAX_CHECKPOINTS)
    variants: list[Literal["sim_only", "cotrain"]] = Field(
        default_factory=lambda: ["sim_only", "cotrain"],  # type: ignore[arg-type]
        description="sim_only: finetune α=0 policies; cotrain: finetune 0<α<1 policies.")
    cotrain_alpha: Alpha | None = Field(
        None, description="The α whose cotrained policy the cotrain variant finetunes (a value "
                          "read from an earlier sweep's best α; sweepable per cell). None: "
                          "every 0<α<1 policy is finetuned and the analysis keeps the one "
                          "at the α the cotrained evaluations chose.")

    @field_validator("cotrain_alpha")
    @classmethod
    def _cotrain_alpha_range(cls, value: Alpha | None) -> Alpha | None:
        return _alpha(value, "cotrain_alpha", open_interval=True)


#: the recipe's ``eval:``
EvalSection = EvalSettings


class AnalysisSection(Strict):
    probes: bool = Field(False, description="Sim-vs-target logistic probes (Table II).")
    knn: bool = Field(False, description="kNN attribution of action chunks (Fig. 12).")
    knn_k: int = Field(3, gt=0, le=MAX_KNN_K)
    knn_tau: float = Field(1.0, ge=0, le=MAX_KNN_TAU, allow_inf_nan=False)
    rollouts: int = Field(10, gt=0, le=MAX_TRIALS,
                          description="Rollouts per env for the kNN analysis.")


class ReportSection(Strict):
    best_alpha: bool = True
    plateaus: bool = True
    power_laws: list[Literal["test_loss", "action_mse"]] = Field(
        default_factory=lambda: ["test_loss", "action_mse"])  # type: ignore[arg-type]
    power_law_points: Literal["chosen", "all_checkpoints"] = Field(
        "chosen", description="Points of the power-law fits (and claim d): one per policy at "
                              "its chosen checkpoint, or every checkpoint of each policy as "
                              "the paper fits them (the intervals then resample policies).")


class AlphaSearch(SearchSettings):
    """``sweep: {alpha: {search: optuna, trials: 6}}``: search α per cell instead of a grid."""

    search: Literal["optuna"]
    parallel: int = Field(1, gt=0, le=MAX_SEARCH_TRIALS,
                          description="Trials asked per batch, trained and evaluated "
                                      "as parallel tasks; the search runs "
                                      "ceil(trials / parallel) batches.")

    def batches(self) -> list[tuple[int, int]]:
        """(first slot, size) of each batch."""
        return [(first, min(self.parallel, self.trials - first))
                for first in range(0, self.trials, self.parallel)]


class AlphaCondition(Strict):
    """Keep ``value`` on the ``axis`` only in cells matching every entry of ``when``."""

    axis: str
    value: Any
    when: dict[str, list[Any]]


class AdaptiveStop(StoppingSettings):
    """``sweep.adaptive.stop``: evaluate in rounds and stop the α that cannot be a cell's best."""

    rounds: list[Trials] = Field(
        default_factory=lambda: [25, 25, 50],
        description="Trials per round, scaled to eval.trials (the cap), as eval.rounds are. "
                    "Default [25, 25, 50]; for rule sequential eight equal rounds.")
    @model_validator(mode="after")
    def _rule_fields(self) -> AdaptiveStop:
        unused = {"bayesian": "error", "sequential": "threshold"}[self.rule]
        if unused in self.model_fields_set:
            raise ValueError(f"'{unused}' does not apply to rule '{self.rule}' "
                             f"(bayesian takes 'threshold', sequential takes 'error')")
        return self

    def round_weights(self) -> list[int]:
        """:attr:`rounds`, or :data:`SEQUENTIAL_ROUNDS` for rule sequential without them."""
        if self.rule == "sequential" and "rounds" not in self.model_fields_set:
            return list(SEQUENTIAL_ROUNDS)
        return list(self.rounds)


class AdaptiveSection(PromotionSettings):
    """``sweep.adaptive``: successive halving over α per family and Bayesian or sequential
    stopping per cell (docs/adaptive.md)."""

    rungs: list[Annotated[float, Field(gt=0, le=MAX_STEPS, allow_inf_nan=False)]] = Field(
        min_length=1,
        description="Where training is judged: fractions of train.steps (< 1) or step counts "
                    "(whole numbers >= 1), increasing; the last rung is train.steps itself.")
    stop: AdaptiveStop | None = Field(
        default_factory=AdaptiveStop, description="Stopping of evaluations per cell (Bayesian or "
                                                  "sequential); null evaluates every α with "
                                                  "every trial.")
    protect: list[Literal["natural"] | float] | None = Field(
        None, description="α that are never ranked and train to the end, like α = 0 and 1: "
                          "'natural' and/or values. Default: [natural] when the report fits "
                          "power laws (report.power_laws), whose points are the natural-α "
                          "policies, so the exponents stay the full grid's; else [].")

    @field_validator("rungs")
    @classmethod
    def _increasing(cls, rungs: list[float]) -> list[float]:
        for value in rungs:
            if value >= 1 and value != int(value):
                raise ValueError(f"a rung is a fraction of train.steps (< 1) or a whole step "
                                 f"count, got {value}")
        return rungs

    @field_validator("protect", mode="before")
    @classmethod
    def _alphas(cls, protect: Any) -> Any:
        for value in protect if isinstance(protect, list) else []:
            if value == "natural":
                continue
            if (isinstance(value, bool) or not isinstance(value, int | float)
                    or not 0 <= value <= 1):
                raise ValueError(f"an α is 'natural' or a number in [0, 1], got {value!r}")
        return protect

    def protected(self, report: ReportSection) -> list[str | float]:
        """:attr:`protect` with its default resolved against the recipe's report."""
        if self.protect is not None:
            return list(self.protect)
        return ["natural"] if report.power_laws else []

    def rung_steps(self, steps: int) -> list[int]:
        """The rungs as step counts below ``steps``, increasing, then ``steps`` itself."""
        found = sorted({max(1, round(r * steps)) if r < 1 else int(r) for r in self.rungs})
        return [s for s in found if s < steps] + [steps]


class SweepSection(BaseModel):
    """Sweep axes. Keys are dotted recipe paths or aliases; special keys ``zip``, ``only_if``."""

    model_config = ConfigDict(extra="allow", frozen=True)

    zip: list[dict[str, list[Any]] | list[dict[str, Any]]] = Field(
        default_factory=list,
        description="Groups that vary together: {axis: [values], …} (columns of equal length) "
                    "or [{axis: value, …}, …] (rows; axes a row omits keep the recipe value).")
    only_if: list[AlphaCondition] = Field(
        default_factory=list, description="Per-axis conditionals.")
    adaptive: AdaptiveSection | None = Field(
        None, description="Successive halving over α and Bayesian or sequential stopping "
                          "(docs/adaptive.md).")

    def axes(self) -> dict[str, list[Any]]:
        return dict(self.model_extra or {})


def cell_roles() -> tuple[str, ...]:
    """The roles a cell's own tasks and datasets play, which an extra task may take as inputs:
    the datasets' (:data:`cotrainctl.roles.DATASET_ROLES`), then, read from the shipped kinds'
    ``produces``, each policy kind's role and its evaluation's (``train``/``eval``,
    ``finetune``/``eval_finetune``) and each analysis kind's (``probe``, ``knn``,
    ``alpha_search``): the planner names a task it plans in every cell after its kind."""
    from cotrainctl.roles import DATASET_ROLES, evaluation_role
    from cotrainctl.tasks.base import ANALYSIS, POLICY
    from cotrainctl.tasks.registry import kinds_producing

    policies = kinds_producing(POLICY, shipped_only=True)
    planned = {*policies, *map(evaluation_role, policies),
               *kinds_producing(ANALYSIS, shipped_only=True)}
    return (*DATASET_ROLES, *sorted(planned))


class ExtraTask(Strict):
    """``tasks: [{kind, params, inputs}]``: one more task per cell, of any registered kind.

    Planned in every cell that has all the roles its inputs name, after the cell's own tasks;
    its params are validated by the kind's params model, and the cell lists it under ``as``.
    """

    kind: str = Field(description="Task kind (a shipped one, an entry point of group "
                                  "cotrainctl.task_kinds or a $COTRAINCTL_PLUGINS kind).",
                      json_schema_extra=choices("cotrainctl.tasks.registry:installed_kinds",
                                                {}))
    params: dict[str, Any] = Field(default_factory=dict,
                                   description="The kind's params (its params model checks them).")
    inputs: dict[str, str] = Field(
        default_factory=dict,
        description="Input role of this task → the cell role that provides it: "
                    "a dataset (target, sim, test), a policy planned in every cell and its "
                    "evaluation (train and eval, finetune and eval_finetune), an analysis "
                    "(probe, knn, alpha_search) or the `as` of an earlier extra task.")
    as_: str | None = Field(None, alias="as", pattern=r"^[A-Za-z][A-Za-z0-9_]*$",
                            description="The role this task plays in its cell (default: the kind).")

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @field_validator("kind")
    @classmethod
    def _kind(cls, value: str) -> str:
        from cotrainctl.tasks.registry import KINDS, load_plugins

        load_plugins()
        return known(KINDS, value)

    @field_validator("params")
    @classmethod
    def _params(cls, value: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        kind = info.data.get("kind")
        if kind is None:  # the kind was refused already
            return value
        from cotrainctl.tasks.registry import get_kind

        get_kind(kind).Params.model_validate(value)  # errors are located under params.<field>
        return value

    @property
    def role(self) -> str:
        """The role this task plays in its cell."""
        return self.as_ or self.kind


class Recipe(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=MAX_NAME_LENGTH,
                      description=f"Sweep name (letters, digits, _ . -; at most "
                                  f"{MAX_NAME_LENGTH} characters).")
    description: str = ""
    datasets: Datasets
    policy: PolicySection = Field(default_factory=PolicySection)
    train: TrainSection = Field(default_factory=TrainSection)
    finetune: FinetuneSection | None = None
    eval: EvalSection | None = Field(
        default_factory=EvalSection,
        description="Simulated evaluation; null for real-world studies judged by operators.")
    analysis: AnalysisSection = Field(default_factory=AnalysisSection)
    report: ReportSection = Field(default_factory=ReportSection)
    sweep: SweepSection = Field(default_factory=SweepSection)
    retries: int = Field(2, ge=0, le=MAX_RETRIES,
                         description="Retries of a failed task before it is failed.")
    retry_backoff_s: float = Field(5.0, ge=0, le=MAX_SECONDS, allow_inf_nan=False,
                                   description="Seconds before the first retry of a failed "
                                               "task; each further retry waits twice as long "
                                               f"(at most {MAX_SECONDS:,.0f} s).")
    tasks: list[ExtraTask] = Field(
        default_factory=list, description="Extra tasks planned in each cell (any registered "
                                          "kind, e.g. a plugin's), by role.")

    @field_validator("name", mode="before")
    @classmethod
    def _name_length(cls, value: Any) -> Any:
        if isinstance(value, str) and len(value) > MAX_NAME_LENGTH:
            raise ValueError(f"a sweep name is at most {MAX_NAME_LENGTH} characters (it names "
                             f"the store's folders, reports/<name> and reports/<a>-vs-<b>), "
                             f"got {len(value)} characters")
        return value

    @field_validator("tasks")
    @classmethod
    def _task_roles(cls, tasks: list[ExtraTask]) -> list[ExtraTask]:
        known = set(cell_roles())
        for i, task in enumerate(tasks):
            for role, source in task.inputs.items():
                if source not in known:
                    raise ValueError(f"tasks[{i}].inputs.{role}: unknown role {source!r}; "
                                     f"known: {', '.join(sorted(known))}")
            if task.role in known:
                raise ValueError(f"tasks[{i}]: role {task.role!r} is taken; give it another "
                                 "name with 'as'")
            known.add(task.role)
        return tasks

    @model_validator(mode="after")
    def _finetune_lr(self) -> Recipe:
        if self.finetune is not None and self.train.lr * self.finetune.lr_scale > MAX_LR:
            raise ValueError(f"finetune.lr_scale: the finetuning lr, train.lr × lr_scale = "
                             f"{self.train.lr:g} × {self.finetune.lr_scale:g}, must be <= "
                             f"{MAX_LR:g}, as every lr")
        return self

    @model_validator(mode="after")
    def _adaptive_needs(self) -> Recipe:
        if self.sweep.adaptive is None:
            return self
        clashes = [name for name, present in (
            ("eval: null", self.eval is None), ("finetune", self.finetune is not None),
            ("analysis.probes", self.analysis.probes), ("analysis.knn", self.analysis.knn))
            if present]
        if clashes:
            raise ValueError(f"sweep.adaptive needs a simulated evaluation and plans no "
                             f"finetuning or probes; remove {', '.join(clashes)} (or "
                             "sweep.adaptive)")
        return self


@dataclass(frozen=True, slots=True)
class CellConfig:
    """One point of the grid: the recipe with every axis fixed to a scalar.

    A plain dataclass, not a model: its parts are already validated sections, and a
    100k-task grid builds tens of thousands of cells.
    """

    index: int
    datasets: Datasets
    policy: PolicySection
    train: TrainSection
    finetune: FinetuneSection | None
    eval: EvalSection | None
    analysis: AnalysisSection
    axes: dict[str, Any]
    alpha_label: str
    alpha_value: float
    natural_alpha: float | None
    alpha_search: AlphaSearch | None = None
