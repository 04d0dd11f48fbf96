"""Expand a recipe's sweep into cells: cartesian axes, zipped groups, conditionals, symbols.

Axes come from three places:

* a list in ``datasets.target.demos`` / ``datasets.sim.demos``;
* keys under ``sweep``: a dotted recipe path (``datasets.sim.shifts.color_mean``) or an alias
  (``alpha``, ``seed``, ``target_demos``, ``sim_demos``, ``strategy``, ``cfg_weight``,
  ``loss_weight``), each with a list of values;
* ``sweep.zip``: groups that vary together — columns ``{axis: [values]}`` of equal length, or
  rows ``[{axis: value, …}, …]`` (one cell per row; e.g. one distribution shift at a time).

``sweep.only_if`` keeps an axis value only in matching cells, e.g. α = 0.1 only where
|D_T| = 10; several conditions on the same value are alternatives (any one suffices). The symbol ``natural`` for α resolves per cell to |D_T| / (|D_T| + |D_S|).
"""

from __future__ import annotations

import copy
import itertools
import math
import os
from collections.abc import Iterator
from typing import Any

from pydantic import BaseModel, ValidationError

from cotrainctl.domains import natural_alpha
from cotrainctl.errors import RecipeError, UsageError
from cotrainctl.recipe.checks import Problem, cell_problems, describe
from cotrainctl.recipe.models import (
    AlphaSearch,
    AnalysisSection,
    CellConfig,
    Datasets,
    EvalSection,
    FinetuneSection,
    PolicySection,
    Recipe,
    TrainSection,
)
from cotrainctl.recipe.source import SourceMap, format_validation_error, model_in

ALIASES: dict[str, str] = {
    "alpha": "train.alpha",
    "seed": "train.seed",
    "target_demos": "datasets.target.demos",
    "sim_demos": "datasets.sim.demos",
    "strategy": "policy.strategy",
    "cfg_weight": "eval.cfg_weight",
    "loss_weight": "policy.loss_weight",
    # recipes write the policy class as ``class`` (a Python keyword: the field is policy_class)
    "policy.class": "policy.policy_class",
    "policy_class": "policy.policy_class",
}
SECTIONS: dict[str, type[BaseModel]] = {
    "datasets": Datasets,
    "policy": PolicySection,
    "train": TrainSection,
    "finetune": FinetuneSection,
    "eval": EvalSection,
    "analysis": AnalysisSection,
}
#: fields whose values are free-form mappings: any sub-key may be swept
_FREE_MAPPINGS = ("shifts",)
#: the most cells a grid may have (the product of its axis lengths, counted before expansion:
#: every cell is a validated object in memory, and a 3·10⁶-cell grid ran out of it); the
#: environment variable :data:`MAX_CELLS_ENV` raises or lowers it
MAX_CELLS = 100_000
MAX_CELLS_ENV = "COTRAINCTL_MAX_CELLS"


def canonical_axis(name: str) -> str:
    return ALIASES.get(name, name)


def _check_path(path: str) -> str | None:
    """None if ``path`` names a sweepable recipe field, else what is wrong."""
    parts = path.split(".")
    if parts[0] not in SECTIONS:
        return f"'{parts[0]}' is not a sweepable section; sweep over {', '.join(SECTIONS)}"
    model: Any = SECTIONS[parts[0]]
    for i, part in enumerate(parts[1:], start=1):
        if parts[i - 1] in _FREE_MAPPINGS:
            return None if i == len(parts) - 1 else f"'{path}' goes below a shift value"
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            allowed = ", ".join(sorted(fields)) if fields else "none"
            return f"'{part}' is not a field of '{'.'.join(parts[:i])}' (fields: {allowed})"
        model = model_in(fields[part].annotation)
    return None


def _group_rows(group: Any) -> tuple[list[dict[str, Any]], str | None]:
    """A zip group as rows of {canonical axis: value}; or what is wrong with it."""
    if isinstance(group, list):
        if not group or not all(isinstance(row, dict) and row for row in group):
            return [], "a list of rows needs at least one row, each a non-empty mapping"
        return [{canonical_axis(k): v for k, v in row.items()} for row in group], None
    columns = {canonical_axis(k): v for k, v in group.items()}
    lengths = {k: len(v) if isinstance(v, list) else -1 for k, v in columns.items()}
    if not columns or -1 in lengths.values() or len(set(lengths.values())) != 1:
        return [], f"zipped axes need lists of equal length, got {lengths}"
    n = next(iter(lengths.values()))
    return [{k: v[i] for k, v in columns.items()} for i in range(n)], None


def collect_axes(recipe: Recipe, source: SourceMap,
                 ) -> tuple[dict[str, list[Any]], list[list[dict[str, Any]]]]:
    """The recipe's independent axes and zipped groups, keyed by canonical dotted path."""
    problems: list[str] = []
    axes: dict[str, list[Any]] = {}
    where: dict[str, str] = {}
    for role in ("target", "sim"):
        spec = getattr(recipe.datasets, role)
        if spec is not None and isinstance(spec.demos, list):
            axes[f"datasets.{role}.demos"] = list(spec.demos)
            where[f"datasets.{role}.demos"] = f"datasets.{role}.demos"
    for name, values in recipe.sweep.axes().items():
        path = canonical_axis(name)
        loc = f"sweep.{name}"
        if path == "train.alpha" and isinstance(values, dict):
            continue  # an α search, read by alpha_search()
        problem = _check_path(path)
        if problem:
            problems.append(f"{source.where(loc)}: {loc}: {problem}")
            continue
        if not isinstance(values, list) or not values:
            problems.append(f"{source.where(loc)}: {loc}: an axis needs a non-empty list of "
                            f"values, got {values!r}")
            continue
        if path in axes:
            problems.append(f"{source.where(loc)}: {loc}: axis '{path}' is already swept at "
                            f"{where[path]}")
            continue
        axes[path] = values
        where[path] = loc
    groups: list[list[dict[str, Any]]] = []
    for g, group in enumerate(recipe.sweep.zip):
        loc = f"sweep.zip.{g}"
        rows, problem = _group_rows(group)
        if problem:
            problems.append(f"{source.where(loc)}: {loc}: {problem}")
            continue
        for key in sorted({k for row in rows for k in row}):
            problem = _check_path(key)
            if problem:
                problems.append(f"{source.where(loc)}: {loc}.{key}: {problem}")
            elif key in axes:
                problems.append(f"{source.where(loc)}: {loc}.{key}: axis is also swept at "
                                f"{where[key]}")
        groups.append(rows)
    for c, cond in enumerate(recipe.sweep.only_if):
        loc = f"sweep.only_if.{c}"
        known = set(axes) | {k for rows in groups for row in rows for k in row}
        for key in [cond.axis, *cond.when]:
            if canonical_axis(key) not in known:
                problems.append(f"{source.where(loc)}: {loc}: '{key}' is not a swept axis "
                                f"(axes: {', '.join(sorted(known)) or 'none'})")
    if problems:
        raise RecipeError(problems)
    return axes, groups


def alpha_search(recipe: Recipe, source: SourceMap) -> AlphaSearch | None:
    """The recipe's Optuna α search (``sweep.alpha: {search: optuna, trials: N}``), if any."""
    for name, value in recipe.sweep.axes().items():
        if canonical_axis(name) == "train.alpha" and isinstance(value, dict):
            try:
                return AlphaSearch.model_validate(value)
            except ValidationError as exc:
                lines = format_validation_error(exc, SourceMap(source.file), AlphaSearch)
                loc = f"sweep.{name}"
                raise RecipeError([f"{source.where(loc)}: {loc}." + line.split(": ", 1)[1]
                                   for line in lines]) from None
    return None


def env_limit(name: str, default: int) -> int:
    """A size cap: the positive integer in the environment variable ``name``, else ``default``.

    Raises:
        UsageError: a value that is not a positive integer (``_`` separators allowed).
    """
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise UsageError(f"{name}={text!r}: must be a positive whole number (the default is "
                         f"{default:,})")
    return value


def max_cells() -> int:
    """The cap on a grid's cells: ``$COTRAINCTL_MAX_CELLS``, else :data:`MAX_CELLS`."""
    return env_limit(MAX_CELLS_ENV, MAX_CELLS)


def grid_size(axes: dict[str, list[Any]], groups: list[list[dict[str, Any]]]) -> int:
    """The cells of a grid before ``only_if`` drops any: the product of the axis lengths and
    zip group lengths (exact integer arithmetic, so 10¹² cells cost nothing to count)."""
    return math.prod(len(values) for values in axes.values()) * math.prod(map(len, groups))


def check_size(axes: dict[str, list[Any]], groups: list[list[dict[str, Any]]],
               source: SourceMap, only_if: bool = False) -> int:
    """The grid's size (:func:`grid_size`); :class:`RecipeError` at the ``sweep`` section if
    it exceeds :func:`max_cells`, before any cell is made."""
    cells, cap = grid_size(axes, groups), max_cells()
    if cells > cap:
        sizes = [f"{path} {len(values)}" for path, values in axes.items()]
        sizes += [f"sweep.zip.{g} {len(rows)}" for g, rows in enumerate(groups)]
        loc = "sweep" if "sweep" in source.lines or not axes else next(iter(axes))
        before = ", before only_if" if only_if else ""
        raise RecipeError([
            f"{source.where(loc)}: {loc}: the grid has {cells:,} cells "
            f"({' × '.join(sizes)}{before}), more than the cap of {cap:,} cells; sweep fewer values "
            f"or split the study into several recipes, or raise the cap with the environment "
            f"variable {MAX_CELLS_ENV}=N, N ≥ {cells} (every cell is held in memory)"])
    return cells


def check_axes(recipe: Recipe, source: SourceMap) -> None:
    """Raise :class:`RecipeError` if the sweep is malformed (cheap; no expansion)."""
    collect_axes(recipe, source)
    alpha_search(recipe, source)


def _combinations(axes: dict[str, list[Any]], groups: list[list[dict[str, Any]]],
                  ) -> Iterator[dict[str, Any]]:
    names = list(axes)
    for values in itertools.product(*(axes[n] for n in names), *groups):
        combo = dict(zip(names, values[: len(names)], strict=True))
        for row in values[len(names):]:
            combo.update(row)
        yield combo


def _keep(combo: dict[str, Any], recipe: Recipe) -> bool:
    """A conditioned (axis, value) stays in a cell if any of its conditions matches it."""
    verdicts: dict[tuple[str, str], bool] = {}
    for cond in recipe.sweep.only_if:
        if not _same(combo.get(canonical_axis(cond.axis)), cond.value):
            continue
        matches = all(any(_same(combo.get(canonical_axis(key)), a) for a in allowed)
                      for key, allowed in cond.when.items())
        key = (canonical_axis(cond.axis), repr(cond.value))
        verdicts[key] = verdicts.get(key, False) or matches
    return all(verdicts.values())


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(float(a) - float(b)) < 1e-12
    return a == b


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = data
    for part in parts[:-1]:
        if node.get(part) is None:
            node[part] = {}
        node = node[part]
    node[parts[-1]] = value


def alpha_label(value: Any) -> str:
    if value == "natural":
        return "natural"
    return f"{float(value):g}"


class _SectionCache:
    """Validates each distinct section override once (a 100k-cell grid has few distinct ones)."""

    def __init__(self, recipe: Recipe, source: SourceMap, axis_locs: dict[str, str]) -> None:
        self.base = {name: recipe.model_dump(mode="python")[name] for name in SECTIONS}
        self.recipe = recipe
        self.source = source
        self.axis_locs = axis_locs
        self.cache: dict[tuple[str, str], Any] = {}

    def get(self, section: str, overrides: list[tuple[str, Any]]) -> Any:
        if not overrides:
            return getattr(self.recipe, section)
        key = (section, repr(overrides))  # values are plain YAML data: repr is exact
        if key not in self.cache:
            data = copy.deepcopy(self.base[section]) or {}
            for path, value in overrides:
                _set(data, path, value)
            try:
                self.cache[key] = SECTIONS[section].model_validate(data)
            except ValidationError as exc:
                raise RecipeError(self._problems(exc, section, overrides)) from None
        return self.cache[key]

    def _problems(self, exc: ValidationError, section: str,
                  overrides: list[tuple[str, Any]]) -> list[str]:
        """Blame the sweep axis that produced the bad value, at the line it was written."""
        full = [(f"{section}.{path}", value) for path, value in overrides]
        problems = []
        for line in format_validation_error(exc, SourceMap(self.source.file), SECTIONS[section]):
            field, _, message = line.split(": ", 1)[1].partition(": ")
            dotted = f"{section}.{field}"
            path, value = next(((p, v) for p, v in full if dotted.startswith(p)), full[0])
            loc = self.axis_locs.get(path, path)
            problems.append(f"{self.source.where(loc)}: {loc}: {path}={value!r}: {message}")
        return problems


def expand(recipe: Recipe, source: SourceMap | None = None) -> list[CellConfig]:
    """All cells of the recipe's grid, in a stable order.

    Raises:
        RecipeError: a malformed sweep, or one of more than :func:`max_cells` cells (counted
            before expansion, :func:`check_size`).
    """
    source = source or SourceMap("<recipe>")
    axes, groups = collect_axes(recipe, source)
    check_size(axes, groups, source, bool(recipe.sweep.only_if))  # before any cell is made
    locs = {canonical_axis(name): f"sweep.{name}" for name in recipe.sweep.axes()}
    locs |= {p: f"sweep.zip.{i}" for i, rows in enumerate(groups) for row in rows for p in row}
    for role in ("target", "sim"):
        locs.setdefault(f"datasets.{role}.demos", f"datasets.{role}.demos")
    sections = _SectionCache(recipe, source, locs)
    search = alpha_search(recipe, source)
    cells: list[CellConfig] = []
    checked: dict[tuple[int, ...], list[Problem]] = {}
    problems: dict[str, None] = {}
    for combo in _combinations(axes, groups):
        if not _keep(combo, recipe):
            continue
        by_section: dict[str, list[tuple[str, Any]]] = {}
        for path, value in combo.items():
            section, _, rest = path.partition(".")
            by_section.setdefault(section, []).append((rest, value))
        parts = {name: sections.get(name, by_section.get(name, [])) for name in SECTIONS}
        # cross-field rules, once per distinct combination of (cached) sections
        key = tuple(id(parts[name]) for name in ("datasets", "policy", "train", "finetune",
                                                 "eval"))
        if key not in checked:
            checked[key] = cell_problems(parts["datasets"], parts["policy"], parts["train"],
                                         parts["finetune"], parts["eval"])
        for problem in checked[key]:
            problems[_locate(problem, combo, locs, source)] = None
        if len(problems) >= MAX_PROBLEMS:
            break
        cells.append(_make_cell(len(cells), parts, combo, source, search))
    if problems:
        raise RecipeError(list(problems)[:MAX_PROBLEMS])
    return cells


#: the most cross-field problems one expansion reports (a grid repeats each one per cell)
MAX_PROBLEMS = 20


def _locate(problem: Problem, combo: dict[str, Any], locs: dict[str, str],
            source: SourceMap) -> str:
    """A cross-field problem of a cell, blaming the sweep axis that set one of its fields
    (at the line the axis was written), else the field itself."""
    for path in problem.fields:
        for axis, value in combo.items():
            if path == axis or path.startswith(axis + ".") or axis.startswith(path + "."):
                loc = locs.get(axis, axis)
                return describe(problem, source.where(loc), (loc, axis, value), source.where)
    return describe(problem, source.where(problem.path), None, source.where)


def _make_cell(index: int, parts: dict[str, Any], combo: dict[str, Any], source: SourceMap,
               search: AlphaSearch | None = None) -> CellConfig:
    datasets: Datasets = parts["datasets"]
    train: TrainSection = parts["train"]
    n_target = datasets.target.demos if isinstance(datasets.target.demos, int) else None
    n_sim = None
    if datasets.sim is not None and isinstance(datasets.sim.demos, int):
        n_sim = datasets.sim.demos
    natural = natural_alpha(n_target, n_sim) if n_target and n_sim else None
    if search is not None:
        if datasets.sim is None or natural is None:
            raise RecipeError([f"{source.where('sweep.alpha')}: sweep.alpha: an α search needs "
                               "datasets.target.demos and datasets.sim.demos as numbers"])
        return CellConfig(
            index=index, datasets=datasets, policy=parts["policy"], train=train,
            finetune=parts["finetune"], eval=parts["eval"], analysis=parts["analysis"],
            axes=combo, alpha_label="optuna", alpha_value=natural, natural_alpha=natural,
            alpha_search=search)
    if datasets.sim is None:
        if train.alpha not in (1.0, "natural"):
            raise RecipeError([f"{source.where('train.alpha')}: train.alpha: must be 1 when the "
                               f"recipe has no sim dataset, got {train.alpha!r}"])
        value = 1.0
    elif train.alpha == "natural":
        if natural is None:
            raise RecipeError([f"{source.where('train.alpha')}: train.alpha: 'natural' needs "
                               "datasets.target.demos and datasets.sim.demos as numbers"])
        value = natural
    else:
        value = float(train.alpha)
    return CellConfig(
        index=index, datasets=datasets, policy=parts["policy"], train=train,
        finetune=parts["finetune"], eval=parts["eval"], analysis=parts["analysis"],
        axes=combo, alpha_label=alpha_label(train.alpha), alpha_value=value,
        natural_alpha=natural)
