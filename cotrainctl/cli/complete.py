"""Shell completion of values: sweep names, task ids, recipe files and recipe fields.

``cotrainctl --install-completion`` installs a shell hook that runs the program on every Tab,
so what runs here must be quick: the store's sweeps and tasks come from
:mod:`cotrainctl.store.completion` (the standard library's ``sqlite3``, read-only), nothing
heavy is imported, and any problem (no store, a database server URL, a locked or damaged
file) gives no completions rather than an error.

Which parameter completes what is decided by its name (:data:`SWEEP_PARAMETERS`,
:data:`TASK_ARGUMENTS`, …); :func:`add_value_completion` gives every matching parameter of
every command its completion when the app is built, so command modules declare nothing.
"""

from __future__ import annotations

import functools
import inspect
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, get_args, get_origin

import typer

#: parameters (arguments and options) that name a sweep
SWEEP_PARAMETERS = {"sweep", "resume", "compare"}
#: arguments of the ``sweep`` group's commands that name a sweep
SWEEP_GROUP_ARGUMENTS = {"name"}
#: arguments that take a task id (or a unique prefix): name → the output (``TaskKind.produces``)
#: of the kinds offered (None: all)
TASK_ARGUMENTS: dict[str, str | None] = {
    "task": None,
    "policy": "policy",
    "source": "dataset",
}
#: arguments that take a recipe file
RECIPE_ARGUMENTS = {"recipe"}
#: arguments that take recipe overrides (FIELD=VALUE; for validate also more recipe files)
OVERRIDE_ARGUMENTS = {"overrides"}


def _store_of(ctx: Any) -> str | None:
    """The ``--store`` given on the command line being completed (if it came before)."""
    while ctx is not None:
        value = (getattr(ctx, "params", None) or {}).get("store")
        if value is not None:
            return str(value)
        ctx = getattr(ctx, "parent", None)
    return None


# -- files and fields ---------------------------------------------------------------------------
def recipe_files(incomplete: str) -> list[str]:
    """``*.yaml``/``*.yml`` files and folders (with a trailing ``/``) that start with
    ``incomplete``."""
    folder, _, stem = incomplete.rpartition("/")
    base = Path(folder + "/" if folder or incomplete.startswith("/") else ".")
    try:
        entries = sorted(os.scandir(base), key=lambda e: e.name)
    except OSError:
        return []
    found = []
    for entry in entries:
        if not entry.name.startswith(stem) or (entry.name.startswith(".")
                                                and not stem.startswith(".")):
            continue
        shown = f"{folder}/{entry.name}" if folder or incomplete.startswith("/") else entry.name
        try:
            if entry.is_dir():
                found.append(shown + "/")
            elif entry.name.endswith((".yaml", ".yml")):
                found.append(shown)
        except OSError:
            continue
    return found


def _model_fields(model: Any, prefix: str = "") -> Iterator[tuple[str, str]]:
    from pydantic import BaseModel

    for name, info in model.model_fields.items():
        path = f"{prefix}{info.alias or name}"
        nested = [t for t in (info.annotation, *get_args(info.annotation))
                  if isinstance(t, type) and issubclass(t, BaseModel)]
        if nested and get_origin(info.annotation) not in (list, dict):
            yield from _model_fields(nested[0], path + ".")
        else:
            yield path, (info.description or "").split(". ")[0]


@functools.lru_cache(maxsize=1)
def recipe_fields() -> tuple[tuple[str, str], ...]:
    """(dotted field, its description) of every recipe field an override can set."""
    from cotrainctl.recipe.models import Recipe

    return tuple(_model_fields(Recipe))


def override_choices(incomplete: str) -> list[tuple[str, str]]:
    """``FIELD=`` for the recipe fields that start with ``incomplete`` (nothing once the
    value is being typed)."""
    if "=" in incomplete:
        return []
    try:
        fields = recipe_fields()
    except Exception:  # a broken plugin or install: no completions rather than a traceback
        return []
    return [(f"{path}=", help_text) for path, help_text in fields if path.startswith(incomplete)]


# -- the completion callbacks -------------------------------------------------------------------
def complete_sweep(ctx: typer.Context, incomplete: str) -> list[str]:
    from cotrainctl.store.completion import sweep_names

    return sweep_names(_store_of(ctx), incomplete)


def _complete_tasks(output: str | None, paths: bool) -> Callable[..., Any]:
    def complete(ctx: typer.Context, incomplete: str) -> list[Any]:
        if paths and (incomplete.startswith((".", "/", "~")) or "/" in incomplete):
            return []  # a folder is being typed: leave it to the shell
        kinds = None
        if output is not None:
            from cotrainctl.tasks.registry import kinds_producing

            kinds = tuple(sorted(kinds_producing(output)))
        from cotrainctl.store.completion import task_choices

        return task_choices(_store_of(ctx), incomplete, kinds)

    return complete


def complete_recipe(incomplete: str) -> list[str]:
    return recipe_files(incomplete)


def complete_overrides(ctx: typer.Context, incomplete: str) -> list[Any]:
    choices: list[Any] = list(override_choices(incomplete))
    if ctx.info_name == "validate" and "=" not in incomplete:
        choices += recipe_files(incomplete)  # validate takes more recipe files there too
    return choices


def completion_for(command: str, group: str | None, parameter: str,
                   info: Any) -> Callable[..., Any] | None:
    """The completion callback of a command's parameter, or None (left as it is)."""
    argument = isinstance(info, typer.models.ArgumentInfo)
    if parameter in SWEEP_PARAMETERS or (group == "sweep" and argument
                                         and parameter in SWEEP_GROUP_ARGUMENTS):
        return complete_sweep
    if not argument:
        return None
    if parameter in TASK_ARGUMENTS:
        return _complete_tasks(TASK_ARGUMENTS[parameter], paths=parameter != "task")
    if parameter in RECIPE_ARGUMENTS:
        return complete_recipe
    if parameter in OVERRIDE_ARGUMENTS:
        return complete_overrides
    return None


# -- attaching them -----------------------------------------------------------------------------
def add_value_completion(app: Any, group: str | None = None) -> None:
    """Give the parameters of every command of ``app`` (and of its groups) that name a sweep,
    a task, a recipe file or recipe overrides their completion (:func:`completion_for`)."""
    for info in app.registered_commands:
        if info.callback is not None:
            name = info.name or info.callback.__name__.replace("_", "-")
            info.callback = _with_completion(info.callback, name, group)
    for sub in app.registered_groups:
        if sub.typer_instance is not None:
            add_value_completion(sub.typer_instance, sub.name)


def _with_completion(command: Any, name: str, group: str | None) -> Any:
    """``command`` with completion callbacks in its parameters' typer annotations."""
    from copy import copy

    signature = inspect.signature(command, eval_str=True)
    parameters, changed = [], False
    for parameter in signature.parameters.values():
        annotation = parameter.annotation
        if get_origin(annotation) is Annotated:
            base, *extras = get_args(annotation)
            infos = [e for e in extras if isinstance(e, typer.models.ParameterInfo)]
            callback = completion_for(name, group, parameter.name, infos[0]) if infos else None
            if callback is not None and getattr(infos[0], "autocompletion", None) is None:
                info = copy(infos[0])  # annotations such as StoreOpt are shared: never edit
                info.autocompletion = callback
                extras = [info if e is infos[0] else e for e in extras]
                parameter = parameter.replace(annotation=Annotated[(base, *extras)])  # type: ignore[valid-type]
                changed = True
        parameters.append(parameter)
    if not changed:
        return command

    @functools.wraps(command)
    def with_completion(*args: Any, **kwargs: Any) -> Any:
        return command(*args, **kwargs)

    with_completion.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
    with_completion.__annotations__ = {p.name: p.annotation for p in parameters
                                       if p.annotation is not inspect.Parameter.empty}
    return with_completion
