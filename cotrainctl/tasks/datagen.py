"""The ``datagen`` kind: one shard of demonstrations from one (env, shifts, expert, seed) generator.

Shard ``k`` holds the generator's global episodes ``k·shard_size … (k+1)·shard_size − 1``.
Episode ``g`` draws everything (initial condition, visual randomization, expert noise) from its
own stream ``default_rng([seed, stream_key(stream), g])``; when the expert fails, retry ``a``
uses ``default_rng([seed, stream_key(stream), g, a])``. So an episode does not depend on the
shard size or on how many episodes were asked for, and smaller datasets are prefixes of larger
ones. The stream name (by default the env name; the planner gives test sets their own) keeps
the target, sim and test datasets of one seed apart: they never share an initial condition or
noise unless a recipe names the same stream for them.

Episodes are written into ``workdir/episodes.zarr`` as they finish; a killed task resumes after
its last finished episode. At the end the store moves to ``output_dir/episodes.zarr`` with a
``stats.json`` beside it.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, model_validator

from cotrainctl.errors import TaskError
from cotrainctl.fsutil import atomic_write_json
from cotrainctl.settings.common import require_given
from cotrainctl.settings.data import GeneratorSettings
from cotrainctl.tasks.base import (
    DATASET,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)

STORE_NAME = "episodes.zarr"
STATE_FILE = "datagen_state.json"
STATS_FILE = "stats.json"
#: attempts per episode before the task fails (a failing expert is a bug, not bad luck)
MAX_ATTEMPTS = 20


class GeneratorParams(TaskParams, GeneratorSettings):
    """One shard of a generator (:class:`~cotrainctl.settings.data.GeneratorSettings`, with
    the expert and image size the planner resolved), shared by the ``datagen`` kind, which
    plans and renders, and ``render``, which re-renders states."""

    shard: int = Field(ge=0, le=1_000_000)

    @model_validator(mode="after")
    def _resolved(self) -> GeneratorParams:
        # the planner resolves the expert and the image size and states the rest
        require_given(self, ("env", "expert", "seed", "shard_size", "image_size"),
                      "a generator shard")
        if self.expert is None or self.image_size is None:
            raise ValueError("a generator shard needs an expert and an image size, not null")
        return self


class DatagenParams(GeneratorParams):
    #: render and store both camera images; False stores the low-dimensional fields only
    images: bool = True


class DatagenTask(TaskKind):
    """One shard of a generator's demonstrations, written as the episodes finish."""

    name = "datagen"
    version = 3
    produces = frozenset({DATASET})
    Params = DatagenParams
    slot = Resources(cpus=1, memory_gb=2.0, time_min=120)

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        """Demonstrations of the shard. Priors per demo: 0.35 s without images (510 planner
        demos in 159 s of datagen tasks on the 2-core development machine), 3 s with both
        cameras rendered."""
        params = self.params_of(params, DatagenParams)
        return WorkEstimate(units=params.shard_size,
                            group=(params.expert, params.images, params.image_size),
                            prior_s=3.0 if params.images else 0.35)

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        params = self.params_of(params, DatagenParams)
        from cotrainctl.data.episodes import EpisodeWriter
        from cotrainctl.experts import new_expert
        from cotrainctl.experts.generate import episode_initial_condition, run_expert
        from cotrainctl.sim.env import PushTEnv
        from cotrainctl.sim.scenario import load_scenario

        scenario = load_scenario(params.env, shifts=dict(params.shifts))
        work_store = resume_shard_store(ctx)
        first = params.shard * params.shard_size
        stream = stream_key(params.stream or params.env)
        writer = EpisodeWriter(work_store, provenance(params, scenario.name), mode="a")
        state = _load_state(ctx.workdir, writer.n_episodes)
        if len(state["lengths"]) < writer.n_episodes:  # killed between add and bookkeeping
            _refill_from_store(state, work_store)
        env = PushTEnv(scenario, image_size=params.image_size, render=params.images)
        try:
            for local in range(writer.n_episodes, params.shard_size):
                episode = first + local
                for attempt in range(MAX_ATTEMPTS):
                    rng = np.random.default_rng(episode_stream(params.seed, stream, episode,
                                                               attempt))
                    ic = episode_initial_condition(scenario, rng)
                    arrays, outcome = run_expert(env, new_expert(params.expert), ic, rng)
                    state["planned"] += 1
                    if arrays is not None:
                        break
                    state["rejected"] += 1
                    state["rejections"][str(outcome.failure_reason)] = (
                        state["rejections"].get(str(outcome.failure_reason), 0) + 1)
                    _save_state(ctx.workdir, state)
                else:
                    raise TaskError(f"datagen: episode {episode} failed {MAX_ATTEMPTS} attempts "
                                    f"with expert {params.expert!r} in env {params.env!r}")
                writer.add(arrays)
                state["lengths"].append(int(outcome.steps))
                state["path_lengths"].append(float(outcome.path_length_m))
                _save_state(ctx.workdir, state)
                ctx.progress(local + 1, params.shard_size, rejected=state["rejected"])
        finally:
            env.close()
        stats = summarize(state, params)
        for name in ("planned", "rejected", "mean_length", "mean_path_length_m"):
            ctx.metric(name, float(stats[name]))
        publish_shard_store(ctx, stats)
        return TaskResult({k: stats[k] for k in ("episodes", "planned", "rejected",
                                                 "mean_length", "mean_path_length_m")})


def stream_key(name: str) -> int:
    """A stable 32-bit key of a stream name (SHA-256; the same on every machine)."""
    import hashlib

    return int.from_bytes(hashlib.sha256(f"cotrainctl-stream:{name}".encode()).digest()[:4],
                          "little")


def episode_stream(seed: int, stream: int, episode: int, attempt: int = 0) -> list[int]:
    """The seed sequence of one attempt at one episode."""
    return [seed, stream, episode] if attempt == 0 else [seed, stream, episode, attempt]


def provenance(params: GeneratorParams, scenario_name: str,
               generator: str | None = None) -> dict[str, Any]:
    """The attributes every generated store carries; ``code_version`` is the package version
    and git commit (:mod:`cotrainctl.version`, imported here so that planning runs no git);
    ``generator`` the kind and version that wrote it (default: this one)."""
    from cotrainctl.version import code_version

    first = params.shard * params.shard_size
    return {"env": params.env, "scenario": scenario_name, "shifts": dict(params.shifts),
            "expert": params.expert, "seed": params.seed,
            "stream": params.stream or params.env, "shard": params.shard,
            "shard_size": params.shard_size, "episodes": [first, first + params.shard_size],
            "image_size": params.image_size, "code_version": code_version(),
            "generator": generator or f"datagen/v{DatagenTask.version}"}


def resume_shard_store(ctx: TaskContext) -> Path:
    """The shard's store in the workdir, written as its episodes finish; one that an
    interrupted attempt already moved into the outputs comes back first."""
    work_store, final_store = ctx.workdir / STORE_NAME, ctx.output_dir / STORE_NAME
    if final_store.exists() and not work_store.exists():  # moved, then interrupted
        os.replace(final_store, work_store)
    return work_store


def publish_shard_store(ctx: TaskContext, stats: dict[str, Any]) -> None:
    """Move the finished store from the workdir into the outputs, ``stats.json`` beside it."""
    final_store = ctx.output_dir / STORE_NAME
    final_store.parent.mkdir(parents=True, exist_ok=True)
    if final_store.exists():
        shutil.rmtree(final_store)
    os.replace(ctx.workdir / STORE_NAME, final_store)
    (ctx.output_dir / STATS_FILE).write_text(json.dumps(stats, indent=2))


def summarize(state: dict[str, Any], params: DatagenParams) -> dict[str, Any]:
    """stats.json: counts and the action-gap figures (episode length, pusher path length)."""
    lengths = np.asarray(state["lengths"], float)
    paths = np.asarray(state["path_lengths"], float)
    return {"episodes": len(lengths), "planned": state["planned"], "rejected": state["rejected"],
            "rejections": state["rejections"],
            "mean_length": float(lengths.mean()) if len(lengths) else 0.0,
            "mean_path_length_m": float(paths.mean()) if len(paths) else 0.0,
            "lengths": state["lengths"], "path_lengths_m": state["path_lengths"],
            "expert": params.expert, "env": params.env, "shifts": dict(params.shifts)}


def _load_state(workdir: Path, finished: int) -> dict[str, Any]:
    path = workdir / STATE_FILE
    state: dict[str, Any] = {"planned": 0, "rejected": 0, "rejections": {}, "lengths": [],
                             "path_lengths": []}
    if path.exists():
        state.update(json.loads(path.read_text()))
    # the store is the truth: drop bookkeeping of an episode whose frames did not survive
    state["lengths"] = state["lengths"][:finished]
    state["path_lengths"] = state["path_lengths"][:finished]
    return state


def _refill_from_store(state: dict[str, Any], store: Path) -> None:
    """Recompute per-episode lengths and pusher path lengths from the frames on disk."""
    from cotrainctl.data.episodes import EpisodeDataset

    data = EpisodeDataset.open(store, validate=False)
    state["lengths"], state["path_lengths"] = [], []
    for index in range(data.n_episodes):
        frames = data.episode(index)
        pusher = np.concatenate([frames["state"][:, :2], frames["state"][-1:, :2]])
        pusher[-1] = frames["action"][-1]
        state["lengths"].append(int(len(frames["action"])))
        state["path_lengths"].append(float(np.sum(np.linalg.norm(np.diff(pusher, axis=0),
                                                                 axis=1))))


def _save_state(workdir: Path, state: dict[str, Any]) -> None:
    atomic_write_json(workdir / STATE_FILE, state)
