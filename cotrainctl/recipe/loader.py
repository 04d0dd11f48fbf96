"""Load recipes from YAML with errors that name ``file:line``, the field, the value, what is allowed."""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from cotrainctl.errors import RecipeError
from cotrainctl.recipe.checks import describe, recipe_problems
from cotrainctl.recipe.grid import alpha_search, collect_axes
from cotrainctl.recipe.models import Recipe
from cotrainctl.recipe.source import (  # noqa: F401  (re-exported: the loader's error API)
    MAX_DEPTH,
    MAX_NODES,
    RecipeLoader,
    SourceMap,
    decode_text,
    format_validation_error,
    model_in,
    parse_yaml,
)


@dataclass(frozen=True)
class LoadedRecipe:
    recipe: Recipe
    source: SourceMap
    text: str
    raw: dict[str, Any]


#: one key of a dotted override path: a field name, a shift's name, an axis alias
_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
OVERRIDE_FORMS = ("dotted.field=value (set)", "+dotted.field=value (add a key the recipe "
                  "lacks)", "~dotted.field (remove a key: back to its default)")


@dataclass(frozen=True)
class Override:
    """One parsed override: ``op`` is ``set`` (``a.b=v``), ``add`` (``+a.b=v``) or ``remove``
    (``~a.b``); ``value`` is the YAML value (None for ``remove``)."""

    op: str
    path: str
    value: Any
    text: str


def is_override(item: str) -> bool:
    """Whether a command-line word is an override (``a=v``, ``+a=v``, ``~a``) rather than a
    recipe file: it has ``=`` or starts with ``~`` or ``+`` (a file name that does would be
    written ``./~name``)."""
    return "=" in item or item.startswith(("~", "+"))


def parse_value(text: str) -> Any:
    """An override's value with the YAML semantics of a recipe file (scientific notation
    such as ``1e-3`` is a float, in a list too: :class:`~cotrainctl.recipe.source.RecipeLoader`).

    Raises:
        ValueError: a list or mapping that is not valid YAML (``[1, 2``); other text that is
            not valid YAML is kept as a plain string (``note=a: b``).
    """
    try:
        return yaml.load(text, Loader=RecipeLoader)  # noqa: S506  (a safe loader subclass)
    except yaml.YAMLError as exc:
        if text.lstrip().startswith(("[", "{")):
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise ValueError(f"not a valid YAML list or mapping: {problem}") from None
        return text


def parse_override(item: str) -> Override:
    """Parse one override; ``ValueError`` saying what is malformed and the allowed forms."""
    forms = "; ".join(OVERRIDE_FORMS)
    if item.startswith("~"):
        op, rest = "remove", item[1:]
        path, sep, value_text = rest.partition("=")
        if sep:
            raise ValueError(f"'~{path}' removes a key and takes no value (got '={value_text}'); "
                             f"forms: {forms}")
    else:
        op, rest = ("add", item[1:]) if item.startswith("+") else ("set", item)
        path, sep, value_text = rest.partition("=")
        if not sep:
            raise ValueError(f"'{item}' has no value; forms: {forms}")
    if not path:
        raise ValueError(f"'{item}' names no field; forms: {forms}")
    parts = path.split(".")
    if any(not part for part in parts):
        raise ValueError(f"'{path}' has an empty key (a leading, trailing or doubled '.'); "
                         f"forms: {forms}")
    bad = [part for part in parts if not _KEY.match(part)]
    if bad:
        raise ValueError(f"'{path}': key {bad[0]!r} is not a field name (letters, digits, "
                         f"_ and -); forms: {forms}")
    value = None if op == "remove" else parse_value(value_text)
    return Override(op, path, value, item)


def apply_overrides(data: dict[str, Any], overrides: list[str], source: SourceMap,
                    ) -> dict[str, Any]:
    """Apply overrides to a copy of ``data``, in order; values are parsed as YAML.

    ``a.b=v`` sets a field (creating the sections above it), ``+a.b=v`` adds a key the recipe
    lacks (refused when the recipe has it: change it with ``a.b=v``), ``~a.b`` removes one, so
    that the field takes its default (refused when the recipe lacks it). Every field an
    override touched is located at ``<command line>`` (line 0 of ``source``); the model then
    checks the result, so an unknown field is refused with the allowed names.
    """
    result = copy.deepcopy(data)
    problems = []
    for item in overrides:
        try:
            override = parse_override(item)
        except ValueError as exc:
            problems.append(f"<command line>: override {item!r}: {exc}")
            continue
        problem = _apply(result, override, source)
        if problem is not None:
            problems.append(f"<command line>: override {item!r}: {problem}")
    if problems:
        raise RecipeError(problems)
    return result


#: keys of ``sweep`` that are sections, not axes
_SWEEP_SECTIONS = ("zip", "only_if", "adaptive")


def _keys(path: str) -> list[str]:
    """The keys of an override path. A sweep axis is named by a dotted recipe path, so below
    ``sweep`` the rest is one key (``sweep.policy.observations=[pixels, state]``), except in
    the sections ``zip``, ``only_if`` and ``adaptive``."""
    parts = path.split(".")
    if len(parts) > 2 and parts[0] == "sweep" and parts[1] not in _SWEEP_SECTIONS:
        return ["sweep", ".".join(parts[1:])]
    return parts


def _apply(data: dict[str, Any], override: Override, source: SourceMap) -> str | None:
    """Apply one override to ``data``; what is wrong with it, or None."""
    parts = _keys(override.path)
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            if override.op == "remove":
                return f"the recipe has no '{'.'.join(parts[:depth + 1])}' (nothing to remove)"
            child = node[part] = {}
        if not isinstance(child, dict):
            return (f"'{'.'.join(parts[:depth + 1])}' is a {type(child).__name__}, not a "
                    "section with fields")
        node = child
    key, present = parts[-1], parts[-1] in node
    if override.op == "add" and present:
        return (f"the recipe already has '{override.path}' (at {source.where(override.path)}); "
                f"change it with {override.path}=VALUE")
    if override.op == "remove":
        if not present:
            return f"the recipe has no '{override.path}' (nothing to remove)"
        del node[key]
        for dotted in [p for p in source.lines if p.startswith(override.path + ".")]:
            del source.lines[dotted]
    else:
        node[key] = override.value
        for dotted in [p for p in source.lines if p.startswith(override.path + ".")]:
            source.lines[dotted] = 0
    source.lines[override.path] = 0  # '<command line>' (SourceMap.where)
    return None


def load_recipe(path: str | Path, overrides: list[str] | None = None) -> LoadedRecipe:
    """Read, parse and validate a recipe. Raises :class:`RecipeError` listing every problem."""
    path = Path(path)
    file = str(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RecipeError([f"{file}: no such recipe file"]) from None
    except IsADirectoryError:
        raise RecipeError([f"{file}: is a folder; give a recipe YAML file"]) from None
    except OSError as exc:
        raise RecipeError([f"{file}: cannot read: {exc.strerror}"]) from None
    return load_recipe_text(decode_text(data, file), file, overrides)


def load_recipe_text(text: str, file: str = "<recipe>", overrides: list[str] | None = None,
                     ) -> LoadedRecipe:
    data, source = parse_yaml(text, file)
    if overrides:
        data = apply_overrides(data, overrides, source)
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as exc:
        problems = format_validation_error(exc, source)
        raise RecipeError([p.replace(f"{file}:0:", "<command line>:") for p in problems]) from None
    axes, groups = collect_axes(recipe, source)  # as check_axes: a malformed sweep is refused
    alpha_search(recipe, source)
    # cross-field rules of the recipe as written; those of swept fields are judged per cell
    swept = set(axes) | {key for rows in groups for row in rows for key in row}
    found = recipe_problems(recipe, swept)
    if found:
        raise RecipeError([describe(p, source.where(p.path), None, source.where)
                           for p in found])
    return LoadedRecipe(recipe=recipe, source=source, text=text, raw=data)


def report_block(recipe: dict[str, Any]) -> dict[str, Any]:
    """``{"report": {...}}``: the ``report:`` options of a sweep's recipe as it was run (the
    ``text``, ``path`` and ``overrides`` the store recorded, as ``SweepResults.recipe`` holds
    them); empty when there is no text or it no longer loads. A report builder merges it into
    ``SweepResults.recipe``."""
    if not recipe.get("text"):
        return {}
    try:
        loaded = load_recipe_text(recipe["text"], recipe.get("path") or "<recipe>",
                                  list(recipe.get("overrides") or []))
    except RecipeError:
        return {}
    return {"report": loaded.recipe.report.model_dump()}
