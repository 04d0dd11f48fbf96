"""The ``render`` kind: one shard of a visually shifted dataset, rendered from a source shard.

A scenario that differs from another only in appearance — the shifts of its visual section:
colour mean, colour randomization, camera pose, the whole visual section (lights, shadows,
textures, colours) — has the same physics, the same initial conditions and the same expert
behaviour, because neither the physics nor the expert sees a pixel. So instead of planning
its demonstrations again, the planner asks for the *source* shard (``datagen`` of the same
generator without the visual shifts, the very task every other study of that generator uses)
and this kind renders the source's stored states in the shifted scenario.

States, slider states, actions and targets are copied bit for bit; only the two camera
images are new. Each episode's visual randomization (colour jitter, camera jitter, colours
drawn in the randomization ball) uses the reset seed the source's generation drew: the
episode's random stream is replayed up to that draw, and the replayed initial condition must
match the source's first frame. So the shard is the one generating in the shifted scenario
gives, without a single planner call. Episodes are written to ``workdir/episodes.zarr`` as they
finish (a killed task resumes after the last one); at the end the store moves to
``output_dir/episodes.zarr`` beside a ``stats.json`` (the source's, with ``rendered_from``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from cotrainctl.errors import TaskError
from cotrainctl.tasks.base import (
    DATASET,
    Resources,
    TaskContext,
    TaskKind,
    TaskParams,
    TaskResult,
    WorkEstimate,
)
from cotrainctl.tasks.datagen import (
    MAX_ATTEMPTS,
    STATS_FILE,
    STORE_NAME,
    GeneratorParams,
    episode_stream,
    publish_shard_store,
    resume_shard_store,
    stream_key,
)
from cotrainctl.tasks.datagen import provenance as generator_provenance

#: arrays copied from the source unchanged (everything but the camera images)
COPIED_KEYS: tuple[str, ...] = ("state", "slider_state", "action", "target")
#: how close the replayed initial condition must be to the source's first frame (float32 store)
_IC_TOLERANCE = 1e-5


class RenderParams(GeneratorParams):
    """The generator of the shifted dataset; the ``source`` input is its unshifted shard."""


class RenderTask(TaskKind):
    """Render a source shard's stored states in a visually shifted scenario."""

    name = "render"
    version = 1
    produces = frozenset({DATASET})
    Params = RenderParams
    slot = Resources(cpus=1, memory_gb=2.0, time_min=60)

    def estimate(self, params: TaskParams, inputs: Mapping[str, Mapping[str, Any]],
                 ) -> WorkEstimate:
        """Demonstrations rendered. Prior per demo: the rendering part of ``datagen``'s priors
        (3 s with both cameras, 0.35 s without)."""
        params = self.params_of(params, RenderParams)
        return WorkEstimate(units=params.shard_size, group=(params.image_size,), prior_s=2.65)

    def run(self, params: TaskParams, ctx: TaskContext) -> TaskResult:
        params = self.params_of(params, RenderParams)
        from cotrainctl.data.episodes import EpisodeDataset, EpisodeWriter
        from cotrainctl.sim.env import PushTEnv
        from cotrainctl.sim.scenario import load_scenario, split_visual

        _, physical = split_visual(dict(params.shifts))
        scenario = load_scenario(params.env, shifts=dict(params.shifts))
        source_scenario = load_scenario(params.env, shifts=physical)
        source = ctx.input("source")
        source_data = EpisodeDataset.open(source.path / STORE_NAME)
        if source_data.n_episodes != params.shard_size:
            raise TaskError(f"render: source shard {source.task_id[:12]} holds "
                            f"{source_data.n_episodes} episodes, expected {params.shard_size}")
        work_store = resume_shard_store(ctx)
        writer = EpisodeWriter(work_store, provenance(params, scenario.name, source.task_id),
                               mode="a")
        first = params.shard * params.shard_size
        stream = stream_key(params.stream or params.env)
        env = PushTEnv(scenario, image_size=params.image_size, render=True)
        try:
            for local in range(writer.n_episodes, params.shard_size):
                frames = source_data.episode(local)
                reset_seed, shape = replay_reset(source_scenario, params.seed, stream,
                                                 first + local, frames)
                images = env.render_states(frames["slider_state"], frames["state"], reset_seed,
                                           shape)
                writer.add({**{k: frames[k] for k in COPIED_KEYS if k in frames}, **images})
                ctx.progress(local + 1, params.shard_size)
        finally:
            env.close()
        stats = _stats(source.path / STATS_FILE, source.task_id, params)
        publish_shard_store(ctx, stats)
        ctx.metric("episodes", float(params.shard_size))
        return TaskResult({"episodes": params.shard_size, "rendered_from": source.task_id,
                           "planned": 0})


def replay_reset(scenario: Any, seed: int, stream: int, episode: int,
                 frames: dict[str, np.ndarray]) -> tuple[int, str | None]:
    """The reset seed and slider shape the generation of ``episode`` drew.

    Each attempt's stream is replayed (initial condition, then the reset seed, as
    ``datagen`` draws them); the attempt whose initial condition is the episode's first frame
    is the one that was kept.

    Raises:
        TaskError: no attempt matches (the source was not generated from this stream).
    """
    from cotrainctl.experts.generate import episode_initial_condition

    slider0 = np.asarray(frames["slider_state"][0], dtype=float)
    pusher0 = np.asarray(frames["state"][0][:2], dtype=float)
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng(episode_stream(seed, stream, episode, attempt))
        ic = episode_initial_condition(scenario, rng)
        if (np.allclose(ic.slider_pose, slider0, atol=_IC_TOLERANCE)
                and np.allclose(ic.pusher_xy, pusher0, atol=_IC_TOLERANCE)):
            return int(rng.integers(2**31)), ic.shape
    raise TaskError(f"render: episode {episode} of the source matches none of its "
                    f"{MAX_ATTEMPTS} attempts' initial conditions; it was not generated from "
                    f"stream {stream} with seed {seed}")


def provenance(params: RenderParams, scenario_name: str, source_id: str) -> dict[str, Any]:
    """The attributes of a rendered store: a datagen store's, plus where its states came from."""
    return {**generator_provenance(params, scenario_name, f"render/v{RenderTask.version}"),
            "rendered_from": source_id}


def _stats(source_stats: Any, source_id: str, params: RenderParams) -> dict[str, Any]:
    """The source's generation figures (its episodes are these), marked as rendered."""
    stats: dict[str, Any] = {}
    if source_stats.exists():
        stats = json.loads(source_stats.read_text())
    stats.update({"rendered_from": source_id, "shifts": dict(params.shifts)})
    return stats
