"""Task ids of every shipped recipe stay byte-identical (``shipped_ids.json``).

The golden file holds, per recipe, the SHA-256 of the sorted task ids and the number of tasks.
A change that alters an id changes what the store already holds: bump the kind's version (with
a reason) and regenerate with ``python tests/plan/test_shipped_ids.py --write --force``. A new
recipe is added with ``--write`` (which never rewrites a recipe already recorded).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RECIPES = ROOT / "recipes"
GOLDEN = Path(__file__).with_name("shipped_ids.json")


def recipe_ids(path: Path) -> dict[str, object]:
    """{"tasks": n, "sha256": digest of the sorted ids, "cells": digest of the cells' roles}."""
    from cotrainctl.plan.builder import build_plan
    from cotrainctl.recipe.grid import expand
    from cotrainctl.recipe.loader import load_recipe

    loaded = load_recipe(path.resolve())
    here = os.getcwd()
    os.chdir("/")  # imported datasets' relative paths resolve to one place in every checkout
    try:
        plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    finally:
        os.chdir(here)
    ids = sorted(plan.tasks)
    cells = json.dumps([sorted(c.tasks.items()) for c in plan.cells])
    return {"tasks": len(ids), "sha256": hashlib.sha256("\n".join(ids).encode()).hexdigest(),
            "cells": hashlib.sha256(cells.encode()).hexdigest()}


def shipped() -> list[str]:
    return sorted(str(p.relative_to(RECIPES)) for p in RECIPES.rglob("*.yaml"))


def recorded() -> dict[str, dict[str, object]]:
    return json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}


def test_every_recorded_recipe_is_still_shipped() -> None:
    assert recorded(), f"{GOLDEN} is missing"
    assert set(recorded()) <= set(shipped())


@pytest.mark.parametrize("name", sorted(recorded()))
def test_shipped_recipe_ids_are_unchanged(name: str) -> None:
    assert recipe_ids(RECIPES / name) == recorded()[name]


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    if "--write" in sys.argv:
        known = {} if "--force" in sys.argv or not GOLDEN.exists() else recorded()
        found = {n: known.get(n) or recipe_ids(RECIPES / n) for n in shipped()}
        GOLDEN.write_text(json.dumps(found, indent=1, sort_keys=True) + "\n")
