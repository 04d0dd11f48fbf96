"""The ``probe`` and ``knn`` kinds on a tiny policy trained in process on synthetic data."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from cotrainctl.tasks.analysis import KnnParams, ProbeParams, evenly_spaced
from cotrainctl.tasks.execute import input_ref, run_inline
from cotrainctl.tasks.registry import get_kind
from cotrainctl.testing.datasets import write_synthetic_dataset

IMAGE = 40  # the smallest size whose crop leaves a 2x2 ResNet feature map
TRAIN = {
    "preset": "tiny",
    "alpha": 0.5,
    "steps": 4,
    "batch_size": 4,
    "lr": 1e-3,
    "warmup_steps": 1,
    "checkpoints": 1,
    "device": "cpu",
}
#: background tint of the sim images: a strong visual gap the embedding must show
SIM_SHIFT = 0.4


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """Dataset refs and a trained policy's ref: target untinted, sim strongly tinted."""
    root = tmp_path_factory.mktemp("analysis")
    refs = {}
    for role, (episodes, seed, shift) in {
        "target": (3, 0, 0.0),
        "sim": (3, 1, SIM_SHIFT),
        "test": (1, 2, 0.0),
    }.items():
        folder = root / role
        folder.mkdir()
        write_synthetic_dataset(
            folder / "episodes.zarr",
            episodes,
            image_size=IMAGE,
            seed=seed,
            domain_shift=shift,
            length=20,
        )
        refs[role] = input_ref("import", f"{role}-id", folder)
    policy = run_inline("train", TRAIN, root, task_id="policy", inputs=refs)
    refs["policy"] = input_ref("train", "policy", policy)
    return refs


def test_probe_reports_both_locations_and_separates_a_colour_gap(tmp_path, trained) -> None:
    inputs = {role: trained[role] for role in ("policy", "target", "sim")}
    out = run_inline(
        "probe", {"seed": 0, "samples_per_domain": 40}, tmp_path, task_id="pr", inputs=inputs
    )
    summary = json.loads((out / "probes.json").read_text())
    assert summary == json.loads((out / "MANIFEST.json").read_text())["summary"]
    assert [row["location"] for row in summary["probes"]] == ["obs_embedding", "final_activation"]
    for row in summary["probes"]:
        assert set(row) == {"location", "accuracy", "n_train", "n_test"}
        assert 0.0 <= row["accuracy"] <= 1.0
        # 3 episodes × 13 windows = 39 per domain (fewer than asked for); one whole episode
        # of each domain is held out
        assert row["n_test"] == 26 and row["n_train"] == 52
    embedding = summary["probes"][0]
    # on an unseen episode of each domain (chance is 0.5)
    assert embedding["accuracy"] > 0.75
    progress = json.loads((tmp_path / "work" / "pr" / "progress.json").read_text())
    assert progress["done"] == progress["total"]


def test_probe_cannot_beat_chance_when_both_domains_are_the_same_data(tmp_path, trained) -> None:
    inputs = {"policy": trained["policy"], "target": trained["target"], "sim": trained["target"]}
    out = run_inline(
        "probe", {"seed": 0, "samples_per_domain": 40}, tmp_path, task_id="same", inputs=inputs
    )
    probes = json.loads((out / "probes.json").read_text())["probes"]
    # every feature appears once with each label; a held-out example's twin with the other
    # label sits in the training split, so the probe can only do as well as guessing, or worse
    for row in probes:
        assert row["accuracy"] <= 0.5


def test_knn_shares_per_chunk_and_all_target_training_set(tmp_path, trained) -> None:
    params = {"k": 3, "tau": 1.0, "rollouts": 1, "time_limit_s": 2.0, "image_size": IMAGE}
    out = run_inline(
        "knn",
        params,
        tmp_path,
        task_id="kn",
        inputs={role: trained[role] for role in ("policy", "target", "sim")},
    )
    rows = json.loads((out / "knn.json").read_text())["knn"]
    assert [row["env"] for row in rows] == ["target", "sim"]
    for row in rows:
        chunks = np.asarray(row["action_chunks"])
        shares = np.asarray(row["target_share"])
        # 2 s at 10 Hz, 8 actions per chunk: inferences at steps 0, 8 and 16
        assert chunks.shape == (3, 16, 2) and shares.shape == (3,)
        assert ((shares >= 0) & (shares <= 1)).all()
        assert np.isin(np.round(shares * 3), [0, 1, 2, 3]).all()
        assert row["k"] == 3 and row["tau"] == 1.0
    workdir = tmp_path / "work" / "kn"
    caches = sorted(workdir.glob("rollouts_*.npz"))
    assert [p.name for p in caches] == ["rollouts_sim.npz", "rollouts_target.npz"]
    progress = json.loads((workdir / "progress.json").read_text())
    assert progress["done"] == progress["total"] == 78 + 2  # windows of D_T ∪ D_S + trials

    # killed before publishing: the rerun takes the rollouts from the workdir, same result
    stamps = [p.stat().st_mtime_ns for p in caches]
    shutil.rmtree(out)
    again = run_inline(
        "knn",
        params,
        tmp_path,
        task_id="kn",
        inputs={role: trained[role] for role in ("policy", "target", "sim")},
    )
    assert json.loads((again / "knn.json").read_text())["knn"] == rows
    assert [p.stat().st_mtime_ns for p in caches] == stamps

    only_target = run_inline(
        "knn",
        params,
        tmp_path,
        task_id="kt",
        inputs={role: trained[role] for role in ("policy", "target")},
    )
    rows_target = json.loads((only_target / "knn.json").read_text())["knn"]
    for row, first in zip(rows_target, rows, strict=True):
        assert row["target_share"] == [1.0] * len(first["target_share"])
        # same seed, same trials: the same rollouts
        assert row["action_chunks"] == first["action_chunks"]


def test_knn_checks_image_size_and_k(tmp_path, trained) -> None:
    inputs = {role: trained[role] for role in ("policy", "target", "sim")}
    with pytest.raises(ValueError, match="image_size is 96 .* set image_size=40"):
        run_inline(
            "knn", {"rollouts": 1, "time_limit_s": 1.0}, tmp_path, task_id="bad", inputs=inputs
        )
    with pytest.raises(ValueError, match="k is 9999 but the training set has only"):
        run_inline(
            "knn",
            {"k": 9999, "rollouts": 1, "time_limit_s": 1.0, "image_size": IMAGE},
            tmp_path,
            task_id="bad_k",
            inputs=inputs,
        )


def test_params_and_resources() -> None:
    with pytest.raises(ValueError, match="samples_per_domain"):
        ProbeParams(samples_per_domain=1)
    with pytest.raises(ValueError, match="extra"):
        KnnParams(neighbours=3)
    assert get_kind("probe").resources(ProbeParams()).cpus == 2
    assert get_kind("knn").resources(KnnParams()).cpus == 2
    assert get_kind("knn").resources(KnnParams(device="cuda")).gpus == 1
    assert evenly_spaced(5, 10).tolist() == [0, 1, 2, 3, 4]
    assert evenly_spaced(9, 3).tolist() == [0, 4, 8]


def test_the_planned_analysis_tasks_validate_against_the_kinds() -> None:
    from pathlib import Path

    from cotrainctl.plan.builder import build_plan
    from cotrainctl.recipe.grid import expand
    from cotrainctl.recipe.loader import load_recipe

    recipe = Path(__file__).resolve().parents[2] / "recipes" / "paper" / "analysis.yaml"
    loaded = load_recipe(recipe)
    plan = build_plan(loaded.recipe, expand(loaded.recipe, loaded.source))
    planned = [t for t in plan.tasks.values() if t.kind in ("probe", "knn")]
    assert {t.kind for t in planned} == {"probe", "knn"}
    for spec in planned:
        kind = get_kind(spec.kind)
        params = kind.Params.model_validate(spec.params)
        assert spec.version == kind.version
        assert set(spec.inputs) == {"policy", "target", "sim"}
        if spec.kind == "knn":
            assert (params.k, params.rollouts, params.image_size) == (3, 10, 128)
