"""Turn cells into a deduplicated task graph.

Per cell: dataset shards (``datagen``; ``render`` of the unshifted shards when a dataset's
shifts are appearance-only, :data:`VISUAL_SHIFTS`) or an ``import`` → a ``dataset`` view of
the first N episodes → ``train`` → optional ``finetune`` → ``eval`` of each policy (→ analysis tasks).
With ``train.normalizer: cell`` (the default) every train task of a cell gets both the cell's
target and sim datasets, even at α = 0 or 1: its normalizer is fitted on their union, so every
α of a cell (and its finetunes) shares one action and state scale and the offline metrics
compare across α (the paper's code does the same). The target-only baseline is therefore one
task per (|D_T|, |D_S|). With ``train.normalizer: workspace`` the normalizer's bounds are the
workspace of the cell's scenarios (:func:`cotrainctl.sim.workspace.workspace_bounds`), a train
param, and an α = 1 (α = 0) task gets only the target (sim) dataset and the test set: one
target-only task per |D_T| and one sim-only task per |D_S| serve every cell.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from cotrainctl.errors import RecipeError, UsageError
from cotrainctl.plan.spec import TaskSpec, canonical_json
from cotrainctl.policy.config import LOSS_WEIGHT_FIELDS, STRATEGIES
from cotrainctl.recipe.grid import alpha_label, env_limit
from cotrainctl.recipe.models import CellConfig, DatasetSpec, ExtraTask, Recipe
from cotrainctl.settings.coords import CellCoords
from cotrainctl.settings.evaluation import EvalSettings
from cotrainctl.settings.train import TrainSettings
from cotrainctl.sim.scenario import canonical_shifts, load_scenario, split_visual
from cotrainctl.sim.workspace import Bounds, union_bounds, workspace_bounds
from cotrainctl.tasks.base import TaskKind
from cotrainctl.tasks.registry import kind_class, kind_version


def kind_params(kind: str, values: dict[str, Any], *, when_set: tuple[str, ...] = (),
                what: str = "") -> dict[str, Any]:
    """The params of a ``kind`` task built from its params model: ``values`` validated by the
    kind's ``Params`` (defaults and types live there only) as JSON-ready data. A field in
    ``when_set`` is named only when it differs from the model's default, so that plans made
    before the field existed keep their task ids.

    Raises:
        UsageError: ``values`` that the params model refuses (``what`` says which task).
    """
    cls: type[TaskKind] = kind_class(kind)
    fields = cls.Params.model_fields
    named = {k: v for k, v in values.items()
             if k not in when_set or k not in fields or v != fields[k].default}
    try:
        return cls.plan_params(named)
    except ValidationError as exc:
        problems = [f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']} (got {e.get('input')!r})"
                    for e in exc.errors()]
        raise UsageError(f"{what or kind + ' task'}: params refused by '{kind}': "
                         + "; ".join(problems)) from None
#: planner seconds per demonstration, to estimate what a re-rendered dataset saves: the
#: "planner planning time per IC" of ``bench/bench_sim.py`` (2.39 s, one core of the 2-core
#: development machine under load, no rendering; docs/simulation.md#figures)
PLANNER_SECONDS_PER_DEMO = 2.39
#: the most tasks a plan may have; the environment variable :data:`MAX_TASKS_ENV` raises or
#: lowers it. Checked as the graph grows, so planning stops (bounded memory) as soon as a plan
#: passes it; the cells are capped before expansion (:data:`cotrainctl.recipe.grid.MAX_CELLS`)
MAX_TASKS = 1_000_000
#: the training settings a finetune takes from its recipe's ``train``: its batch size, seed and
#: device, and every knob added since the first plans (named only when set); the optimisation
#: itself (weight decay, warm-up) and bf16/compile keep the finetune's own defaults
FINETUNE_FROM_TRAIN = ("batch_size", "seed", "device", *TrainSettings.named_when_set)
MAX_TASKS_ENV = "COTRAINCTL_MAX_TASKS"


def max_tasks() -> int:
    """The cap on a plan's tasks: ``$COTRAINCTL_MAX_TASKS``, else :data:`MAX_TASKS`."""
    return env_limit(MAX_TASKS_ENV, MAX_TASKS)


@dataclass
class Cell:
    index: int
    #: None for a plan of tasks that train and evaluate nothing (no α, no data sizes)
    coords: CellCoords | None
    tasks: dict[str, str]  # role → task id


@dataclass
class Plan:
    """A sweep's cells and the unique tasks they need, with edges implied by ``TaskSpec.inputs``."""

    name: str
    cells: list[Cell]
    tasks: dict[str, TaskSpec]
    #: generator key → {"label", "shards", "views": sorted demo counts}
    generators: dict[str, dict[str, Any]] = field(default_factory=dict)

    def rendered(self) -> dict[str, int]:
        """Generator label → episodes rendered from another generator's states, not planned."""
        found: dict[str, int] = {}
        for spec in self.tasks.values():
            if spec.kind == "render":
                label = spec.label.rsplit(" episodes ", 1)[0]
                found[label] = found.get(label, 0) + int(spec.params["shard_size"])
        return found

    def planner_seconds_saved(self) -> float:
        """Planner time the ``render`` tasks save: episodes × :data:`PLANNER_SECONDS_PER_DEMO`
        (planner generators only; an estimate, see the constant)."""
        episodes = sum(int(spec.params["shard_size"]) for spec in self.tasks.values()
                       if spec.kind == "render" and spec.params["expert"] == "planner")
        return episodes * PLANNER_SECONDS_PER_DEMO

    def counts(self) -> Counter[str]:
        return Counter(spec.kind for spec in self.tasks.values())

    def requests(self) -> Counter[str]:
        """How often each kind is asked for (by cells and as an input), before dedup."""
        kinds: Counter[str] = Counter()
        for cell in self.cells:
            for task in cell.tasks.values():
                kinds[self.tasks[task].kind] += 1
        for spec in self.tasks.values():
            for dep in spec.inputs.values():
                kinds[self.tasks[dep].kind] += 1
        return kinds

    def shared(self) -> dict[str, int]:
        """Task id → its users (cells naming it, tasks taking it as input), if more than one."""
        users: Counter[str] = Counter()
        for cell in self.cells:
            for task in set(cell.tasks.values()):
                users[task] += 1
        for spec in self.tasks.values():
            for dep in set(spec.inputs.values()):
                users[dep] += 1
        return {task: n for task, n in users.items() if n > 1}

    def topological(self) -> list[TaskSpec]:
        """Tasks with every input before its users (builder order already is)."""
        return list(self.tasks.values())


class PlanBuilder:
    def __init__(self, recipe: Recipe) -> None:
        self.recipe = recipe
        self.tasks: dict[str, TaskSpec] = {}
        self.generators: dict[str, dict[str, Any]] = {}
        self._datasets: dict[tuple[Any, ...], tuple[Any, str]] = {}
        # cells share validated sections: params (and their JSON) are computed once per section
        self._params: dict[tuple[Any, ...], tuple[Any, dict[str, Any], str]] = {}
        self._shifts: dict[tuple[str, str], dict[str, Any]] = {}
        self._bounds: dict[tuple[Any, ...], tuple[Any, dict[str, Any]]] = {}
        #: (role, dataset spec but its size) → the largest size any cell asks for
        #: (``train.normalizer: sweep`` fits on those datasets; :func:`largest_datasets`)
        self.largest: dict[tuple[str, str], int] = {}
        self.max_tasks = max_tasks()
        self._at_cell: int | None = None  # the cell being planned, for the cap's message

    def shifts(self, env: str, shifts: dict[str, Any]) -> dict[str, Any]:
        """``shifts`` of ``env`` in canonical form (:func:`canonical_shifts`): the recipe → plan
        boundary, so a shift that changes nothing plans the tasks of no shift."""
        if not shifts:
            return {}
        key = (env, canonical_json(sorted(shifts.items())))
        if key not in self._shifts:
            self._shifts[key] = canonical_shifts(env, shifts)
        return dict(self._shifts[key])

    def _add(self, kind: str, params: dict[str, Any], inputs: dict[str, str], label: str,
             params_json: str = "") -> str:
        spec = TaskSpec(kind, kind_version(kind), params, inputs, label, params_json=params_json)
        if spec.id not in self.tasks:
            if len(self.tasks) >= self.max_tasks:
                raise self._too_many()
            self.tasks[spec.id] = spec
        return spec.id

    def _too_many(self) -> RecipeError:
        where = f" at cell {self._at_cell:,}" if self._at_cell is not None else ""
        return RecipeError([
            f"recipe {self.recipe.name}: sweep: the plan grows past the cap of "
            f"{self.max_tasks:,} tasks{where} (planning stopped there); sweep fewer values or "
            f"split the study into several recipes, or raise the cap with the environment "
            f"variable {MAX_TASKS_ENV}"])

    # -- datasets --------------------------------------------------------------------------------
    def dataset(self, spec: DatasetSpec, n: int | None, image_size: int, role: str,
                images: bool = True) -> str:
        """The ``dataset`` view task serving the first ``n`` episodes of ``spec``.

        ``images=False`` generates episodes without camera images (state-only policies).
        """
        # cells share their validated section objects, so identity is a cheap, exact key;
        # the cache holds the spec too, which keeps its id from being reused
        key = (id(spec), n, image_size, role, images)
        if key not in self._datasets:
            self._datasets[key] = (spec, self._dataset(spec, n, image_size, role, images))
        return self._datasets[key][1]

    def _dataset(self, spec: DatasetSpec, n: int | None, image_size: int, role: str,
                 images: bool) -> str:
        if spec.path is not None:
            source = self._add(
                "import",
                {"path": str(Path(spec.path).expanduser().resolve()),
                 "mode": "copy" if spec.copy_data else "reference"},
                {},
                f"import {spec.path}",
            )
            return self._add(
                "dataset",
                {"n_episodes": n, "n_shards": 1},
                {"shard00000": source},
                f"{role} {spec.path}[:{n or 'all'}]",
            )
        assert n is not None
        expert = spec.resolved_expert()
        shifted = self.shifts(spec.env, dict(spec.shifts))
        generator = {
            "env": spec.env,
            "shifts": shifted,
            "expert": expert,
            "seed": spec.seed,
            "shard_size": spec.shard_size,
            "image_size": image_size,
            "stream": spec.stream or (f"test:{spec.env}" if role == "test" else spec.env),
            # state-only studies render nothing; named only then, so pixel data keeps its ids
            **({} if images else {"images": False}),
        }
        shifts = ",".join(f"{k}={v}" for k, v in sorted(shifted.items()))
        gen_label = f"{spec.env}/{expert} seed {spec.seed}" + (f" [{shifts}]" if shifts else "")
        n_shards = math.ceil(n / spec.shard_size)
        # appearance-only shifts: render the unshifted generator's states, plan nothing
        _, physical = split_visual(shifted)
        unshifted: dict[str, Any] | None = {**generator, "shifts": physical} if images and physical != shifted else None
        if unshifted is not None:
            source_shifts = ",".join(f"{k}={v}" for k, v in sorted(physical.items()))
            source_label = f"{spec.env}/{expert} seed {spec.seed}" + (
                f" [{source_shifts}]" if source_shifts else "")
            gen_label += f" rendered from {source_label}"
        inputs = {}
        for k in range(n_shards):
            episodes = f"episodes {k * spec.shard_size}–{(k + 1) * spec.shard_size - 1}"
            if unshifted is None:
                inputs[f"shard{k:05d}"] = self._add(
                    "datagen", {**generator, "shard": k}, {}, f"{gen_label} {episodes}")
                continue
            states = self._add("datagen", {**unshifted, "shard": k}, {},
                               f"{source_label} {episodes}")
            inputs[f"shard{k:05d}"] = self._add(
                "render", {**_render_params(generator), "shard": k}, {"source": states},
                f"{gen_label} {episodes}")
        key = canonical_json(generator)
        entry = self.generators.setdefault(key, {"label": gen_label, "shards": 0, "views": set()})
        entry["shards"] = max(entry["shards"], n_shards)
        entry["views"].add(n)
        if unshifted is not None and expert == "planner":
            entry["rendered_episodes"] = max(entry.get("rendered_episodes", 0),
                                             n_shards * spec.shard_size)
        return self._add(
            "dataset",
            {"n_episodes": n, "n_shards": n_shards},
            inputs,
            f"{role} {gen_label} first {n}",
        )

    def test_set(self, cell: CellConfig, image_size: int) -> str:
        target, test = cell.datasets.target, cell.datasets.test
        images = cell.policy.observations == "pixels"
        key = (id(target), id(test), image_size, "test", images)
        if key not in self._datasets:
            self._datasets[key] = ((target, test),
                                   self._test_set(target, test, image_size, images))
        return self._datasets[key][1]

    def _test_set(self, target: DatasetSpec, test: Any, image_size: int, images: bool) -> str:
        spec = DatasetSpec(
            env=target.env,
            expert=target.resolved_expert(),
            demos=test.demos,
            seed=test.seed,
            # a small test set is one shard, not a full training-size shard of which it uses a few
            shard_size=min(target.shard_size, test.demos),
            shifts=target.shifts,
            path=test.path,
            image_size=target.image_size,
        )
        return self.dataset(spec, test.demos if test.path is None else None, image_size, "test",
                            images)

    # -- policies --------------------------------------------------------------------------------
    def _cached(self, key: tuple[Any, ...], keep_alive: Any,
                make: Any) -> tuple[dict[str, Any], str]:
        if key not in self._params:
            params = make()
            self._params[key] = (keep_alive, params, canonical_json(params))
        _, params, text = self._params[key]
        return params, text

    def normalizer_bounds(self, cell: CellConfig) -> dict[str, Any] | None:
        """``train.normalizer: workspace``: field → ``{"min", "max"}``, the union of the
        workspace bounds of every scenario the cell's policy sees (its datasets' and its
        evaluation's environments); None for the cell normalizer."""
        if cell.train.normalizer != "workspace":
            return None
        key = (id(cell.datasets), id(cell.eval))
        if key not in self._bounds:
            self._bounds[key] = ((cell.datasets, cell.eval), self._workspace(cell))
        return self._bounds[key][1]

    def _workspace(self, cell: CellConfig) -> dict[str, Any]:
        sources = [(spec.env, dict(spec.shifts)) for spec in (cell.datasets.target,
                                                               cell.datasets.sim)
                   if spec is not None]
        if cell.eval is not None:
            sources.append((cell.eval.env, dict(cell.eval.shifts)))
        try:
            parts: list[Bounds] = [workspace_bounds(load_scenario(env, self.shifts(env, shifts)))
                                   for env, shifts in sources]
        except UsageError as error:
            raise UsageError(f"cell {cell.index}: train.normalizer: workspace: {error}") from None
        return {key: {"min": list(low), "max": list(high)}
                for key, (low, high) in union_bounds(parts).items()}

    def train_inputs(self, cell: CellConfig, inputs: dict[str, str]) -> dict[str, str]:
        """The inputs of a cell's train task: every dataset of the cell for the cell
        normalizer (it is fitted on their union); with the workspace or the sweep normalizer
        an α = 1 task does without the sim dataset and an α = 0 task without the target
        dataset, so that it does not depend on the other's size. The sweep normalizer adds
        the sweep's largest target and sim datasets (``normalizer_target``,
        ``normalizer_sim``), which the normalizer is fitted on."""
        unused = None
        if cell.train.normalizer in ("workspace", "sweep"):
            unused = {1.0: "sim", 0.0: "target"}.get(float(cell.alpha_value))
        kept = {role: task for role, task in inputs.items() if role != unused}
        return {**kept, **self.normalizer_inputs(cell)}

    def normalizer_inputs(self, cell: CellConfig) -> dict[str, str]:
        """The inputs every train task of the cell gets for its normalizer beside its data:
        with ``train.normalizer: sweep``, ``normalizer_target`` and ``normalizer_sim``, the
        largest dataset of the sweep with the cell's target (sim) spec (smaller datasets are
        prefixes of it, so a fit on the two covers every dataset of the sweep that shares the
        specs); none for the other normalizers."""
        if cell.train.normalizer != "sweep":
            return {}
        found = {}
        image_size = cell.policy.resolved_image_size()
        images = cell.policy.observations == "pixels"
        for role, spec in (("target", cell.datasets.target), ("sim", cell.datasets.sim)):
            if spec is None:
                continue
            n = self.largest.get((role, spec_key(spec)), spec.demos)
            found[f"normalizer_{role}"] = self.dataset(
                spec, n if isinstance(n, int) else None, spec.image_size or image_size, role,
                images)
        return found

    def train_params(self, cell: CellConfig) -> dict[str, Any]:
        """The ``train`` params of a cell, from the train kind's params model. Every train task
        names the strategy knobs (``cfg_drop_prob`` and the λ fields); those its strategy does
        not use (:data:`~cotrainctl.policy.config.STRATEGIES`) keep the model's defaults."""
        policy, train = cell.policy, cell.train
        strategy = STRATEGIES.get(policy.strategy)
        defaults = kind_class("train").Params.model_fields
        knobs = {name: defaults[name].default for name in ("cfg_drop_prob", *LOSS_WEIGHT_FIELDS)}
        if strategy.guidance:
            knobs["cfg_drop_prob"] = policy.cfg_drop_prob
        if strategy.loss_weight is not None and policy.loss_weight is not None:
            knobs[strategy.loss_weight] = policy.loss_weight
        return kind_params("train", {
            "preset": policy.preset,
            "strategy": policy.strategy,
            **knobs,
            "alpha": cell.alpha_value,
            **train.planned(),
            # only when set, so recipes without them keep their task ids
            **({"image_size": policy.resolved_image_size()} if policy.observations == "pixels"
               else {"observations": policy.observations}),
            **policy.overrides(),  # the U-Net's and the encoder's, only when set, as above
            "policy_class": policy.policy_class,  # named only when not the default, diffusion
            "normalizer_bounds": self.normalizer_bounds(cell),  # named only with workspace
        }, when_set=("policy_class", "normalizer_bounds", *TrainSettings.named_when_set),
            what=f"cell {cell.index}: train")

    def eval_params(self, cell: CellConfig, image_size: int) -> dict[str, Any]:
        """The ``eval`` params of a cell, from the eval kind's params model."""
        ev = cell.eval
        assert ev is not None
        guidance = STRATEGIES.get(cell.policy.strategy).guidance
        return kind_params("eval", {
            **ev.planned(),
            "shifts": self.shifts(ev.env, dict(ev.shifts)),
            "cfg_weight": ev.cfg_weight if guidance else None,
            "image_size": image_size,
            # state policies need no camera images: the rollouts render nothing
            **({} if cell.policy.observations == "pixels" else {"render": False}),
        }, when_set=EvalSettings.named_when_set, what=f"cell {cell.index}: eval")

    def cell(self, cell: CellConfig) -> Cell:
        self._at_cell = cell.index
        image_size = cell.policy.resolved_image_size()
        target_spec, sim_spec = cell.datasets.target, cell.datasets.sim
        n_target = target_spec.demos if isinstance(target_spec.demos, int) else None
        n_sim = sim_spec.demos if sim_spec is not None and isinstance(sim_spec.demos, int) else None
        roles: dict[str, str] = {}
        images = cell.policy.observations == "pixels"
        inputs: dict[str, str] = {"test": self.test_set(cell, image_size)}
        # both datasets whatever α; train_inputs keeps those a train task needs
        inputs["target"] = self.dataset(
            target_spec, n_target, target_spec.image_size or image_size, "target", images
        )
        if sim_spec is not None:
            inputs["sim"] = self.dataset(
                sim_spec, n_sim, sim_spec.image_size or image_size, "sim", images
            )
        if cell.alpha_search is not None:
            searched = self._alpha_search(cell, roles, inputs, n_target, n_sim, image_size)
            self._extra_tasks(cell, searched.tasks, inputs)
            return searched
        label = f"α={cell.alpha_label}" + (
            f"({cell.alpha_value:.3g})" if cell.alpha_label == "natural" else ""
        )
        train_inputs = self.train_inputs(cell, inputs)
        train_label = (
            f"train {cell.policy.strategy} {label} "
            f"{demos_label(train_inputs, n_target, n_sim)} seed {cell.train.seed}"
        )
        bounds = self.normalizer_bounds(cell)
        train_params, train_json = self._cached(
            (id(cell.policy), id(cell.train), cell.alpha_value,
             None if bounds is None else canonical_json(bounds)),
            (cell.policy, cell.train), lambda: self.train_params(cell))
        roles["train"] = self._add("train", train_params, train_inputs, train_label, train_json)
        ev = cell.eval
        eval_params, eval_json = (None, "") if ev is None else self._cached(
            (id(ev), id(cell.policy), image_size), (ev, cell.policy),
            lambda: self.eval_params(cell, image_size))
        if eval_params is not None:
            roles["eval"] = self._add(
                "eval", eval_params, {"policy": roles["train"]},
                f"eval {eval_params['env']} ← {train_label}", eval_json,
            )
        finetune = cell.finetune
        variant = (
            "sim_only" if cell.alpha_value == 0 else ("cotrain" if cell.alpha_value < 1 else None)
        )
        if finetune is not None and variant in finetune.variants and _finetunes(cell):
            ft_inputs = {
                "parent": roles["train"],
                "test": inputs["test"],
                "target": inputs["target"],
                # the paper finetunes from the checkpoint the evaluation chose
                **({"selection": roles["eval"]} if "eval" in roles else {}),
            }
            ft_params = kind_params("finetune", {
                **{name: getattr(cell.train, name) for name in FINETUNE_FROM_TRAIN},
                "steps": finetune.steps,
                "lr": cell.train.lr * finetune.lr_scale,
                "checkpoints": finetune.checkpoints,
                # the parent's model (its resources); named when not the default paper/pixels
                "preset": cell.policy.preset,
                "observations": cell.policy.observations,
            }, when_set=("preset", "observations", *TrainSettings.named_when_set),
                what=f"cell {cell.index}: finetune")
            roles["finetune"] = self._add(
                "finetune", ft_params, ft_inputs, f"finetune ({variant}) {train_label}"
            )
            if eval_params is not None:
                roles["eval_finetune"] = self._add(
                    "eval",
                    eval_params,
                    {"policy": roles["finetune"]},
                    f"eval {eval_params['env']} ← finetune {train_label}",
                )
        self._analysis(cell, roles, inputs)
        self._extra_tasks(cell, roles, inputs)
        return Cell(cell.index, self.coordinates(cell, n_target, n_sim, variant), roles)

    def _extra_tasks(self, cell: CellConfig, roles: dict[str, str],
                     inputs: dict[str, str]) -> None:
        """The recipe's ``tasks:`` in this cell: each one whose input roles the cell has (its
        datasets, its own tasks, earlier extra tasks), with params from its kind's model."""
        for index, extra in enumerate(self.recipe.tasks):
            available = {**inputs, **roles}
            if not all(source in available for source in extra.inputs.values()):
                continue  # e.g. a finetune's evaluator in a cell that finetunes nothing
            params, params_json = self._cached(
                ("extra", index), extra, lambda extra=extra, index=index: kind_params(
                    extra.kind, extra.params, what=f"tasks[{index}] ({extra.kind})"))
            task_inputs = {role: available[source] for role, source in extra.inputs.items()}
            roles[extra.role] = self._add(extra.kind, params, task_inputs,
                                          _extra_label(extra, self.tasks, task_inputs),
                                          params_json)

    def coordinates(self, cell: CellConfig, n_target: int | None, n_sim: int | None,
                    finetune_variant: str | None) -> CellCoords:
        """:func:`coordinates` with the cell's shifts in canonical form."""
        coords = coordinates(cell, n_target, n_sim, finetune_variant)
        datasets = cell.datasets
        return replace(
            coords,
            sim_shifts=(self.shifts(datasets.sim.env, dict(coords.sim_shifts))
                        if datasets.sim is not None else coords.sim_shifts),
            target_shifts=self.shifts(datasets.target.env, dict(coords.target_shifts)),
            eval_shifts=(self.shifts(cell.eval.env, dict(coords.eval_shifts))
                         if cell.eval is not None else coords.eval_shifts))

    def _alpha_search(self, cell: CellConfig, roles: dict[str, str], inputs: dict[str, str],
                      n_target: int | None, n_sim: int | None, image_size: int) -> Cell:
        """An Optuna α search as tasks (``tasks/alpha_search.py``): the cell's α = 0 and α = 1
        ``train`` → ``eval`` (the tasks an α grid plans), then per batch an ``alpha_ask`` and
        one ``train`` (``alpha_from: ask:<j>``) → ``eval`` per asked α, then ``alpha_search``
        (role ``alpha_search``), which picks the best trial."""
        import hashlib
        from dataclasses import replace

        search = cell.alpha_search
        assert search is not None and cell.eval is not None
        eval_params = self.eval_params(cell, image_size)
        cells = f"|D_T|={n_target} |D_S|={n_sim}"
        trial_inputs: dict[str, str] = {}  # eval_<slot> / policy_<slot> of the last batch
        for baseline, alpha in (("alpha0", 0.0), ("alpha1", 1.0)):
            grid = replace(cell, alpha_label=alpha_label(alpha), alpha_value=alpha,
                           alpha_search=None)
            baseline_inputs = self.train_inputs(grid, inputs)
            label = (f"train {cell.policy.strategy} α={grid.alpha_label} "
                     f"{demos_label(baseline_inputs, n_target, n_sim)} seed {cell.train.seed}")
            roles[f"{baseline}_train"] = trial_inputs[f"policy_{baseline}"] = self._add(
                "train", self.train_params(grid), baseline_inputs, label)
            roles[f"{baseline}_eval"] = trial_inputs[f"eval_{baseline}"] = self._add(
                "eval", eval_params, {"policy": roles[f"{baseline}_train"]},
                f"eval {eval_params['env']} ← {label}")
        base = {k: v for k, v in self.train_params(cell).items() if k != "alpha"}
        identity = canonical_json({"train": base, "eval": eval_params, "inputs": inputs,
                                   "seed": search.seed, "trials": search.trials,
                                   "parallel": search.parallel})
        study = "alpha-" + hashlib.sha256(identity.encode()).hexdigest()[:16]
        common = {"study": study, "seed": search.seed, "trials": search.trials}
        for batch, (first, size) in enumerate(search.batches()):
            ask_params = kind_params("alpha_ask", {**common, "batch": batch, "first": first,
                                                   "size": size},
                                     what=f"cell {cell.index}: alpha_ask")
            ask = self._add("alpha_ask", ask_params, trial_inputs,
                            f"α search ask batch {batch + 1} ({size} α) {cells}")
            roles[f"alpha_ask_{batch}"] = ask
            trial_inputs = {"prev": ask}
            for j in range(size):
                slot = first + j
                train = self._add(
                    "train", kind_params("train", {**base, "alpha_from": f"ask:{j}"},
                                         what=f"cell {cell.index}: train"),
                    {**inputs, **self.normalizer_inputs(cell), "ask": ask},
                    f"train {cell.policy.strategy} α search trial {slot + 1} {cells} "
                    f"seed {cell.train.seed}")
                evaluation = self._add("eval", eval_params, {"policy": train},
                                       f"eval {eval_params['env']} ← α search trial {slot + 1} "
                                       f"{cells}")
                roles[f"trial{slot}_train"] = trial_inputs[f"policy_{slot}"] = train
                roles[f"trial{slot}_eval"] = trial_inputs[f"eval_{slot}"] = evaluation
        roles["alpha_search"] = self._add(
            "alpha_search", kind_params("alpha_search", common,
                                        what=f"cell {cell.index}: alpha_search"),
            trial_inputs, f"α search ({search.trials} trials) {cells}")
        return Cell(cell.index, self.coordinates(cell, n_target, n_sim, None), roles)

    def _analysis(self, cell: CellConfig, roles: dict[str, str], inputs: dict[str, str]) -> None:
        spec = cell.analysis
        # probes and kNN compare what a policy learnt from both domains: cotrained policies only
        mixed = 0 < cell.alpha_value < 1
        data = {k: v for k, v in inputs.items() if k in ("target", "sim") and mixed}
        if spec.probes and len(data) == 2:
            roles["probe"] = self._add(
                "probe",
                {"seed": cell.train.seed},
                {"policy": roles["train"], **data},
                f"probe ← {self.tasks[roles['train']].label}",
            )
        if spec.knn and len(data) == 2:
            # roll out where each dataset came from (shifted sim data: the shifted sim scenario);
            # named only when it is not the default, so plain recipes keep their task ids
            scenes: dict[str, Any] = {}
            for role, default in (("target", "target"), ("sim", "sim")):
                source = getattr(cell.datasets, role)
                if source is not None and source.path is None:
                    if source.env != default:
                        scenes[f"{role}_env"] = source.env
                    shifted = self.shifts(source.env, dict(source.shifts))
                    if shifted:
                        scenes[f"{role}_shifts"] = shifted
            roles["knn"] = self._add(
                "knn",
                {
                    "k": spec.knn_k,
                    "tau": spec.knn_tau,
                    "rollouts": spec.rollouts,
                    "time_limit_s": (cell.eval or EvalSettings()).time_limit_s,
                    "image_size": cell.policy.resolved_image_size(),
                    **scenes,
                },
                {"policy": roles["train"], **data},
                f"knn ← {self.tasks[roles['train']].label}",
            )


def spec_key(spec: DatasetSpec) -> str:
    """A dataset spec without its size, its sharding and its image size: the low-dimensional
    fields of datasets with one key are prefixes of one episode stream."""
    return canonical_json(spec.model_dump(mode="json",
                                          exclude={"demos", "shard_size", "image_size"}))


def largest_datasets(cells: list[CellConfig]) -> dict[tuple[str, str], int]:
    """(role, :func:`spec_key`) → the largest size of that dataset among the cells that use
    the sweep normalizer."""
    largest: dict[tuple[str, str], int] = {}
    for cell in cells:
        if cell.train.normalizer != "sweep":
            continue
        for role, spec in (("target", cell.datasets.target), ("sim", cell.datasets.sim)):
            if spec is not None and isinstance(spec.demos, int):
                key = (role, spec_key(spec))
                largest[key] = max(largest.get(key, 0), spec.demos)
    return largest


def demos_label(inputs: dict[str, str], n_target: int | None, n_sim: int | None) -> str:
    """``|D_T|=… |D_S|=…`` of a train task's label: ``-`` for a dataset it does not get."""
    target = n_target if "target" in inputs else "-"
    sim = n_sim if "sim" in inputs else "-"
    return f"|D_T|={target} |D_S|={sim}"


def _extra_label(extra: ExtraTask, tasks: dict[str, TaskSpec], inputs: dict[str, str]) -> str:
    """``<kind> ← <the label of its first input that is no dataset>`` (of its first input
    when all are datasets; the kind alone when it takes none)."""
    found = [tasks[task] for task in inputs.values()]
    work = [spec for spec in found if spec.kind not in ("dataset", "import")] or found
    return f"{extra.kind} ← {work[0].label}" if work else extra.kind


def _render_params(generator: dict[str, Any]) -> dict[str, Any]:
    """A generator's params as the ``render`` kind takes them (it always renders images)."""
    return {k: v for k, v in generator.items() if k != "images"}


def _finetunes(cell: CellConfig) -> bool:
    """Whether this cell's policy is finetuned: α = 0, or the α ``finetune.cotrain_alpha``
    names (every 0 < α < 1 when it names none)."""
    chosen = cell.finetune.cotrain_alpha if cell.finetune is not None else None
    if chosen is None or cell.alpha_value == 0:
        return True
    return cell.alpha_label == alpha_label(chosen)


def coordinates(
    cell: CellConfig, n_target: int | None, n_sim: int | None, finetune_variant: str | None
) -> CellCoords:
    """The cell's place in the study, in the terms reports use."""
    return CellCoords(
        target_demos=n_target,
        sim_demos=n_sim,
        alpha=cell.alpha_value,
        alpha_label=cell.alpha_label,
        natural_alpha=cell.natural_alpha,
        strategy=cell.policy.strategy,
        seed=cell.train.seed,
        loss_weight=cell.policy.loss_weight,
        cfg_weight=cell.eval.cfg_weight if cell.eval else None,
        finetune_variant=finetune_variant,
        sim_shifts=dict(cell.datasets.sim.shifts) if cell.datasets.sim else {},
        target_shifts=dict(cell.datasets.target.shifts),
        eval_env=cell.eval.env if cell.eval else None,
        eval_shifts=dict(cell.eval.shifts) if cell.eval else {},
        axes=dict(cell.axes),
    )


def build_plan(recipe: Recipe, cells: list[CellConfig]) -> Plan:
    builder = PlanBuilder(recipe)
    builder.largest = largest_datasets(cells)
    if recipe.sweep.adaptive is None:
        planned = [builder.cell(cell) for cell in cells]
    else:  # successive halving over α and stopping per cell (it imports this module)
        from cotrainctl.plan.adaptive import plan_adaptive

        planned = plan_adaptive(builder, cells, recipe.sweep.adaptive)
    generators = {}
    for key, entry in builder.generators.items():
        generators[key] = {**entry, "views": sorted(entry["views"])}
        if entry.get("rendered_episodes"):
            saved = entry["rendered_episodes"] * PLANNER_SECONDS_PER_DEMO
            generators[key]["label"] = f"{entry['label']} (saves ≈ {saved:,.0f} planner-s)"
    return Plan(recipe.name, planned, builder.tasks, generators)


def shared_by_kind(plan: Plan) -> dict[str, tuple[int, int]]:
    """Kind → (tasks used by several cells, cells served by them)."""
    result: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for task, users in plan.shared().items():
        entry = result[plan.tasks[task].kind]
        entry[0] += 1
        entry[1] += users
    return {k: (v[0], v[1]) for k, v in result.items()}
