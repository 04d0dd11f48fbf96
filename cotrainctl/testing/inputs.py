"""Imported synthetic datasets as the input references a ``train`` task takes (tests, plugins)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cotrainctl.tasks.execute import input_ref
from cotrainctl.testing.datasets import write_synthetic_dataset

#: role → (episodes, seed, domain shift) of the small datasets :func:`training_inputs` writes
ROLES: dict[str, tuple[int, int, float]] = {"target": (2, 0, 0.0), "sim": (2, 1, 0.2),
                                            "test": (1, 2, 0.0)}


def training_inputs(root: Path, image_size: int, length: int = 20) -> dict[str, Any]:
    """``target``, ``sim`` and ``test`` datasets under ``root``, as ``import`` task outputs."""
    refs = {}
    for role, (episodes, seed, shift) in ROLES.items():
        folder = root / role
        folder.mkdir()
        write_synthetic_dataset(folder / "episodes.zarr", episodes, image_size=image_size,
                                seed=seed, domain_shift=shift, length=length)
        refs[role] = input_ref("import", f"{role}-id", folder)
    return refs
