"""Optimizer, scheduler and RNG state as plain tensors and JSON (no pickling)."""

from __future__ import annotations

from typing import Any

import torch


def optimizer_state(optimizer: torch.optim.Optimizer
                    ) -> tuple[dict[str, torch.Tensor], list[dict[str, Any]]]:
    """Split an optimizer's state dict into flat tensors (``"<param>.<name>"``) and JSON groups.

    Raises:
        ValueError: when a per-parameter state entry is not a tensor (not JSON/tensor storable).
    """
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    for index, entries in state["state"].items():
        for name, value in entries.items():
            if not torch.is_tensor(value):
                raise ValueError(f"optimizer state {index}.{name} is a {type(value).__name__}, "
                                 "expected a tensor")
            tensors[f"{index}.{name}"] = value.detach().cpu().contiguous().clone()
    groups = [dict(group, betas=list(group["betas"])) if "betas" in group else dict(group)
              for group in state["param_groups"]]
    return tensors, groups


def load_optimizer_state(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor],
                         groups: list[dict[str, Any]]) -> None:
    """Inverse of :func:`optimizer_state`."""
    per_param: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        index, _, name = key.partition(".")
        per_param.setdefault(int(index), {})[name] = value
    restored = [dict(group, betas=tuple(group["betas"])) if "betas" in group else dict(group)
                for group in groups]
    optimizer.load_state_dict({"state": per_param, "param_groups": restored})


def scheduler_state(scheduler: torch.optim.lr_scheduler.LRScheduler) -> dict[str, Any]:
    """The JSON-storable part of an LR scheduler's state (everything but its functions)."""
    return {k: v for k, v in scheduler.state_dict().items()
            if k != "lr_lambdas" and not callable(v)}


def load_scheduler_state(scheduler: torch.optim.lr_scheduler.LRScheduler,
                         state: dict[str, Any]) -> None:
    """Inverse of :func:`scheduler_state`."""
    current = scheduler.state_dict()
    current.update(state)
    scheduler.load_state_dict(current)
