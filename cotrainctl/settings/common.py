"""What every settings model shares: the strict frozen base, the caps on numbers, and the
schema helpers that list a registry's names."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from cotrainctl.registry import Registry

#: caps on the numbers of a recipe: generous for any real study, and finite, so that no value
#: can overflow SQLite or JSON, make a retry sleep forever or the planner build a huge grid
MAX_SEED = 2**31 - 1
MAX_DEMOS = 1_000_000  # demonstrations of a dataset, episodes of a shard
MAX_SHARDS = 100_000  # generation tasks of one dataset: ceil(demos / shard_size)
MAX_STEPS = 10_000_000  # optimizer steps (training, warmup, finetuning, adaptive rungs)
MAX_BATCH_SIZE = 65_536
MAX_CHECKPOINTS = 1_000
MAX_TRIALS = 1_000_000  # evaluation trials, rounds, rollouts
MAX_IMAGE_SIZE = 1024
MAX_ENVS = 1024
MAX_LR = 10.0
MAX_WEIGHT = 1000.0  # loss weights λ, CFG guidance weight, weight decay ≤ MAX_WEIGHT_DECAY
MAX_WEIGHT_DECAY = 10.0
MAX_SHIFT = 1_000_000  # |numeric shift level|
MAX_SECONDS = 86_400.0  # time limits and the retry backoff: one day

Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
Demos = Annotated[int, Field(gt=0, le=MAX_DEMOS)]
Trials = Annotated[int, Field(gt=0, le=MAX_TRIALS)]
#: a numeric shift level or a named one
ShiftValue = (Annotated[float, Field(ge=-MAX_SHIFT, le=MAX_SHIFT, allow_inf_nan=False)]
              | Annotated[int, Field(ge=-MAX_SHIFT, le=MAX_SHIFT)] | str)
#: where a training or an evaluation runs (``auto``: CUDA when available)
Device = Literal["auto", "cpu", "cuda"]
#: an environment's schema: the registered names, or a scenario YAML path
ENVIRONMENT_NAMES = "cotrainctl.sim.scenario:ENVIRONMENTS"


class Settings(BaseModel):
    """Strict (an unknown field is an error) and frozen: pure, hashable-by-content data."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def require_given(model: BaseModel, names: tuple[str, ...], what: str) -> None:
    """ValueError naming the fields of ``names`` that ``model`` was not given: a carrier of a
    concern whose maker must state them (a task's params, the trainer's config) even though
    the recipe's section has defaults for them."""
    missing = [name for name in names if name not in model.model_fields_set]
    if missing:
        raise ValueError(f"{what} needs {', '.join(missing)}: give them (the planner always "
                         f"does)")


def choices(registry: Registry[Any] | str, extra: dict[str, Any] | None = None) -> Any:
    """``json_schema_extra`` listing a registry's names as the field's ``enum`` (``registry``
    may be a ``"module:attribute"`` path to a registry or to a function returning the names,
    read when the schema is made, so that loading a recipe imports no simulator); with
    ``extra`` (schema keys for other accepted values) the names are ``examples`` instead."""

    def add(schema: dict[str, Any]) -> None:
        from cotrainctl.registry import load_path

        found = load_path(registry) if isinstance(registry, str) else registry
        names = list(found() if callable(found) else found.names())  # type: ignore[union-attr,attr-defined]
        if extra is not None:
            schema.update(extra)
            schema.setdefault("examples", names)
        else:
            schema["enum"] = names
    return add


def environments() -> Any:
    """``json_schema_extra`` of an environment field: the registered names, or a YAML path."""
    return choices(ENVIRONMENT_NAMES, {"anyOf": [{"pattern": r"\.ya?ml$"}]})


def known(registry: Registry[Any], value: str) -> str:
    """``value`` if ``registry`` knows it, else ``ValueError`` listing the names (the message
    of a recipe field with fixed choices: ``must be one of 'a', 'b', got 'x'``)."""
    if value not in registry:
        names = ", ".join(repr(name) for name in registry.names())
        raise ValueError(f"must be one of {names} (registered {registry.what} names), "
                         f"got {value!r}")
    return value
