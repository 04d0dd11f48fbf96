"""The task kinds, by name: one :class:`~cotrainctl.registry.Registry` (group
``cotrainctl.task_kinds``).

Shipped kinds are listed as ``module:Class`` strings and imported on first use, so that
``cotrainctl validate`` and ``--help`` never import torch or Drake. Extra kinds come from
installed packages (the entry-point group, e.g. ``my_kind = "my_package.kind:MyTask"``) or
from the modules named in ``$COTRAINCTL_PLUGINS``, which call :func:`register` when imported
(tests register their own kinds so). An entry is a :class:`TaskKind` subclass; the registry
holds one instance per name.

What a kind's outputs are is declared by the kind (``TaskKind.produces``);
:func:`kinds_producing` lists the kinds of one output (policies, evaluations, datasets), so
the store's lifecycle, export, ``record``, results and the dashboard learn a new kind from its
registration alone.
"""

from __future__ import annotations

import importlib
import os
from importlib import metadata
from typing import Any, cast

from cotrainctl.errors import UsageError
from cotrainctl.registry import Registry, load_path
from cotrainctl.tasks.base import OUTPUTS, TaskKind

SHIPPED_KINDS: dict[str, str] = {
    "datagen": "cotrainctl.tasks.datagen:DatagenTask",
    "render": "cotrainctl.tasks.render:RenderTask",
    "import": "cotrainctl.tasks.import_dataset:ImportTask",
    "dataset": "cotrainctl.tasks.dataset_view:DatasetViewTask",
    "train": "cotrainctl.tasks.train:TrainTask",
    "finetune": "cotrainctl.tasks.train:FinetuneTask",
    "eval": "cotrainctl.tasks.eval:EvalTask",
    "probe": "cotrainctl.tasks.analysis:ProbeTask",
    "knn": "cotrainctl.tasks.analysis:KnnTask",
    "alpha_ask": "cotrainctl.tasks.alpha_search:AlphaAskTask",
    "alpha_search": "cotrainctl.tasks.alpha_search:AlphaSearchTask",
    "select": "cotrainctl.tasks.gates:SelectTask",
    "stop": "cotrainctl.tasks.gates:StopTask",
}
#: comma-separated modules imported before kinds are looked up; they call :func:`register`
PLUGINS_ENV = "COTRAINCTL_PLUGINS"


def _instance(entry: object) -> TaskKind:
    """A registered entry (a kind class, or already an instance) as the kind instance."""
    if isinstance(entry, TaskKind):
        return entry
    if isinstance(entry, type) and issubclass(entry, TaskKind):
        return entry()
    raise TypeError(f"a task kind entry must be a TaskKind subclass, got {entry!r}")


KINDS: Registry[TaskKind] = Registry("task kind", "cotrainctl.task_kinds",
                                     builtins=dict(SHIPPED_KINDS), adapt=_instance)
_plugins_loaded = False


def load_plugins() -> None:
    """Import the modules named in ``$COTRAINCTL_PLUGINS`` (extra task kinds), once."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for module in filter(None, (m.strip() for m in os.environ.get(PLUGINS_ENV, "").split(","))):
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise UsageError(f"{PLUGINS_ENV}: cannot import plugin module '{module}': {exc}") from None


def register(kind: type[TaskKind] | str, name: str | None = None) -> None:
    """Register a kind class (or a ``module:Class`` path, with ``name=``) under its name; a
    name registered again (a test re-importing its kinds) is replaced."""
    if isinstance(kind, str):
        if name is None:
            raise ValueError("register('module:Class') needs name=")
        key = name
    else:
        key = name or kind.name
    KINDS.register(key, cast(Any, kind), replace=True)  # a class: adapted to an instance on use


def installed_kinds() -> list[str]:
    """The kinds this installation provides (shipped and entry points; no
    ``$COTRAINCTL_PLUGINS``): what the recipe schema lists as examples."""
    return sorted({*SHIPPED_KINDS, *(ep.name for ep in metadata.entry_points(group=KINDS.group))})


def known_kinds() -> list[str]:
    """Every kind name: shipped, entry points and ``$COTRAINCTL_PLUGINS``."""
    load_plugins()
    return KINDS.names()


def get_kind(name: str) -> TaskKind:
    """The kind instance for ``name``; a :class:`UsageError` listing the known kinds when the
    name is unknown."""
    if name not in KINDS:
        load_plugins()
    return KINDS.get(name)


def kind_class(name: str) -> type[TaskKind]:
    """The class of kind ``name``. A shipped kind's is read without importing
    ``$COTRAINCTL_PLUGINS``: planning a shipped recipe never needs them."""
    if name in SHIPPED_KINDS and KINDS.source(name) == SHIPPED_KINDS[name]:
        cls = load_path(SHIPPED_KINDS[name])
        assert isinstance(cls, type) and issubclass(cls, TaskKind)
        return cls
    return type(get_kind(name))


def kind_version(name: str) -> int:
    """The version of kind ``name``, part of every task id: the kind class's own ``version``
    (the one place it is written; bump it when the kind's outputs for the same params
    change). Importing the shipped kinds is cheap: their modules import torch and Drake only
    to run."""
    return int(kind_class(name).version)


def kinds_producing(output: str, *, shipped_only: bool = False) -> frozenset[str]:
    """The names of the kinds whose ``produces`` holds ``output`` (one of
    :data:`~cotrainctl.tasks.base.OUTPUTS`): every known kind, or only the shipped ones
    (``shipped_only``: the kinds the planner plans in every cell). Reading a shipped kind's
    class imports its module, which imports torch and Drake only to run."""
    if output not in OUTPUTS:
        raise ValueError(f"unknown output {output!r}; known: {', '.join(OUTPUTS)}")
    names = SHIPPED_KINDS if shipped_only else known_kinds()
    return frozenset(name for name in names if output in kind_class(name).produces)
