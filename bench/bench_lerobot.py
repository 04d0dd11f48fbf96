"""Training and inference speed of cotrainctl against LeRobot's own DiffusionPolicy, in one run.

Each side runs in its own process, as each project's training runs: cotrainctl's trainer in this
one (its process keeps the memory a step frees, ``cotrainctl.train.memory``), LeRobot's in a
child process with the C library's defaults, as ``lerobot-train`` runs. Both use the same torch
and the same number of threads and take turns, ``--rounds`` times after one warm-up call each;
only one side computes at a time (the other waits on a pipe):

* training samples/s — LeRobot: its preprocessor (normalization) on one pre-made batch, then
  ``lerobot.scripts.lerobot_train.update_policy`` (forward, backward through an ``Accelerator``
  on the CPU, gradient clipping at the preset's norm 10, the policy preset's optimizer and
  cosine schedule), exactly what ``lerobot-train`` runs per step. cotrainctl: its
  ``Trainer.optimizer_step`` *including* drawing and cropping its batch from memory (as
  ``bench/bench_train.py`` times it) and, in a second row, the same step on the same pre-made
  batch LeRobot gets (no loading on either side);
* the same-batch row with each side taking ``--rounds`` consecutive steps at a time (two blocks
  each) instead of one: each side's steps then follow its own, as in a training that runs
  alone; on this kind of virtual machine the page faults of a process with the C library's
  defaults cost more right after another process has computed;
* the same-batch row once more against a second LeRobot process that keeps its freed memory
  the way cotrainctl's trainer does (``retain_freed_memory``): how much of the ratio the
  allocator setting gives and how much the step's own code;
* DDIM-10 latency of one observation — LeRobot: ``reset`` + preprocessor + ``select_action``
  (which generates a chunk on an empty action queue) + postprocessor, in ``eval`` mode;
  cotrainctl: its EMA policy's ``predict_action`` and a copy tuned for batch 1.

The batch: one drawn by cotrainctl's trainer from synthetic episodes
(``cotrainctl.testing.datasets``); LeRobot gets the same samples as its keys want them
(``observation.images.cam0/cam1`` float in [0, 1], channels first; ``observation.state`` =
pusher pose + goal, 6 values per step; ``action``; ``action_is_pad`` all false), normalized by
LeRobot's own preprocessor with statistics of that batch.

The LeRobot config mirrors cotrainctl's: two cameras, 96² images cropped to 84² (random crop in
training, centre crop at inference), a separate torchvision ResNet18 per camera with GroupNorm
(channels/16 groups, no pretrained weights), spatial softmax with 32 keypoints, U-Net
(256, 512, 1024) with kernel 5, 8 groups, step embedding 128 and FiLM scale + bias,
n_obs_steps 2, horizon 16, n_action_steps 8, 100 training timesteps with the
``squaredcos_cap_v2`` schedule, ε prediction, clipped samples, DDIM with 10 inference steps.
Differences that remain, by design of each project:

* LeRobot adds a Linear(64, 64) + ReLU after each camera's spatial softmax; cotrainctl feeds
  the keypoints to the U-Net directly (the conditioning width is 134 per step on both sides);
* LeRobot crops with torchvision's ``RandomCrop`` (one offset for the whole batch), cotrainctl
  one offset per sample; LeRobot normalizes images by mean/std in its preprocessor, cotrainctl
  scales them to [-1, 1] inside the policy;
* LeRobot's optimizer preset is Adam (β = 0.95, 0.999, L2 weight decay 1e-6) with clipping,
  cotrainctl's AdamW (same β, decoupled weight decay 1e-6) without clipping, plus an EMA
  update every step (LeRobot keeps no EMA);
* LeRobot uses one scheduler (here DDIM) for training noise and sampling; cotrainctl trains
  with DDPM and samples with DDIM (the training noise is the same formula);
* LeRobot's ``select_action`` repeats the one observation to fill its 2-step queue,
  cotrainctl's window holds two observations; the compute is the same.

LeRobot 0.4.4 pins torch < 2.11, so it lives in a separate virtual environment with its own
torch: ``bash scripts/lerobot-venv.sh`` builds it (see docs/reproducing.md). Where LeRobot is
not importable the bench prints one line saying so and exits 0, writing nothing.

Usage: python bench/bench_lerobot.py [--configs paper96,paper64] [--rounds 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import multiprocessing
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

SKIP_LINE = ("bench_lerobot: skipped, LeRobot's DiffusionPolicy is not importable here ({why}); "
             "build its environment with `bash scripts/lerobot-venv.sh`, then run "
             "`../lerobot-venv/bin/python bench/bench_lerobot.py` (docs/reproducing.md)")
#: the configurations of bench_train.py whose vision trunk is a standard ResNet18 (width 64)
CONFIGS = ("paper96", "paper64")
REFERENCE = "LeRobot 0.4.4 DiffusionPolicy"
REFERENCE_RETAINED = "LeRobot 0.4.4 DiffusionPolicy, freed memory retained as cotrainctl's"
#: seconds a LeRobot process may take to build its policy or to answer one call
REPLY_TIMEOUT_S = 900.0


def lerobot_missing() -> str | None:
    """Why LeRobot's diffusion policy cannot be imported here, or None when it can."""
    try:
        import lerobot.policies.diffusion.modeling_diffusion  # noqa: F401
        import lerobot.scripts.lerobot_train  # noqa: F401
    except Exception as exc:  # not installed, or its torchvision does not load beside torch
        return f"{type(exc).__name__}: {exc}".splitlines()[0]
    return None


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


# -- the LeRobot side ---------------------------------------------------------------------------
def lerobot_config(pc: Any) -> Any:
    """LeRobot's ``DiffusionConfig`` matching a cotrainctl pixel ``PolicyConfig``."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    if pc.resnet_width != 64 or pc.uses_state:
        raise ValueError("LeRobot's encoder is torchvision's ResNet18 (width 64) on images; "
                         f"got resnet_width={pc.resnet_width}, observations={pc.observations}")
    side = pc.image_size
    images = {f"observation.images.cam{i}": PolicyFeature(FeatureType.VISUAL, (3, side, side))
              for i in range(len(pc.cameras))}
    return DiffusionConfig(
        n_obs_steps=pc.n_obs_steps, horizon=pc.horizon, n_action_steps=pc.n_action_steps,
        input_features={**images, "observation.state": PolicyFeature(
            FeatureType.STATE, (pc.state_dim + pc.target_dim,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (pc.action_dim,))},
        device="cpu", push_to_hub=False,
        crop_shape=(pc.crop_size, pc.crop_size), crop_is_random=True,
        vision_backbone="resnet18", pretrained_backbone_weights=None, use_group_norm=True,
        spatial_softmax_num_keypoints=pc.keypoints, use_separate_rgb_encoder_per_camera=True,
        down_dims=tuple(pc.down_dims), kernel_size=pc.kernel_size, n_groups=pc.n_groups,
        diffusion_step_embed_dim=pc.diffusion_step_embed_dim, use_film_scale_modulation=True,
        noise_scheduler_type="DDIM", num_train_timesteps=pc.num_train_timesteps,
        beta_schedule=pc.beta_schedule, clip_sample=pc.clip_sample, prediction_type="epsilon",
        num_inference_steps=pc.num_inference_steps)


def lerobot_batch(batch: dict[str, Any], pc: Any) -> dict[str, Any]:
    """LeRobot's keys and layouts for one of cotrainctl's batches (the same samples)."""
    import torch

    out = {f"observation.images.cam{i}":
           batch[camera].permute(0, 1, 4, 2, 3).float().div(255).contiguous()
           for i, camera in enumerate(pc.cameras)}
    out["observation.state"] = torch.cat([batch["state"], batch["target"]], dim=-1).float()
    out["action"] = batch["action"].float()
    out["action_is_pad"] = torch.zeros(batch["action"].shape[:2], dtype=torch.bool)
    return out


def dataset_stats(batch: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Normalization statistics of a LeRobot batch, shaped as LeRobot's dataset stats."""
    stats: dict[str, dict[str, Any]] = {}
    for key, value in batch.items():
        if key.startswith("observation.images."):
            dims = (0, 1, 3, 4)
            stats[key] = {"mean": value.mean(dims).reshape(3, 1, 1),
                          "std": value.std(dims).reshape(3, 1, 1),
                          "min": value.amin(dims).reshape(3, 1, 1),
                          "max": value.amax(dims).reshape(3, 1, 1)}
        elif key in ("observation.state", "action"):
            flat = value.reshape(-1, value.shape[-1])
            stats[key] = {"mean": flat.mean(0), "std": flat.std(0),
                          "min": flat.amin(0), "max": flat.amax(0)}
    return stats


class LeRobotRun:
    """LeRobot's policy, processors, optimizer and scheduler, set up as ``lerobot-train`` does."""

    def __init__(self, pc: Any, raw: dict[str, Any], total_steps: int = 10**6) -> None:
        import torch
        from accelerate import Accelerator
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
        from lerobot.policies.diffusion.processor_diffusion import (
            make_diffusion_pre_post_processors,
        )
        from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

        self.config = lerobot_config(pc)
        torch.manual_seed(0)
        policy = DiffusionPolicy(self.config)
        self.preprocessor, self.postprocessor = make_diffusion_pre_post_processors(
            self.config, dataset_stats(raw))
        optimizer_config = self.config.get_optimizer_preset()
        self.grad_clip_norm = optimizer_config.grad_clip_norm
        optimizer = optimizer_config.build(policy.get_optim_params())
        scheduler = self.config.get_scheduler_preset().build(optimizer, total_steps)
        self.accelerator = Accelerator(step_scheduler_with_optimizer=False, cpu=True)
        self.policy, self.optimizer, self.scheduler = self.accelerator.prepare(
            policy, optimizer, scheduler)
        self.raw = raw
        batch_size = raw["action"].shape[0]
        meters = {"loss": AverageMeter("loss", ":.3f"), "grad_norm": AverageMeter("grdn", ":.3f"),
                  "lr": AverageMeter("lr", ":0.1e"), "update_s": AverageMeter("updt_s", ":.3f"),
                  "dataloading_s": AverageMeter("data_s", ":.3f")}
        self.tracker = MetricsTracker(batch_size, 60 * batch_size, batch_size, meters,
                                      accelerator=self.accelerator)
        # one observation: the newest step of the first sample
        self.observation = {k: v[:1, -1] for k, v in raw.items()
                            if k.startswith("observation.")}
        self.last_loss = float("nan")

    def train_step(self) -> None:
        """What ``lerobot-train`` runs per step once the batch is loaded."""
        from lerobot.scripts.lerobot_train import update_policy

        batch = self.preprocessor(dict(self.raw))
        self.tracker, _ = update_policy(self.tracker, self.policy, batch, self.optimizer,
                                        self.grad_clip_norm, accelerator=self.accelerator,
                                        lr_scheduler=self.scheduler)
        self.last_loss = self.tracker.loss.val

    def predict(self) -> Any:
        """A fresh action chunk for one observation, as a LeRobot rollout computes it."""
        policy = self.accelerator.unwrap_model(self.policy)
        policy.eval()
        policy.reset()  # an empty action queue: select_action generates a chunk
        action = policy.select_action(self.preprocessor(dict(self.observation)))
        return self.postprocessor(action)


class RemoteLeRobot:
    """A :class:`LeRobotRun` in a process of its own (``spawn``), called over a pipe.

    ``retain`` makes that process keep its freed memory as cotrainctl's trainer does; without
    it the process has the C library's allocator defaults, as ``lerobot-train`` has.
    """

    def __init__(self, pc: Any, raw: dict[str, Any], *, threads: int, retain: bool) -> None:
        context = multiprocessing.get_context("spawn")
        self.conn, child = context.Pipe()
        arrays = {key: value.numpy() for key, value in raw.items()}
        self.process = context.Process(target=_lerobot_process,
                                       args=(child, pc, arrays, threads, retain), daemon=True)
        self.process.start()
        child.close()
        self.last_loss = float("nan")
        try:
            self.params, self.allocator = self._reply()
        except BaseException:
            self.close()
            raise

    def _reply(self) -> Any:
        if not self.conn.poll(REPLY_TIMEOUT_S):
            raise RuntimeError(f"the LeRobot process did not answer in {REPLY_TIMEOUT_S:.0f} s")
        try:
            kind, value = self.conn.recv()
        except EOFError:
            self.process.join(timeout=10)
            raise RuntimeError("the LeRobot process ended without an answer (exit code "
                               f"{self.process.exitcode})") from None
        if kind == "error":
            raise RuntimeError(f"the LeRobot process failed:\n{value}")
        return value

    def train_step(self) -> None:
        self.conn.send("train")
        self.last_loss = self._reply()

    def predict(self) -> None:
        self.conn.send("predict")
        self._reply()

    def close(self) -> None:
        """Stop the process (asked first, terminated if it does not end within a minute)."""
        try:
            if self.process.is_alive():
                self.conn.send("stop")
        except OSError:  # it closed its end already (it failed, and said so)
            pass
        self.process.join(timeout=60)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join()
        self.conn.close()


def _lerobot_process(conn: Any, pc: Any, arrays: dict[str, Any], threads: int,
                     retain: bool) -> None:
    """The child side of :class:`RemoteLeRobot`: build the run, then answer calls until stop."""
    try:
        import torch

        torch.set_num_threads(threads)
        allocator = "system"
        if retain:
            from cotrainctl.train.memory import retain_freed_memory

            allocator = retain_freed_memory(force=True)
        run = LeRobotRun(pc, {key: torch.from_numpy(value) for key, value in arrays.items()})
        conn.send(("ok", (sum(p.numel() for p in run.policy.parameters()), allocator)))
        while (what := conn.recv()) != "stop":
            if what == "train":
                run.train_step()
                conn.send(("ok", run.last_loss))
            else:
                run.predict()
                conn.send(("ok", None))
    except Exception:  # the parent raises it with the child's traceback
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


# -- the bench ---------------------------------------------------------------------------------
def in_blocks(a: Callable[[], object], b: Callable[[], object], rounds: int
              ) -> tuple[list[float], list[float]]:
    """Seconds per call of ``a`` and ``b``, ``rounds`` consecutive calls of one, then of the
    other, twice (one warm-up call each first; the first call of each block is not counted)."""
    a()
    b()
    times_a: list[float] = []
    times_b: list[float] = []
    for _ in range(2):
        for fn, times in ((a, times_a), (b, times_b)):
            fn()
            for _ in range(rounds):
                start = time.perf_counter()
                fn()
                times.append(time.perf_counter() - start)
    return times_a, times_b


def bench_config(name: str, rounds: int, threads: int) -> tuple[list[Any], str]:
    import numpy as np
    from _common import Row
    from bench_train import alternate, build_trainer, latency_rows, setups

    from cotrainctl.train.trainer import data_keys

    setup = setups()[name]
    with tempfile.TemporaryDirectory() as tmp:
        trainer, startup_s = build_trainer(setup, Path(tmp))
        pc = trainer.policy_config
        batch, domains = trainer.next_batch()
        raw = lerobot_batch(batch, pc)
        with contextlib.ExitStack() as processes:
            theirs_run = RemoteLeRobot(pc, raw, threads=threads, retain=False)
            processes.callback(theirs_run.close)
            retained_run = RemoteLeRobot(pc, raw, threads=threads, retain=True)
            processes.callback(retained_run.close)
            b = setup.batch_size
            extra = {"config": name, "allocator": trainer.allocator}
            ours, theirs = alternate(trainer.optimizer_step, theirs_run.train_step, rounds)
            rows = [Row(f"training samples/s, {setup.label}", REFERENCE,
                        b / statistics.median(theirs), b / statistics.median(ours), "samples/s",
                        extra={**extra, "ours_s": ours, "lerobot_s": theirs})]
            fixed = copy.copy(trainer)  # the same trainer state, drawing the pre-made batch
            fixed.next_batch = lambda: (batch, domains)  # type: ignore[method-assign]
            ours, theirs = in_blocks(fixed.optimizer_step, theirs_run.train_step, rounds)
            rows.append(Row(f"training samples/s, same pre-made batch, {rounds} steps of one "
                            f"side at a time, {setup.label}", REFERENCE,
                            b / statistics.median(theirs), b / statistics.median(ours),
                            "samples/s", extra={**extra, "ours_s": ours, "lerobot_s": theirs}))
            # where the C library could not keep the memory (not glibc), the second process is
            # LeRobot with the defaults again, and its row is named so
            retained_label = REFERENCE_RETAINED if retained_run.allocator == "retained" else \
                f"{REFERENCE}, a second process (freed memory not retained: " \
                f"{retained_run.allocator})"
            for reference, run in ((REFERENCE, theirs_run), (retained_label, retained_run)):
                ours, theirs = alternate(fixed.optimizer_step, run.train_step, rounds)
                rows.append(Row(f"training samples/s, same pre-made batch, {setup.label}",
                                reference, b / statistics.median(theirs),
                                b / statistics.median(ours), "samples/s",
                                extra={**extra, "ours_s": ours, "lerobot_s": theirs,
                                       "lerobot_allocator": run.allocator}))
            one = trainer.test_windows.sample(np.array([0]), data_keys(pc))
            rows += latency_rows(trainer, one, theirs_run.predict, REFERENCE, setup.label,
                                 rounds, {"config": name})
            ours_params = sum(p.numel() for p in trainer.policy.parameters())
            note = (f"{name}: parameters LeRobot {theirs_run.params / 1e6:.2f} M, cotrainctl "
                    f"{ours_params / 1e6:.2f} M; cotrainctl start-up {startup_s:.1f} s (tuning "
                    f"included), allocator {trainer.allocator}; last LeRobot loss "
                    f"{theirs_run.last_loss:.3f}")
        return rows, note


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="paper96",
                        help=f"comma-separated, of: {', '.join(CONFIGS)}")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    names = args.configs.split(",")
    for name in names:
        if name not in CONFIGS:
            parser.error(f"--configs: unknown configuration {name!r}; known: "
                         f"{', '.join(CONFIGS)}")
    if args.rounds < 1 or args.threads < 1:
        parser.error(f"--rounds and --threads must be >= 1; got {args.rounds}, {args.threads}")
    why = lerobot_missing()
    if why is not None:
        print(SKIP_LINE.format(why=why))
        return 0

    import torch
    from _common import emit

    torch.set_num_threads(args.threads)
    rows, notes = [], []
    for name in names:
        print(f"… {name}", file=sys.stderr, flush=True)
        config_rows, note = bench_config(name, args.rounds, args.threads)
        rows += config_rows
        notes.append(note)
    versions = ", ".join(f"{p} {_version(p)}" for p in ("lerobot", "torch", "torchvision",
                                                        "diffusers", "accelerate"))
    emit("lerobot", rows, "\n".join(notes + [
        f"Versions: {versions}; {args.threads} torch threads; medians of {args.rounds} "
        "alternating rounds after one warm-up call each (the row of consecutive steps: of two "
        f"blocks of {args.rounds} steps per side, each after one uncounted step); LeRobot in "
        "processes of its own (one with the C library's allocator defaults, one keeping freed "
        "memory as cotrainctl's trainer does).",
        "LeRobot's step is its preprocessor + `update_policy` on one pre-made batch; cotrainctl's "
        "first row includes drawing and cropping its batch from memory, its second reuses the "
        "batch LeRobot gets. Remaining differences: see the docstring of bench/bench_lerobot.py."]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
