"""A real recipe end to end on Slurm: ``cotrainctl run RECIPE --runner PROFILE``.

Tiny domain tasks (two datagen shards, dataset views, one train, one eval) each run as a Slurm
job; the coordinator records every result. Running the recipe again submits nothing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import select

from cotrainctl.store.db import Store
from cotrainctl.store.models import AttemptModel, TaskModel, TaskState
from tests.runners.test_slurm_coordinator import partition, sacct_job_ids, unique_name

__all__ = ["partition"]  # the fixture that finds the test cluster, or skips

pytestmark = [pytest.mark.slow, pytest.mark.slurm]

REPO = Path(__file__).resolve().parents[2]

TINY_RECIPE = """\
name: slurm-e2e
policy: {preset: tiny}
train: {steps: 4, batch_size: 4, checkpoints: 1, warmup_steps: 0, device: cpu}
datasets:
  target: {demos: 2, shard_size: 2}
  test: {demos: 2}
eval: {trials: 2, rounds: [2], prune: none, time_limit_s: 5}
report: {plateaus: false, power_laws: []}
retries: 0
"""


def cotrainctl(*args: str) -> subprocess.CompletedProcess[str]:
    executable = Path(sys.executable).parent / "cotrainctl"
    # the recipe uses shipped kinds only; the test-only plugin is not importable from the CLI
    env = {key: value for key, value in os.environ.items() if key != "COTRAINCTL_PLUGINS"}
    return subprocess.run(
        [str(executable), *args], cwd=REPO, capture_output=True, text=True, timeout=1200, env=env
    )


def test_recipe_runs_end_to_end_on_slurm(partition: str, tmp_path: Path) -> None:
    name = unique_name("recipe")
    recipe = tmp_path / "tiny.yaml"
    recipe.write_text(TINY_RECIPE)
    profile = tmp_path / "slurm.yaml"
    profile.write_text(
        f"type: slurm\npartition: {partition}\njob_name: {name}\npoll_interval_s: 1\n"
    )
    store_dir = tmp_path / "store"
    run = cotrainctl("run", str(recipe), "--runner", str(profile), "--store", str(store_dir))
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]

    store = Store.open(store_dir)
    try:
        with store.session(readonly=True) as session:
            states = dict(session.execute(select(TaskModel.kind, TaskModel.state)).all())
            rows = session.execute(
                select(AttemptModel.runner, AttemptModel.external_id, TaskModel.kind).join(
                    TaskModel, TaskModel.id == AttemptModel.task_id
                )
            ).all()
            eval_summary = session.scalar(select(TaskModel.summary).where(TaskModel.kind == "eval"))
    finally:
        store.dispose()
    assert set(states) == {"datagen", "dataset", "train", "eval"}
    assert set(states.values()) == {TaskState.SUCCEEDED}
    assert len(rows) == 6 and all(runner == "slurm" and job for runner, job, _ in rows)
    datagen_jobs = [job for _, job, kind in rows if kind == "datagen"]
    assert len({job.split("_")[0] for job in datagen_jobs}) == 1, datagen_jobs  # one array
    assert eval_summary is not None and json.dumps(eval_summary)

    kinds = sorted({kind for _, _, kind in rows})
    job_ids = sorted(job for _, job, _ in rows)
    listed = sorted(job for kind in kinds for job in sacct_job_ids(f"{name}-{kind}", []))
    assert set(job_ids) <= set(listed)

    again = cotrainctl("run", str(recipe), "--runner", str(profile), "--store", str(store_dir))
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    relisted = sorted(job for kind in kinds for job in sacct_job_ids(f"{name}-{kind}", []))
    assert relisted == listed  # the second run found everything done and submitted nothing
