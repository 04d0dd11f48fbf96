"""Planning of ``sweep.adaptive``: training rungs with ``select`` gates, evaluation rounds with
``stop`` gates, all static tasks of the content-hashed graph (docs/adaptive.md).

A *family* is the cells of a sweep that are identical except α (same datasets, policy,
training, evaluation and other axes). Per family and rung r (``AdaptiveSection.rung_steps``):

* one ``train`` task per cotrained α with ``stop_at`` = the rung's step (none at the last
  rung, which is ``train.steps``), inputs the cell's datasets plus ``parent`` (the same α's
  rung r − 1) and ``gate`` (the ``select`` task of rung r − 1);
* one ``select`` task (rungs before the last) over every cotrained α's rung r output.

The baselines α = 0 and α = 1 and the protected α (``sweep.adaptive.protect``; by default the
natural α when the report fits power laws, whose points are the natural-α policies) are never
ranked and always train to the end, so each is one plain ``train`` task — the full grid's task,
with its id and its inputs (with ``train.normalizer: workspace`` or ``sweep`` a baseline gets
only the dataset it samples, and with ``sweep`` every rung also gets the sweep's largest datasets
its normalizer is fitted on, :meth:`PlanBuilder.train_inputs`).

Per cell, the evaluation runs in rounds (``stop.rounds`` scaled to ``eval.trials``; eight
equal rounds by default for ``stop.rule: sequential``): round k is an ``eval`` task with
``upto`` = the round's cumulative trials, inputs ``policy`` (the α's last rung), ``previous``
(round k − 1) and ``gate`` (the ``stop`` task over every α's round k − 1, with the rule's
params: ``threshold``, or ``rule``, ``error`` and ``cap``). The cell's ``train`` and ``eval`` roles name the last rung and the last round, so
the results loader reads one policy and one evaluation per cell as for a plain sweep.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cotrainctl.analysis.adaptive import BASELINES
from cotrainctl.evaluate.pruning import round_boundaries
from cotrainctl.plan.builder import Cell, PlanBuilder, demos_label
from cotrainctl.plan.spec import canonical_json
from cotrainctl.recipe.grid import canonical_axis
from cotrainctl.recipe.models import AdaptiveSection, AdaptiveStop, CellConfig

ALPHA_AXIS = "train.alpha"


def family_key(cell: CellConfig) -> tuple[Any, ...]:
    """What a family's cells share: every axis value but α, and the sections themselves."""
    axes = sorted((canonical_axis(k), canonical_json(v)) for k, v in cell.axes.items()
                  if canonical_axis(k) != ALPHA_AXIS)
    return (tuple(axes), id(cell.datasets), id(cell.policy), id(cell.eval),
            canonical_json({k: v for k, v in cell.train.model_dump().items() if k != "alpha"}))


def families(cells: Sequence[CellConfig]) -> list[list[CellConfig]]:
    """The cells grouped by :func:`family_key`, in the order of their first cell."""
    groups: dict[tuple[Any, ...], list[CellConfig]] = {}
    for cell in cells:
        groups.setdefault(family_key(cell), []).append(cell)
    return list(groups.values())


def plan_adaptive(builder: PlanBuilder, cells: Sequence[CellConfig],
                  section: AdaptiveSection) -> list[Cell]:
    """The cells of an adaptive sweep, in their original order."""
    planned: dict[int, Cell] = {}
    for family in families(cells):
        for cell in _Family(builder, family, section).plan():
            planned[cell.index] = cell
    return [planned[cell.index] for cell in cells]


class _Family:
    """One family's rungs, gates and evaluation rounds."""

    def __init__(self, builder: PlanBuilder, cells: list[CellConfig],
                 section: AdaptiveSection) -> None:
        self.builder, self.cells, self.section = builder, cells, section
        # one policy per distinct α (two labels may resolve to the same value)
        self.alphas: list[float] = sorted({c.alpha_value for c in cells})
        self.first = {a: next(c for c in cells if c.alpha_value == a) for a in self.alphas}

    def inputs(self, cell: CellConfig) -> dict[str, str]:
        """The cell's datasets, as :meth:`PlanBuilder.cell` gives them to ``train``."""
        b, image_size = self.builder, cell.policy.resolved_image_size()
        images = cell.policy.observations == "pixels"
        target, sim = cell.datasets.target, cell.datasets.sim
        inputs = {"test": b.test_set(cell, image_size),
                  "target": b.dataset(target, _demos(target), target.image_size or image_size,
                                      "target", images)}
        if sim is not None:
            inputs["sim"] = b.dataset(sim, _demos(sim), sim.image_size or image_size, "sim",
                                      images)
        return inputs

    def label(self, cell: CellConfig) -> str:
        alpha = f"α={cell.alpha_label}" + (
            f"({cell.alpha_value:.3g})" if cell.alpha_label == "natural" else "")
        sim = cell.datasets.sim
        demos = demos_label(self.builder.train_inputs(cell, self.inputs(cell)),
                            _demos(cell.datasets.target), _demos(sim) if sim is not None else None)
        return f"train {cell.policy.strategy} {alpha} {demos} seed {cell.train.seed}"

    def protected(self) -> list[float]:
        """The α that are not ranked: the baselines and ``sweep.adaptive.protect``."""
        wanted = self.section.protected(self.builder.recipe.report)
        return [a for a in self.alphas if a in BASELINES or a in wanted
                or ("natural" in wanted and any(c.alpha_label == "natural"
                                                for c in self.cells if c.alpha_value == a))]

    def train(self) -> dict[float, str]:
        """Every rung's train tasks and gates; α → its last rung's task."""
        any_cell = self.cells[0]
        rungs = self.section.rung_steps(any_cell.train.steps)
        last: dict[float, str] = {}
        # the baselines and the protected α always train to the end: one plain task each, the
        # full grid's own (same id), so an adaptive sweep next to its full grid trains them once
        protected = self.protected()
        for alpha in protected:
            cell = self.first[alpha]
            last[alpha] = self.builder._add(
                "train", self.builder.train_params(cell),
                self.builder.train_inputs(cell, self.inputs(cell)), self.label(cell))
        ranked = [a for a in self.alphas if a not in protected]
        gate: str | None = None
        for r, stop_at in enumerate(rungs):
            final = r == len(rungs) - 1
            for alpha in ranked:
                cell = self.first[alpha]
                params = {**self.builder.train_params(cell),
                          **({} if final else {"stop_at": stop_at})}
                inputs = {**self.builder.train_inputs(cell, self.inputs(cell)),
                          **({"parent": last[alpha]} if alpha in last else {}),
                          **({"gate": gate} if gate else {})}
                what = "" if final and r == 0 else f" rung {r} (to step {stop_at})"
                last[alpha] = self.builder._add("train", params, inputs, self.label(cell) + what)
            if not final and ranked:
                gate = self.builder._add(
                    "select",
                    {"rung": r, "at_step": stop_at, "signal": self.section.signal,
                     "keep": self.section.keep, "eta": self.section.eta,
                     "margin": self.section.margin},
                    {f"a{i}": last[a] for i, a in enumerate(ranked)},
                    f"select α after rung {r} (step {stop_at}) ← {self.label(any_cell)}")
        return last

    def evaluate(self, policies: dict[float, str]) -> dict[float, str]:
        """Every round's eval tasks and stop gates; α → its last round's eval task."""
        cell = self.cells[0]
        assert cell.eval is not None  # the recipe model refuses sweep.adaptive without eval
        params = self.builder.eval_params(cell, cell.policy.resolved_image_size())
        stop = self.section.stop
        ends = (round_boundaries(params["trials"], stop.round_weights()) if stop
                else [params["trials"]])
        last: dict[float, str] = {}
        gate: str | None = None
        for k, end in enumerate(ends):
            for alpha in self.alphas:
                inputs = {"policy": policies[alpha],
                          **({"previous": last[alpha]} if alpha in last else {}),
                          **({"gate": gate} if gate else {})}
                upto = {} if end == params["trials"] else {"upto": end}
                what = "" if len(ends) == 1 else f" round {k} (to trial {end})"
                last[alpha] = self.builder._add(
                    "eval", {**params, **upto}, inputs,
                    f"eval {params['env']}{what} ← {self.label(self.first[alpha])}")
            if stop is not None and k < len(ends) - 1:
                gate = self.builder._add(
                    "stop", {"round": k, "after_trials": end, **_stop_rule(stop, params),
                             "best_to_cap": stop.best_to_cap, "alphas": list(self.alphas)},
                    {f"a{i}": last[a] for i, a in enumerate(self.alphas)},
                    f"stop α after {end} trials ← {self.label(cell)}")
        return last

    def plan(self) -> list[Cell]:
        policies = self.train()
        evals = self.evaluate(policies)
        planned = []
        for cell in self.cells:
            sim = cell.datasets.sim
            coords = self.builder.coordinates(cell, _demos(cell.datasets.target),
                                              _demos(sim) if sim is not None else None, None)
            planned.append(Cell(cell.index, coords, {"train": policies[cell.alpha_value],
                                                     "eval": evals[cell.alpha_value]}))
        return planned


def _stop_rule(stop: AdaptiveStop, params: dict[str, Any]) -> dict[str, Any]:
    """The stop gate's rule params: the threshold (bayesian, as planned before the sequential
    rule existed, so those gates keep their ids), or the rule, error and cap (sequential)."""
    if stop.rule == "bayesian":
        return {"threshold": stop.threshold}
    return {"rule": "sequential", "error": stop.error, "cap": params["trials"]}


def _demos(spec: Any) -> int | None:
    return spec.demos if isinstance(spec.demos, int) else None
