"""The Recipe section: the recipe the sweep ran, as recorded."""

from __future__ import annotations

import yaml

from cotrainctl.analysis.results import SweepResults
from cotrainctl.report.section import Section


def recipe_section(results: SweepResults) -> Section:
    """The recipe the sweep ran, for reference.

    The store records the recipe file as written (``{"text": ..., "path": ...}``): the text is
    shown verbatim, comments included. A recipe given as a plain mapping is dumped as YAML in
    its own key order.
    """
    section = Section(id="recipe", title="Recipe")
    recipe = results.recipe or {}
    if "text" in recipe:
        text, path = recipe.get("text"), recipe.get("path")
        if isinstance(text, str) and text.strip():
            if path:
                section.text.append(f"`{path}` as recorded with the sweep:")
            section.code = text
        else:
            section.missing.append(
                "the recipe text was not recorded with the sweep"
                + (f" (it was read from `{path}`)" if path else "")
            )
        return section
    if not recipe:
        return section.lacking("the recipe was not recorded with the sweep")
    section.code = yaml.safe_dump(recipe, sort_keys=False, allow_unicode=True)
    return section
