"""Load recipes from YAML with errors that name ``file:line``, the field, the value, what is allowed."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from cotrainctl.errors import RecipeError
from cotrainctl.recipe.models import Recipe


@dataclass
class SourceMap:
    """Where each dotted path of a YAML document was written."""

    file: str
    lines: dict[str, int] = field(default_factory=dict)

    def where(self, path: str) -> str:
        probe = path
        while probe:
            if probe in self.lines:
                return f"{self.file}:{self.lines[probe]}"
            probe = probe.rpartition(".")[0]
        return f"{self.file}:1"


@dataclass(frozen=True)
class LoadedRecipe:
    recipe: Recipe
    source: SourceMap
    text: str
    raw: dict[str, Any]


def _node_to_python(node: yaml.Node, path: str, lines: dict[str, int]) -> Any:
    lines.setdefault(path, node.start_mark.line + 1) if path else None
    if isinstance(node, yaml.MappingNode):
        result: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            key = yaml.safe_load(yaml.serialize(key_node))
            child = f"{path}.{key}" if path else str(key)
            lines[child] = key_node.start_mark.line + 1
            result[key] = _node_to_python(value_node, child, lines)
        return result
    if isinstance(node, yaml.SequenceNode):
        items = []
        for i, item in enumerate(node.value):
            child = f"{path}.{i}"
            lines[child] = item.start_mark.line + 1
            items.append(_node_to_python(item, child, lines))
        return items
    return yaml.safe_load(yaml.serialize(node))


def parse_yaml(text: str, file: str) -> tuple[dict[str, Any], SourceMap]:
    """Parse YAML into plain data plus a map from dotted paths to line numbers."""
    source = SourceMap(file)
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else 1
        problem = getattr(exc, "problem", None) or str(exc)
        raise RecipeError([f"{file}:{line}: invalid YAML: {problem}"]) from None
    if node is None:
        raise RecipeError([f"{file}:1: the recipe is empty; it needs at least 'name' and "
                           "'datasets'"])
    data = _node_to_python(node, "", source.lines)
    if not isinstance(data, dict):
        raise RecipeError([f"{file}:1: a recipe is a mapping of sections "
                           f"(name, datasets, …), got {type(data).__name__}"])
    return data, source


def _allowed_fields(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    """The field names allowed at the parent of ``loc`` (for 'unknown field' messages)."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        fields = getattr(current, "model_fields", None)
        if not fields or part not in fields:
            return []
        annotation = fields[part].annotation
        current = model_in(annotation)
        if current is None:
            return []
    return sorted(getattr(current, "model_fields", {}))


def model_in(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside a field's annotation (``X | None``, ``list[X]``, …), if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = model_in(arg)
        if found is not None:
            return found
    return None


_TYPE_TAGS = {"int", "float", "str", "bool", "none", "dict", "list"}


def _is_union_tag(part: Any) -> bool:
    """Pydantic puts the tried union member ('int', "literal['natural']", …) into error locs."""
    return isinstance(part, str) and (part in _TYPE_TAGS or "[" in part or
                                      part.startswith("constrained-"))


def _describe(error: Any, loc: tuple[Any, ...], model: type[BaseModel]) -> str:
    kind = error["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_fields(model, loc)
        return "unknown field" + (f"; allowed: {', '.join(allowed)}" if allowed else "")
    if kind == "missing":
        return "required field is missing"
    message: str = error["msg"].replace("Input should be", "must be").replace("Value error, ", "")
    if "input" in error and not isinstance(error["input"], dict) and "got " not in message:
        message += f", got {error['input']!r}"
    return message


def format_validation_error(exc: ValidationError, source: SourceMap,
                            model: type[BaseModel] = Recipe) -> list[str]:
    """One line per problem: ``file:line: dotted.field: message, got value``."""
    problems: list[str] = []
    seen: set[str] = set()
    for error in exc.errors():
        loc = tuple(p for p in error["loc"] if not _is_union_tag(p))
        dotted = ".".join(str(p) for p in loc)
        if dotted in seen:  # a union reports once per member; the first says enough
            continue
        seen.add(dotted)
        problems.append(f"{source.where(dotted)}: {dotted or '(recipe)'}: "
                        f"{_describe(error, loc, model)}")
    return problems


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
        text = path.read_text()
    except FileNotFoundError:
        raise RecipeError([f"{file}: no such recipe file"]) from None
    except OSError as exc:
        raise RecipeError([f"{file}: cannot read: {exc.strerror}"]) from None
    return load_recipe_text(text, file, overrides)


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
    from cotrainctl.recipe.grid import check_axes

    check_axes(recipe, source)
    return LoadedRecipe(recipe=recipe, source=source, text=text, raw=data)
