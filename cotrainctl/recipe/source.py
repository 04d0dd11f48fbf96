"""Where each field of a recipe was written, and error messages that say so.

:class:`SourceMap` maps the dotted path of every YAML value to its ``file:line``;
:func:`parse_yaml` builds one while it reads a document (with limits on depth and size);
:func:`format_validation_error` turns a pydantic error into ``file:line: field: message, got
value`` lines. The loader, the grid expansion, the reference checks and the runner profiles
all report through it; it imports none of them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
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
        """``file:line`` of ``path`` (or of its nearest parent); ``<command line>`` for a value
        an override set (line 0)."""
        probe = path
        while probe:
            if probe in self.lines:
                line = self.lines[probe]
                return f"{self.file}:{line}" if line > 0 else "<command line>"
            probe = probe.rpartition(".")[0]
        return f"{self.file}:1"


class RecipeLoader(yaml.SafeLoader):
    """PyYAML's safe loader, reading scientific notation as numbers.

    YAML 1.1 (PyYAML) reads a float only with a dot and a signed exponent (``1.0e-3``), so
    ``1e-3`` and ``1.0e3`` were strings; a recipe file and an override (``train.lr=1e-3``,
    ``sweep.alpha=[1e-3, 0.5]``) read them as floats, as YAML 1.2 and Python do.
    """


#: a number in scientific notation that YAML 1.1 would leave a string: digits (an optional
#: dot and fraction, or a leading dot) and an exponent with or without its sign
SCIENTIFIC = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9][0-9_]*)[eE][-+]?[0-9]+$")
RecipeLoader.add_implicit_resolver("tag:yaml.org,2002:float", SCIENTIFIC,
                                   list("-+0123456789."))


#: limits that keep a hostile document from costing more than a moment (a real recipe is far
#: below each): nesting depth, and YAML nodes after alias expansion ("billion laughs")
MAX_DEPTH = 64
MAX_NODES = 20_000


class _Walker:
    """Turns a composed YAML node tree into plain data and records each dotted path's line.

    Scalars are built by PyYAML's safe constructor directly from their resolved tags (no
    re-serialization per node). Aliases are expanded like any node but count against
    ``MAX_NODES``; keys must be scalars; a recursive alias is refused.
    """

    def __init__(self, file: str, lines: dict[str, int]) -> None:
        self.file = file
        self.lines = lines
        self.nodes = 0
        self.constructor = yaml.constructor.SafeConstructor()

    def fail(self, node: yaml.Node, message: str) -> RecipeError:
        return RecipeError([f"{self.file}:{node.start_mark.line + 1}: {message}"])

    def scalar(self, node: yaml.Node) -> Any:
        try:
            return self.constructor.construct_object(node, deep=True)
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc)
            raise self.fail(node, f"invalid value: {problem}") from None

    def walk(self, node: yaml.Node, path: str, depth: int = 0, active: tuple[int, ...] = ()
             ) -> Any:
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise self.fail(node, f"the document expands to more than {MAX_NODES:,} values "
                            "(aliases repeated inside aliases?); a recipe is far smaller")
        if depth > MAX_DEPTH:
            raise self.fail(node, f"nested deeper than {MAX_DEPTH} levels")
        if path:
            self.lines.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, yaml.ScalarNode):
            return self.scalar(node)
        if id(node) in active:
            raise self.fail(node, "a recursive alias (a node that contains itself)")
        inside = (*active, id(node))
        if isinstance(node, yaml.MappingNode):
            result: dict[Any, Any] = {}
            for key_node, value_node in node.value:
                if not isinstance(key_node, yaml.ScalarNode):
                    raise self.fail(key_node, "a key must be a plain name, got a "
                                    f"{'list' if isinstance(key_node, yaml.SequenceNode) else 'mapping'}")
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise self.fail(key_node, "merge keys ('<<') are not supported in recipes")
                key = self.scalar(key_node)
                child = f"{path}.{key}" if path else str(key)
                self.lines[child] = key_node.start_mark.line + 1
                result[key] = self.walk(value_node, child, depth + 1, inside)
            return result
        items = []
        for i, item in enumerate(node.value):
            child = f"{path}.{i}"
            self.lines[child] = item.start_mark.line + 1
            items.append(self.walk(item, child, depth + 1, inside))
        return items


def _check_depth(text: str, file: str) -> None:
    """Refuse deep nesting before composing (PyYAML's composer recurses per level)."""
    depth = 0
    for event in yaml.parse(text, Loader=RecipeLoader):
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth > MAX_DEPTH:
                raise RecipeError([f"{file}:{event.start_mark.line + 1}: nested deeper than "
                                   f"{MAX_DEPTH} levels"])
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1


def decode_text(data: bytes, file: str) -> str:
    """The text of a YAML file, or a located error for a file that is not UTF-8 text."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise RecipeError([f"{file}:{line}: not UTF-8 text (byte 0x{data[exc.start]:02x} at "
                           f"offset {exc.start}); a recipe is a YAML text file"]) from None
    if "\x00" in text:
        line = text[:text.index("\x00")].count("\n") + 1
        raise RecipeError([f"{file}:{line}: a NUL byte: this is a binary file, not a YAML "
                           "recipe"])
    return text


def parse_yaml(text: str, file: str) -> tuple[dict[str, Any], SourceMap]:
    """Parse YAML into plain data plus a map from dotted paths to line numbers."""
    source = SourceMap(file)
    try:
        _check_depth(text, file)
        node = yaml.compose(text, Loader=RecipeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else 1
        problem = getattr(exc, "problem", None) or str(exc)
        raise RecipeError([f"{file}:{line}: invalid YAML: {problem}"]) from None
    if node is None:
        raise RecipeError([f"{file}:1: the recipe is empty; it needs at least 'name' and "
                           "'datasets'"])
    data = _Walker(file, source.lines).walk(node, "")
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
