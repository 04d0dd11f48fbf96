"""ACT, the second policy class: shapes, learning, checkpoints, strategies, recipes and runs."""

from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cotrainctl.data.episodes import EpisodeDataset
from cotrainctl.data.normalizer import Normalizer
from cotrainctl.data.sequence import WindowData
from cotrainctl.policy import tuning
from cotrainctl.policy.act import ActPolicy, sinusoidal_2d
from cotrainctl.policy.config import ActConfig, StrategyConfig
from cotrainctl.policy.registry import build_policy
from cotrainctl.train.checkpoint import load_policy, read_checkpoint
from cotrainctl.train.config import TrainerConfig
from cotrainctl.train.trainer import TrainData, Trainer, data_keys

try:
    from cotrainctl.testing.datasets import write_synthetic_dataset
except ImportError:  # the module's former home
    from cotrainctl.train.synthetic import write_synthetic_dataset  # type: ignore[no-redef]

IMAGE = 40
FIELDS = ["state", "target", "action", "slider_state"]


def micro(observations: str = "state", strategy: str = "vanilla", **overrides) -> ActConfig:
    """The tiny ACT preset shrunk further so that a test step takes milliseconds."""
    sizes = {"dim_model": 32, "n_heads": 4, "dim_feedforward": 64, "latent_dim": 8,
             "n_encoder_layers": 1, "n_vae_encoder_layers": 1, **overrides}
    return ActConfig.from_preset("tiny", observations=observations,
                                 image_size=IMAGE if observations == "pixels" else None,
                                 strategy=StrategyConfig(name=strategy), **sizes)


@pytest.fixture(scope="module")
def act_normalizer() -> Normalizer:
    rng = np.random.default_rng(0)
    return Normalizer.fit([{key: rng.uniform(0.3, 0.8, (64, 2 if key == "action" else 3))
                            for key in FIELDS}], FIELDS)


def batch_of(config: ActConfig, size: int, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    steps = config.n_obs_steps
    batch = {key: torch.from_numpy(rng.uniform(0.3, 0.8, (size, steps, 3)).astype(np.float32))
             for key in config.lowdim_obs_keys}
    for camera in config.cameras:
        batch[camera] = torch.from_numpy(rng.integers(0, 256, (size, steps, IMAGE, IMAGE, 3),
                                                      dtype=np.uint8))
    batch["action"] = torch.from_numpy(
        rng.uniform(0.3, 0.8, (size, config.horizon, 2)).astype(np.float32))
    return batch


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("act-data")
    return {"target": write_synthetic_dataset(root / "target.zarr", 2, image_size=IMAGE, seed=0),
            "sim": write_synthetic_dataset(root / "sim.zarr", 3, image_size=IMAGE, seed=1,
                                           domain_shift=0.2),
            "test": write_synthetic_dataset(root / "test.zarr", 1, image_size=IMAGE, seed=2)}


def train_data(stores: dict[str, Path], config: ActConfig) -> TrainData:
    def load(role: str) -> WindowData:
        return WindowData.from_dataset(EpisodeDataset.open(stores[role]), data_keys(config))

    return TrainData(test=load("test"), target=load("target"), sim=load("sim"))


def trainer_config(**overrides) -> TrainerConfig:
    values = {"steps": 4, "batch_size": 8, "lr": 1e-3, "warmup_steps": 1, "checkpoints": 1,
              "device": "cpu", "log_every": 2, "save_every": 100, "test_samples": 16,
              "alpha": 0.5, **overrides}
    return TrainerConfig(**values)


# -- the model -------------------------------------------------------------------------------
@pytest.mark.parametrize("observations", ["state", "pixels"])
@pytest.mark.parametrize("strategy", ["vanilla", "one_hot"])
def test_shapes_of_tokens_loss_and_actions(observations, strategy, act_normalizer) -> None:
    config = micro(observations, strategy)
    policy = build_policy(config, act_normalizer)
    assert isinstance(policy, ActPolicy)
    batch = batch_of(config, 5)
    embedding = policy.embed(batch)
    side = config.feature_side
    tokens = 1 + (observations == "state") + len(config.cameras) * side ** 2
    assert embedding.shape == (5, tokens * config.dim_model) == (5, config.embedding_dim)
    code = policy.domain_code(torch.tensor([0, 1, 0, 1, 1]))
    assert (code is None) == (strategy == "vanilla")
    cond = policy.conditioning(embedding, code)
    assert cond.shape == (5, config.global_cond_dim)
    terms = policy.loss_terms(batch, cond, torch.Generator().manual_seed(0))
    assert {k: tuple(v.shape) for k, v in terms.items()} == {"loss": (5,), "l1": (5,),
                                                             "kl": (5,)}
    torch.testing.assert_close(terms["loss"], terms["l1"] + 10.0 * terms["kl"])
    assert (terms["kl"] >= 0).all()
    obs = {k: v.numpy() for k, v in batch.items() if k != "action"}
    actions = policy.predict_action(obs)
    assert actions.shape == (5, config.horizon, 2) and actions.dtype == np.float32
    # deterministic at inference: the latent is the prior's mean
    np.testing.assert_array_equal(actions, policy.predict_action(obs))


def test_the_action_chunk_reaches_the_latent_and_the_domain_code_the_output(
        act_normalizer) -> None:
    policy = build_policy(micro(strategy="one_hot"), act_normalizer).eval()
    batch = batch_of(policy.config, 4)
    other = dict(batch, action=batch["action"].flip(1))
    mean_a, _ = policy.posterior(batch)
    mean_b, _ = policy.posterior(other)
    assert not torch.allclose(mean_a, mean_b)  # the CVAE encoder reads the chunk
    embedding = policy.embed(batch)
    target = policy.sample(policy.conditioning(embedding, policy.domain_code(torch.zeros(4))))
    sim = policy.sample(policy.conditioning(embedding, policy.domain_code(torch.ones(4))))
    assert not torch.allclose(target, sim)


def test_positions_distinguish_every_feature_map_cell() -> None:
    pos = sinusoidal_2d(3, 4, 16)
    assert pos.shape == (12, 16)
    distances = torch.cdist(pos, pos) + torch.eye(12)
    assert distances.min() > 1e-3


def test_config_round_trip_and_refusals() -> None:
    config = micro("pixels", "one_hot")
    assert ActConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    assert ActConfig.policy_class == "act"
    paper = ActConfig.from_preset("paper")
    assert (paper.dim_model, paper.n_heads, paper.dim_feedforward, paper.n_encoder_layers,
            paper.n_decoder_layers, paper.n_vae_encoder_layers, paper.latent_dim,
            paper.kl_weight, paper.dropout) == (512, 8, 3200, 4, 1, 4, 32, 10.0, 0.1)
    for name in ("cfg", "mmd", "adversarial"):
        with pytest.raises(ValueError, match=f"strategy '{name}' is not available for policy "
                                             "class 'act'; use one of vanilla, one_hot"):
            micro(strategy=name)
    with pytest.raises(ValueError, match=r"dim_model \(30\) must be a multiple of"):
        micro(dim_model=30)
    with pytest.raises(ValueError, match="unknown ACT config field"):
        ActConfig.from_dict({**config.to_dict(), "down_dims": [8]})


# -- training and checkpoints ------------------------------------------------------------------
def test_a_few_steps_reduce_the_test_loss(tmp_path, stores) -> None:
    config = micro()
    full = train_data(stores, config)
    data = TrainData(test=full.target, target=full.target)
    trainer = Trainer(config, trainer_config(steps=60, batch_size=16, lr=2e-3, alpha=1.0,
                                             warmup_steps=5, ema_max_decay=0.9),
                      data, tmp_path)
    before = trainer.evaluate()
    after = trainer.run().metrics[60]
    assert after["test_loss"] < before["test_loss"] / 2
    assert after["action_mse"] < before["action_mse"] / 2


def test_checkpoint_round_trip_gives_identical_actions(tmp_path, stores) -> None:
    config = micro("pixels", "one_hot")
    trainer = Trainer(config, trainer_config(), train_data(stores, config), tmp_path)
    trainer.run()
    folder = tmp_path / "checkpoints" / "4"
    stored = json.loads((folder / "config.json").read_text())
    assert stored["class"] == "act" and stored["policy"]["dim_model"] == 32
    assert read_checkpoint(folder).config == config
    policy = load_policy(folder)
    assert isinstance(policy, ActPolicy) and not policy.training
    batch = trainer.test_windows.sample(np.arange(3), ["state", "target", *config.cameras])
    ema = trainer.ema.averaged.eval()
    # Exact equality holds only where both instances provably run the same kernels: the same
    # weights in the same memory layout, the same tuning choices, and the same autograd state
    # (PyTorch dispatches some inference kernels on requires_grad even under no_grad; an
    # unfrozen loaded policy differed from the EMA model by 7e-8 on AMD EPYC).
    assert not any(p.requires_grad for p in policy.parameters())
    assert not any(p.requires_grad for p in ema.parameters())
    assert tuning.choices(policy) == tuning.choices(ema)
    assert all(p.stride() == q.stride() for p, q in zip(policy.parameters(), ema.parameters(), strict=True))
    np.testing.assert_array_equal(policy.predict_action(batch), ema.predict_action(batch))
    # resuming from the workdir continues where it stopped
    resumed = Trainer(config, trainer_config(steps=6), train_data(stores, config), tmp_path)
    assert resumed.resume() and resumed.step == 4
    # finetuning starts from the checkpoint's EMA weights, its class and its normalizer
    data = train_data(stores, config)
    tuned = Trainer(micro(), trainer_config(steps=2, alpha=1.0),
                    TrainData(test=data.test, target=data.target), tmp_path / "finetune",
                    init_from=folder)
    assert tuned.policy_config == config and isinstance(tuned.policy, ActPolicy)
    weights = read_checkpoint(folder).ema_weights
    for name, value in tuned.policy.state_dict().items():
        torch.testing.assert_close(value, weights[name], rtol=0, atol=0)


def test_a_diffusion_checkpoint_names_no_class(tmp_path, stores) -> None:
    from cotrainctl.policy.config import PolicyConfig
    from cotrainctl.policy.model import DiffusionPolicy

    config = PolicyConfig.from_preset("tiny", observations="state", down_dims=(16, 32),
                                      diffusion_step_embed_dim=16)
    Trainer(config, trainer_config(steps=2), train_data(stores, micro()), tmp_path).run()
    stored = json.loads((tmp_path / "checkpoints" / "2" / "config.json").read_text())
    assert sorted(stored) == ["normalizer", "policy"]
    assert isinstance(load_policy(tmp_path / "checkpoints" / "2"), DiffusionPolicy)


def test_an_act_checkpoint_exports_to_a_bundle_that_predicts_the_same(tmp_path, stores) -> None:
    from cotrainctl.evaluate.export import export_bundle

    config = micro()
    trainer = Trainer(config, trainer_config(steps=2), train_data(stores, config), tmp_path)
    trainer.run()
    bundle = export_bundle(tmp_path / "checkpoints" / "2", tmp_path / "bundle")
    sys.path.insert(0, str(bundle))
    try:
        import loader  # type: ignore[import-not-found]

        obs = trainer.test_windows.sample(np.arange(2), list(config.lowdim_obs_keys))
        chunk = loader.predict_chunk({k: v for k, v in obs.items()})
        expected = load_policy(tmp_path / "checkpoints" / "2").predict_action(obs)
        np.testing.assert_allclose(chunk, expected, atol=1e-5)
    finally:
        sys.path.remove(str(bundle))
        sys.modules.pop("loader", None)


# -- recipes and runs ------------------------------------------------------------------------
def _cli(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    from cotrainctl.cli import app as app_module

    monkeypatch.setattr(sys, "argv", ["cotrainctl", *args])
    code = app_module.handle_errors(app_module.build_app())
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _recipe(stores: dict[str, Path], policy: str, *, evaluate: bool = False) -> str:
    text = (f"name: act-run\npolicy: {policy}\n"
            "train: {steps: 6, batch_size: 8, lr: 1.0e-3, warmup_steps: 2, checkpoints: 1, "
            "device: cpu}\n"
            f"datasets:\n  target: {{path: {stores['target']}}}\n"
            f"  sim: {{path: {stores['sim']}}}\n  test: {{path: {stores['test']}}}\n"
            "sweep:\n  alpha: [0.5]\n")
    if evaluate:
        text += ("eval: {env: target, trials: 2, time_limit_s: 3, checkpoints: latest, "
                 "prune: none, n_envs: 1}\n")
    else:
        text += "eval: null\n"
    return text


def test_an_unknown_class_or_strategy_is_a_located_recipe_error(monkeypatch, capsys, tmp_path,
                                                               stores) -> None:
    cases = {"{class: nope, preset: tiny}": ("r.yaml:2", "policy.class",
                                             "unknown policy class 'nope'; known: act, "
                                             "diffusion"),
             "{class: act, strategy: cfg}": ("r.yaml:2", "policy",
                                             "strategy 'cfg' is not available for policy class "
                                             "'act'; use one of vanilla, one_hot"),
             "{class: act, down_dims: [8, 16]}": ("r.yaml:2", "policy",
                                                  "down_dims sets the diffusion U-Net")}
    store = tmp_path / "store"
    for policy, (where, field, message) in cases.items():
        (tmp_path / "r.yaml").write_text(_recipe(stores, policy))
        code, _, err = _cli(monkeypatch, capsys, "run", str(tmp_path / "r.yaml"), "--store",
                            str(store))
        assert code == 2, err
        assert where in err and field in err and message in err, err
        assert "Traceback" not in err
        assert not (store / "cotrain.db").exists()


def test_only_a_non_default_class_enters_the_train_params(tmp_path, stores) -> None:
    from cotrainctl.cli.run import plan_recipe
    from cotrainctl.recipe.loader import load_recipe

    params = {}
    for name, policy in (("diffusion", "{preset: tiny, observations: state}"),
                         ("explicit", "{class: diffusion, preset: tiny, observations: state}"),
                         ("act", "{class: act, preset: tiny, observations: state}")):
        path = tmp_path / f"{name}.yaml"
        path.write_text(_recipe(stores, policy))
        plan = plan_recipe(load_recipe(path))
        params[name] = {t.id: t.params for t in plan.tasks.values() if t.kind == "train"}
    assert params["diffusion"] == params["explicit"]  # same ids, no policy_class
    assert all("policy_class" not in p for p in params["diffusion"].values())
    assert [p["policy_class"] for p in params["act"].values()] == ["act"]
    assert set(params["act"]).isdisjoint(params["diffusion"])
    # cost forecasts fit ACT's seconds per step apart from the diffusion policy's
    from cotrainctl.tasks.train import TrainParams, TrainTask

    (act,) = params["act"].values()
    (diffusion,) = params["diffusion"].values()
    groups = [TrainTask().estimate(TrainParams.model_validate(p), {}).group
              for p in (act, diffusion)]
    assert groups[0] == (*groups[1], "act")


def _trained(store: Path) -> tuple[str, dict[str, float]]:
    with sqlite3.connect(store / "cotrain.db") as conn:
        train_id, state = conn.execute("SELECT id, state FROM tasks WHERE kind = 'train'"
                                       ).fetchone()
        metrics = dict(conn.execute("SELECT name, value FROM metrics WHERE task_id = ? AND "
                                    "step = 6", (train_id,)).fetchall())
    assert state == "succeeded"
    assert {"train_loss", "test_loss", "action_mse"} <= set(metrics)
    latest = store / "artifacts" / "train" / train_id / "checkpoints" / "latest"
    assert json.loads((latest / "config.json").read_text())["class"] == "act"
    assert isinstance(load_policy(latest), ActPolicy)
    return train_id, metrics


def test_an_act_recipe_trains_through_cotrainctl_run(monkeypatch, capsys, tmp_path,
                                                     stores) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text(_recipe(stores, "{class: act, preset: tiny, observations: state}"))
    code, out, err = _cli(monkeypatch, capsys, "run", str(recipe), "--store",
                          str(tmp_path / "store"))
    assert code == 0, out + err
    _trained(tmp_path / "store")


@pytest.mark.slow
def test_an_act_recipe_trains_and_evaluates_through_cotrainctl_run(monkeypatch, capsys,
                                                                  tmp_path, stores) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text(_recipe(stores, "{class: act, preset: tiny, observations: state}",
                              evaluate=True))
    store = tmp_path / "store"
    code, out, err = _cli(monkeypatch, capsys, "run", str(recipe), "--store", str(store))
    assert code == 0, out + err
    _trained(store)
    with sqlite3.connect(store / "cotrain.db") as conn:
        states = [row[0] for row in conn.execute("SELECT state FROM tasks WHERE kind = 'eval'")]
        trials = conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
    assert states == ["succeeded"] and trials == 2


def test_the_class_is_a_sweep_axis_and_both_classes_share_the_datasets(tmp_path) -> None:
    from cotrainctl.cli.run import plan_recipe
    from cotrainctl.recipe.loader import load_recipe

    shipped = Path(__file__).resolve().parents[2] / "recipes" / "quickstart_act_vs_diffusion.yaml"
    plan = plan_recipe(load_recipe(shipped))
    trains = [t for t in plan.tasks.values() if t.kind == "train"]
    classes = sorted((t.params.get("policy_class", "diffusion"), t.params["alpha"])
                     for t in trains)
    assert classes == [("act", 0.5), ("act", 1.0), ("diffusion", 0.5), ("diffusion", 1.0)]
    inputs = {tuple(sorted(t.inputs.items())) for t in trains}
    assert len(inputs) == 1  # the same target, sim and test datasets for every policy
    act = load_recipe(Path(__file__).resolve().parents[2] / "recipes" / "quickstart_act.yaml")
    assert act.recipe.policy.policy_class == "act"
