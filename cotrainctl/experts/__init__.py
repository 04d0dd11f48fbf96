"""Demonstration generators: the ``planner`` (sim data), the ``teleop`` model of a person
driving the planner's strategy (target data) and the ``operator``, a strategy of its own.

:data:`EXPERTS` is the one list of expert names (entry-point group ``cotrainctl.experts``: an
entry names a class whose instances follow the ``Expert`` protocol of
:mod:`cotrainctl.experts.generate`, built without arguments). Listing them imports no Drake;
the rest of the package is imported on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from cotrainctl.registry import Registry

EXPERTS: Registry[Any] = Registry("expert", "cotrainctl.experts", builtins={
    "planner": "cotrainctl.experts.planner:PlannerExpert",
    "teleop": "cotrainctl.experts.teleop:TeleopExpert",
    "operator": "cotrainctl.experts.operator:OperatorExpert",
})

#: public name → the module that defines it (imported lazily: Drake and numpy load on use)
_LAZY = {
    "generate_episode": "cotrainctl.experts.generate",
    "make_expert": "cotrainctl.experts.generate",
    "run_expert": "cotrainctl.experts.generate",
    "OperatorExpert": "cotrainctl.experts.operator",
    "OperatorStrategySettings": "cotrainctl.experts.operator",
    "PlannerExpert": "cotrainctl.experts.planner",
    "PlannerSettings": "cotrainctl.experts.planner",
    "OperatorSettings": "cotrainctl.experts.teleop",
    "TeleopExpert": "cotrainctl.experts.teleop",
}


def new_expert(name: str) -> Any:
    """A fresh expert called ``name`` (``ValueError`` listing the known names otherwise)."""
    EXPERTS.check(name)
    return EXPERTS.get(name)()


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = ["EXPERTS", "new_expert", *_LAZY]
