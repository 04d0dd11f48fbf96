"""Load recipes from YAML with errors that name ``file:line``, the field, the value, what is allowed."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from cotrainctl.errors import RecipeError
from cotrainctl.recipe.grid import check_axes
from cotrainctl.recipe.models import Recipe
from cotrainctl.recipe.source import (  # noqa: F401  (re-exported: the loader's error API)
    MAX_DEPTH,
    MAX_NODES,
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


def apply_overrides(data: dict[str, Any], overrides: list[str], source: SourceMap,
                    ) -> dict[str, Any]:
    """Apply ``dotted.path=value`` overrides (values parsed as YAML) to a copy of ``data``."""
    result = copy.deepcopy(data)
    problems = []
    for i, item in enumerate(overrides):
        where = f"<command line>:{i + 1}"
        path, sep, text = item.partition("=")
        if not sep or not path:
            problems.append(f"{where}: override '{item}' must look like dotted.field=value")
            continue
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = text
        node = result
        parts = path.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                problems.append(f"{where}: {path}: '{part}' is not a section")
                break
            node = child
        else:
            node[parts[-1]] = value
            source.lines[path] = -1
    if problems:
        raise RecipeError(problems)
    return result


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
        for key, line in list(source.lines.items()):
            if line == -1:
                source.lines[key] = 0
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as exc:
        problems = format_validation_error(exc, source)
        raise RecipeError([p.replace(f"{file}:0:", "<command line>:") for p in problems]) from None
    check_axes(recipe, source)
    return LoadedRecipe(recipe=recipe, source=source, text=text, raw=data)
