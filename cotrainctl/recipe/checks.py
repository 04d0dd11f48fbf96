"""Cross-field checks: combinations every section accepts alone that a task would refuse.

A recipe section is validated by its own model (``recipe/models.py``); a few rules tie
fields of several sections together, and without a check here they were found only once
work had started, by a task that then failed every attempt (``eval.video_trials: 1`` with
``policy.observations: state``: "video trials need camera images", three times per
evaluation). :func:`cell_problems` lists them for one combination of sections; the loader
checks the recipe as written (:func:`recipe_problems`) and the grid expansion every cell
(``grid.expand``), so ``validate``, ``run --dry-run`` and ``run`` refuse before anything is
written, each problem at the ``file:line`` (or ``<command line>``) of the field it names.

The rules, and the task code each one stands in for:

* ``eval.video_trials`` > 0 needs camera images: not with ``policy.observations: state``
  (``evaluate/rollout.py``, "video trials need camera images").
* ``train.checkpoints`` <= ``train.steps`` and ``finetune.checkpoints`` <= ``finetune.steps``
  (``train/config.py``, the trainer's config).
* the policy's config must build (``policy/config.py``, ``from_preset`` in the train task):
  a crop that leaves the camera trunk no feature map (``image_size`` or ``crop_size`` too
  small for the encoder), ``down_dims`` too deep for the preset's horizon, and the other
  checks of the policy class's config.
* a generated dataset's ``image_size`` equals the pixel policy's image size (the trainer
  refuses images of another size: "images are (…), the policy needs …").
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated, Any

from cotrainctl.recipe.models import (
    Datasets,
    EvalSection,
    FinetuneSection,
    PolicySection,
    Recipe,
    TrainSection,
)

_POLICY_FIELD = re.compile(r"^policy\.([A-Za-z_]+)")


@dataclass(frozen=True)
class Problem:
    """A combination a task would refuse: the field blamed, its value, what is allowed, and
    the other fields of the rule (whose locations the message names)."""

    path: str
    value: Any
    message: str
    related: tuple[str, ...] = ()

    @property
    def fields(self) -> tuple[str, ...]:
        return (self.path, *self.related)


def cell_problems(datasets: Datasets, policy: PolicySection, train: TrainSection,
                  finetune: FinetuneSection | None, evaluation: EvalSection | None,
                  ) -> list[Problem]:
    """Every cross-field problem of one combination of sections (a cell, or the recipe)."""
    problems: list[Problem] = []
    pixels = policy.observations == "pixels"
    if evaluation is not None and evaluation.video_trials > 0 and not pixels:
        problems.append(Problem(
            "eval.video_trials", evaluation.video_trials,
            f"video trials record camera images, and policy.observations "
            f"'{policy.observations}' renders none; allowed: eval.video_trials 0 with state "
            "observations, or policy.observations 'pixels'", ("policy.observations",)))
    if train.checkpoints > train.steps:
        problems.append(Problem(
            "train.checkpoints", train.checkpoints,
            f"must be <= train.steps ({train.steps}): checkpoints are saved at distinct "
            "steps", ("train.steps",)))
    if finetune is not None and finetune.checkpoints > finetune.steps:
        problems.append(Problem(
            "finetune.checkpoints", finetune.checkpoints,
            f"must be <= finetune.steps ({finetune.steps}): checkpoints are saved at "
            "distinct steps", ("finetune.steps",)))
    problems.extend(_policy_config(policy))
    if pixels:
        size = policy.resolved_image_size()
        for role in ("target", "sim"):
            spec = getattr(datasets, role)
            if spec is not None and spec.path is None and spec.image_size is not None \
                    and spec.image_size != size:
                problems.append(Problem(
                    f"datasets.{role}.image_size", spec.image_size,
                    f"must equal the policy's image size, {size} (policy.image_size, else "
                    f"the '{policy.preset}' preset's): the trainer refuses images of another "
                    "size", ("policy.image_size", "policy.preset")))
    return problems


_CONFIG_CACHE: dict[str, list[Problem]] = {}


def _policy_config(policy: PolicySection) -> list[Problem]:
    """Build the policy class's config as the train task will; its refusal as a problem."""
    key = repr(policy)
    if key not in _CONFIG_CACHE:
        if len(_CONFIG_CACHE) > 256:
            _CONFIG_CACHE.clear()
        _CONFIG_CACHE[key] = _build_config(policy)
    return _CONFIG_CACHE[key]


def _build_config(policy: PolicySection) -> list[Problem]:
    try:
        policy.policy_config(policy.resolved_image_size()
                             if policy.observations == "pixels" else None)
    except (ValueError, TypeError) as error:
        message = str(error)
        found = _POLICY_FIELD.match(message)
        name = found.group(1) if found else ""
        path = f"policy.{name}" if name in PolicySection.model_fields else "policy"
        value = getattr(policy, name) if path != "policy" else None
        if name == "crop_size" and policy.crop_size is None:
            # the crop is derived from the image size: the image size is what to change
            path, value = "policy.image_size", policy.resolved_image_size()
            message += (f" (the crop is 7/8 of the image size, {value}; raise "
                        "policy.image_size, or use encoder 'convnet')")
        return [Problem(path, value, f"the policy class '{policy.policy_class}' refuses this "
                        f"configuration: {message}", ("policy.preset",))]
    return []


def recipe_problems(recipe: Recipe, swept: set[str]) -> list[Problem]:
    """The problems of the recipe as written, leaving out those that involve a swept field
    (``swept``: canonical axis paths): the grid expansion judges those cell by cell."""
    found = cell_problems(recipe.datasets, recipe.policy, recipe.train, recipe.finetune,
                          recipe.eval)
    return [p for p in found if not any(_swept(f, swept) for f in p.fields)]


def _swept(path: str, swept: set[str]) -> bool:
    return any(path == axis or path.startswith(axis + ".") or axis.startswith(path + ".")
               for axis in swept)


def describe(problem: Problem, where: str, axis: tuple[str, str, Any] | None = None,
             locate: Any = None) -> str:
    """One error line: ``where: field: message, got value``; with ``axis`` (the sweep
    location, the axis path and its value in the cell) the axis is blamed, as the grid's
    section errors are. ``locate`` (a ``SourceMap.where``) adds the related fields' places."""
    places = ""
    if locate is not None:
        shown = [f"{f} at {locate(f)}" for f in problem.related[:1]
                 if axis is None or not (f == axis[1] or f.startswith(axis[1] + "."))]
        places = f" ({'; '.join(shown)})" if shown else ""
    if axis is not None:
        loc, path, value = axis
        return f"{where}: {loc}: {path}={value!r}: {problem.path}: {problem.message}{places}"
    return f"{where}: {problem.path}: {problem.message}{places}, got {problem.value!r}"


def sweep_name_problem(name: str) -> str | None:
    """Why ``name`` is not a name a recipe may give its sweep (None when it is): the recipe's
    own ``name`` field decides (``sweep restore`` checks an archive's sweep with it)."""
    from pydantic import TypeAdapter, ValidationError

    from cotrainctl.recipe.models import Recipe

    try:
        TypeAdapter(Annotated[str, Recipe.model_fields["name"]]).validate_python(name)
    except ValidationError as exc:
        return f"{name!r} is not a sweep name: {exc.errors()[0]['msg']}"
    return None
