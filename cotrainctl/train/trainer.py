"""The one Trainer: α-mixture cotraining of a diffusion policy with a strategy's hooks.

Every step draws a batch from the target and sim windows (target with probability α), embeds
the observations, lets the strategy pick the conditioning and add its regulariser, and takes
one AdamW step (cosine schedule with linear warm-up), then updates the EMA weights.

Resumable state (raw and EMA weights, optimizer, scheduler, sampler, torch RNG, strategy,
loss window) is saved every ``save_every`` steps and at each checkpoint, under
``<workdir>/checkpoints/<step>``; ``<workdir>/checkpoints/LATEST`` names the newest. A run
restarted with the same arguments continues from there and, on the CPU, reaches bit-identical
weights to an uninterrupted run. Checkpoint steps also get the offline target metrics: the
denoising loss and the action MSE (world units², whole predicted chunk) of DDIM-denoised
actions on the held-out target test windows, computed with the EMA weights, each with its
standard error over the windows, and the action MSE of a pusher that stands still (the
trivial baseline every policy must beat).

Experiment trackers (:mod:`cotrainctl.train.trackers`), when given, get at every log interval
``train/loss`` (the same mean as the store's ``train_loss``), ``train/lr`` (the rate of the
interval's last step), ``train/grad_norm`` (the global L2 norm of that step's gradients,
measured only when a tracker listens), ``train/steps_per_s`` and ``train/samples_per_s`` (over
the interval), and at each checkpoint the offline metrics as ``eval/<name>``.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup

from cotrainctl.data.mixture import MixtureSampler
from cotrainctl.data.normalizer import Normalizer
from cotrainctl.data.sequence import LOWDIM_TRAIN_KEYS, SequenceSampler, WindowData
from cotrainctl.policy import tuning
from cotrainctl.policy.base import Policy, PolicyConfigLike
from cotrainctl.policy.config import SIM_DOMAIN, TARGET_DOMAIN
from cotrainctl.policy.model import needs_slider_state, normalized_fields
from cotrainctl.policy.registry import build_policy
from cotrainctl.train.checkpoint import (
    POLICY_TUNING,
    CheckpointContents,
    latest_checkpoint,
    read_checkpoint,
    strip_training_state,
    write_checkpoint,
    write_latest_pointer,
)
from cotrainctl.train.config import TrainerConfig
from cotrainctl.train.ema import EMA
from cotrainctl.train.memory import allocator_state, release_freed_memory, retain_freed_memory
from cotrainctl.train.state import (
    load_optimizer_state,
    load_scheduler_state,
    optimizer_state,
    scheduler_state,
)
from cotrainctl.train.strategies import make_strategy
from cotrainctl.train.trackers import Tracker
from cotrainctl.version import code_version

#: seed of the fixed noise used by the offline metrics (same for every checkpoint)
EVAL_SEED = 1234
#: AdamW's fused kernel: one pass over each tensor for the whole update (on a 2-core CPU the
#: update of the paper policy's 89 M parameters takes ~0.07 s fused, ~0.2 s looped per tensor
#: and ~0.4 s with the multi-tensor ``foreach`` ops, which allocate intermediates)
OPTIMIZER_KERNEL: dict[str, Any] = {"fused": True, "foreach": False}


@dataclass(frozen=True)
class Progress:
    """One progress report (after every step).

    ``loss`` is the newest denoising loss read from the device: the first step's, then that of
    the last step of each ``log_every`` interval (the step never waits to read its loss).
    """

    step: int
    steps: int
    loss: float
    samples_per_s: float


ProgressCallback = Callable[[Progress], None]
MetricCallback = Callable[[str, float, int], None]


@dataclass
class TrainData:
    """The datasets of one run, in memory. ``target`` or ``sim`` may be absent (α = 0 or 1).

    ``normalizer_only`` holds datasets of the cell that α does not sample (the sim data of an
    α = 1 policy, the target data of an α = 0 one): they join the normalizer's fit only, so
    every α of a cell shares one normalizer (none are needed with a fixed normalizer).
    """

    test: WindowData
    target: WindowData | None = None
    sim: WindowData | None = None
    normalizer_only: list[WindowData] = field(default_factory=list)


@dataclass
class TrainResult:
    """What a finished run produced."""

    checkpoint_root: Path
    checkpoint_steps: list[int]
    metrics: dict[int, dict[str, float]] = field(default_factory=dict)
    final_loss: float = float("nan")


def data_keys(config: PolicyConfigLike) -> list[str]:
    """Dataset fields a policy trains on."""
    slider = ["slider_state"] if needs_slider_state(config) else []
    return [*LOWDIM_TRAIN_KEYS, *slider, *config.cameras]


def resolve_device(device: str) -> torch.device:
    """``auto`` → CUDA when available, else CPU; ``cuda`` without a GPU is an error."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device='cuda' but no CUDA device is available (use 'auto' or 'cpu')")
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be one of auto, cpu, cuda; got {device!r}")
    return torch.device(device)


def lr_schedule(optimizer: torch.optim.Optimizer, warmup_steps: int, total_steps: int
                ) -> torch.optim.lr_scheduler.LambdaLR:
    """The trainer's LR schedule: diffusers' ``get_cosine_schedule_with_warmup``.

    Linear warm-up to 1, then half a cosine down to 0 at ``total_steps``: the same multiplier,
    bit for bit, as the formula this project wrote by hand before, at every step a run takes
    (0 … ``total_steps``; tests/train/test_library_equivalence.py). Past ``total_steps``
    diffusers' cosine rises again where the old one stayed at 0; no run steps past it. A
    ``LambdaLR`` either way, so resumable scheduler states (``last_epoch``, ``base_lrs``) of
    either load into the other.
    """
    return get_cosine_schedule_with_warmup(optimizer, warmup_steps, total_steps)


def cosine_with_warmup(warmup_steps: int, total_steps: int) -> Callable[[int], float]:
    """The LR multiplier of :func:`lr_schedule` per step (for plots and checks)."""
    probe = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1.0)
    return lr_schedule(probe, warmup_steps, total_steps).lr_lambdas[0]


class Trainer:
    """Trains one policy; resumes from ``workdir`` when it holds a checkpoint.

    Args:
        policy_config: the policy (its strategy included).
        config: optimisation and checkpointing settings.
        data: training and held-out test windows in memory.
        workdir: folder for resumable checkpoints.
        data_ids: ids of the datasets, recorded in every checkpoint.
        on_progress: called after every step.
        on_metric: called with ``train_loss`` every ``log_every`` steps and the offline
            metrics (``test_loss``, ``action_mse``) at each checkpoint.
        init_from: a checkpoint folder whose EMA weights and normalizer start the run
            (finetuning); its policy config is used instead of ``policy_config``.
        normalizer: a fixed normalizer (a scenario's workspace bounds) instead of one fitted
            on the training datasets; ignored with ``init_from``.
        tracker: an experiment tracker, already started (:mod:`cotrainctl.train.trackers`):
            gets the training scalars every ``log_every`` steps and the offline metrics at
            each checkpoint; starting and finishing it is the caller's.
    """

    def __init__(self, policy_config: PolicyConfigLike, config: TrainerConfig, data: TrainData,
                 workdir: Path, *, data_ids: dict[str, str] | None = None,
                 on_progress: ProgressCallback | None = None,
                 on_metric: MetricCallback | None = None, init_from: Path | None = None,
                 tracker: Tracker | None = None, normalizer: Normalizer | None = None) -> None:
        # validated again: a config changed with ``model_copy`` was not
        self.config = TrainerConfig.model_validate(config.model_dump())
        self.data = data
        self.root = Path(workdir) / "checkpoints"
        self.data_ids = dict(data_ids or {})
        self.on_progress = on_progress
        self.on_metric = on_metric
        #: None when no tracker listens (an empty :class:`~cotrainctl.train.trackers.Trackers`
        #: too), so the step measures no gradient norm for nobody
        self.tracker = tracker if tracker else None
        #: the learning rate and gradient norm (a device tensor) of the last logged step
        self._step_lr = float("nan")
        self._grad_norm: torch.Tensor | None = None
        self.device = resolve_device(config.device)
        #: what :func:`~cotrainctl.train.memory.retain_freed_memory` did for this process (the
        #: CPU's activations are reused from step to step instead of page-faulted in again)
        self.allocator = retain_freed_memory() if self.device.type == "cpu" \
            else allocator_state()
        init = read_checkpoint(init_from) if init_from is not None else None
        self.policy_config = (init.config if init else policy_config).validate()
        self._check_images(self.policy_config)
        self.normalizer = (init.normalizer if init is not None
                           else normalizer if normalizer is not None else self._fit_normalizer())
        self._build_samplers()
        torch.manual_seed(config.seed)
        self.policy = build_policy(self.policy_config, self.normalizer)  # its registered class
        if init is not None:
            self.policy.load_state_dict(init.ema_weights)
        self.policy.to(self.device).train()
        #: memory format / kernel per tunable layer of the trained policy and of its EMA copy
        #: (made after the tuning), recorded in every checkpoint: a loaded policy applies them
        self.tuning: dict[str, str] = {}
        if config.tune and hasattr(self.policy, "tune"):
            self.tuning = self.policy.tune(config.batch_size)
        self.ema = EMA(self.policy, config.ema_power, config.ema_max_decay)
        self.strategy = make_strategy(self.policy).to(self.device)
        self.optimizer = torch.optim.AdamW(self.policy.parameters(), lr=config.lr,
                                           betas=config.betas, weight_decay=config.weight_decay,
                                           **OPTIMIZER_KERNEL)
        self.scheduler = lr_schedule(self.optimizer, config.warmup_steps, config.steps)
        self.generator = torch.Generator().manual_seed(config.seed + 1)
        self.step = 0
        self.loss_window: list[float] = []
        #: losses of the steps since the last read, still on the device (read when logging)
        self._pending_losses: list[torch.Tensor] = []
        self._shown_loss = float("nan")
        self.metrics: dict[int, dict[str, float]] = {}
        self._loss_fn = self._compute_loss
        if config.compile:
            self._loss_fn = torch.compile(self._compute_loss)

    # -- setup -----------------------------------------------------------------------------
    def _check_images(self, config: PolicyConfigLike) -> None:
        for role, data in self._named_data():
            for camera in config.cameras:
                if camera not in data.arrays:
                    raise ValueError(f"{role} dataset has no '{camera}' images")
                shape = tuple(data.arrays[camera].shape[1:])
                expected = (config.image_size, config.image_size, 3)
                if shape != expected:
                    raise ValueError(f"{role} dataset's {camera} images are {shape}, the policy "
                                     f"expects image_size={config.image_size} → {expected}")

    def _named_data(self) -> list[tuple[str, WindowData]]:
        pairs = [("target", self.data.target), ("sim", self.data.sim), ("test", self.data.test)]
        return [(role, data) for role, data in pairs if data is not None]

    def _fit_normalizer(self) -> Normalizer:
        datasets = [self.data.target, self.data.sim, *self.data.normalizer_only]
        sources = [d.arrays for d in datasets if d is not None]
        return Normalizer.fit(sources, normalized_fields(self.policy_config))

    def _sampler(self, data: WindowData) -> SequenceSampler:
        pc = self.policy_config
        first_k = {key: pc.n_obs_steps for key in (*pc.cameras, *pc.lowdim_obs_keys)}
        return SequenceSampler(data, pc.horizon, pad_before=pc.n_obs_steps - 1,
                               pad_after=pc.n_action_steps - 1, first_k=first_k)

    def _build_samplers(self) -> None:
        alpha = self.config.alpha
        if alpha > 0 and self.data.target is None:
            raise ValueError(f"alpha={alpha} needs a target dataset")
        if alpha < 1 and self.data.sim is None:
            raise ValueError(f"alpha={alpha} needs a sim dataset")
        target, sim = self.data.target, self.data.sim
        self.target_windows = self._sampler(target) if target is not None and alpha > 0 else None
        self.sim_windows = self._sampler(sim) if sim is not None and alpha < 1 else None
        self.test_windows = self._sampler(self.data.test)
        if len(self.test_windows) == 0:
            raise ValueError("the test dataset has no windows")
        self.mixture = MixtureSampler(len(self.target_windows or ()),
                                      len(self.sim_windows or ()), alpha, self.config.seed)

    # -- one step --------------------------------------------------------------------------
    def _to_device(self, arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.ascontiguousarray(v)).to(self.device, non_blocking=True)
                for k, v in arrays.items()}

    def next_batch(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Draw one mixed batch: tensors on the device and the domain of each sample."""
        draw = self.mixture.draw(self.config.batch_size)
        parts: list[dict[str, np.ndarray]] = []
        domains: list[np.ndarray] = []
        keys = data_keys(self.policy_config)
        for domain, windows in ((TARGET_DOMAIN, self.target_windows),
                                (SIM_DOMAIN, self.sim_windows)):
            chosen = draw.indices[draw.domains == domain]
            if windows is not None and len(chosen):
                parts.append(windows.sample(chosen, keys))
                domains.append(np.full(len(chosen), domain))
        batch = {k: np.concatenate([p[k] for p in parts]) for k in keys}
        return self._to_device(batch), torch.from_numpy(np.concatenate(domains)).to(self.device)

    def _compute_loss(self, batch: dict[str, torch.Tensor], domains: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.config.bf16):
            embedding = self.policy.embed(batch, self.generator)
            code = self.strategy.domain_code(domains, self.generator)
            cond = self.policy.conditioning(embedding, code)
            denoising = self.policy.training_loss(batch, cond, self.generator).mean()
            regularizer = self.strategy.regularizer(embedding.float(), domains)
            auxiliary = getattr(self.policy, "auxiliary_loss", None)
            if auxiliary is not None:
                regularizer = regularizer + auxiliary(embedding, batch).mean()
        return denoising + regularizer, denoising, embedding

    def optimizer_step(self) -> torch.Tensor:
        """One optimizer step; returns the batch's denoising loss as a tensor on the device.

        Nothing in it waits for the device (no ``.item()``): the loss is read when logged.
        """
        batch, domains = self.next_batch()
        loss, denoising, embedding = self._loss_fn(batch, domains)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = None  # the gradients' global norm before any clipping
        if self.config.grad_clip_norm is not None:
            norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(),
                                                  self.config.grad_clip_norm, foreach=True)
        if self.tracker is not None and self.is_log_step(self.step + 1):
            self._step_lr = float(self.optimizer.param_groups[0]["lr"])
            self._grad_norm = norm if norm is not None else grad_norm(self.policy.parameters())
        self.optimizer.step()
        self.scheduler.step()
        self.ema.update(self.policy)
        self.strategy.after_step(embedding.float(), domains)
        self.step += 1
        return denoising.detach()

    def is_log_step(self, step: int) -> bool:
        """Whether ``step`` ends a ``log_every`` interval (the last step always does)."""
        return step % self.config.log_every == 0 or step == self.config.steps

    def train_step(self) -> float:
        """One optimizer step; returns the denoising loss of the batch (read from the device)."""
        return float(self.optimizer_step())

    def _read_losses(self) -> None:
        """Move the pending device losses into ``loss_window`` (one read for all of them)."""
        if self._pending_losses:
            self.loss_window.extend(torch.stack(self._pending_losses).float().tolist())
            self._pending_losses = []
            self._shown_loss = self.loss_window[-1]

    # -- the loop --------------------------------------------------------------------------
    def run(self, until: int | None = None) -> TrainResult:
        """Train to ``steps`` (resuming if possible); returns the checkpoints written.

        ``until`` stops earlier, after everything of step ``until`` (logging, a milestone) is
        done, on the full run's schedule: a later ``run()`` continues exactly as the
        uninterrupted run would (adaptive sweeps train in rungs this way).
        """
        self.resume()
        milestones = set(self.config.checkpoint_steps())
        end = self.config.steps if until is None else min(until, self.config.steps)
        try:
            self._train_to(end, milestones)
        finally:  # the heap's peak goes back to the kernel between trainings
            release_freed_memory()
        return TrainResult(self.root, sorted(milestones), dict(self.metrics), self._shown_loss)

    def _train_to(self, end: int, milestones: set[int]) -> None:
        """The loop of :meth:`run`: steps, logs, evaluations and checkpoints up to ``end``."""
        started, first_step = time.perf_counter(), self.step
        interval = (started, self.step)  # when and at which step the log interval began
        while self.step < end:
            self._pending_losses.append(self.optimizer_step())
            if self.step == first_step + 1:
                self._read_losses()  # the progress shows a loss from the first step on
            rate = (self.step - first_step) * self.config.batch_size / max(
                1e-9, time.perf_counter() - started)
            if self.on_progress is not None:  # the loss shown is the newest one read
                self.on_progress(Progress(self.step, self.config.steps, self._shown_loss, rate))
            if self.is_log_step(self.step):
                self._read_losses()
                train_loss = float(np.mean(self.loss_window))
                self._emit("train_loss", train_loss, self.step)
                self.loss_window = []
                if self.tracker is not None:
                    now = time.perf_counter()
                    self._track_interval(train_loss, self.step - interval[1], now - interval[0])
                    interval = (now, self.step)
            if self.step in milestones:
                self.metrics[self.step] = self.evaluate()
                for name, value in self.metrics[self.step].items():
                    self._emit(name, value, self.step)
                if self.tracker is not None:
                    self.tracker.log_scalars(self.step, {
                        f"eval/{name}": value for name, value in self.metrics[self.step].items()})
                    interval = (time.perf_counter(), self.step)  # the evaluation is no step
                self.save(milestone=True)
            elif self.step % self.config.save_every == 0:
                self.save(milestone=False)
        self._read_losses()

    def _emit(self, name: str, value: float, step: int) -> None:
        if self.on_metric is not None:
            self.on_metric(name, value, step)

    def _track_interval(self, train_loss: float, steps: int, seconds: float) -> None:
        """The tracker's scalars of the log interval that ended at this step."""
        assert self.tracker is not None
        values = {"train/loss": train_loss, "train/lr": self._step_lr}
        if self._grad_norm is not None:
            values["train/grad_norm"] = float(self._grad_norm)
            self._grad_norm = None
        if steps > 0 and seconds > 0:
            values["train/steps_per_s"] = steps / seconds
            values["train/samples_per_s"] = steps * self.config.batch_size / seconds
        self.tracker.log_scalars(self.step, values)

    # -- offline metrics -------------------------------------------------------------------
    def evaluation_windows(self) -> np.ndarray:
        """The fixed, evenly spaced test windows of the offline metrics."""
        n = len(self.test_windows)
        count = min(n, self.config.test_samples)
        return np.unique(np.linspace(0, n - 1, count).round().astype(np.int64))

    @torch.no_grad()
    def evaluate(self) -> dict[str, float]:
        """Offline metrics of the EMA policy on the target test windows (:func:`offline_metrics`)."""
        policy = cast(Policy, self.ema.averaged).eval()
        generator = torch.Generator().manual_seed(EVAL_SEED)
        windows = self.evaluation_windows()
        losses, errors, still = [], [], []
        keys = data_keys(self.policy_config)
        for start in range(0, len(windows), self.config.eval_batch_size):
            chunk = windows[start:start + self.config.eval_batch_size]
            batch = self._to_device(self.test_windows.sample(chunk, keys))
            embedding = policy.embed(batch)
            target = torch.full((len(chunk),), TARGET_DOMAIN, device=self.device)
            cond = policy.conditioning(embedding, policy.domain_code(target))
            losses.append(policy.training_loss(batch, cond, generator))
            uncond = None
            if self.policy_config.strategy.name == "cfg":
                drop = torch.ones(len(chunk), dtype=torch.bool, device=self.device)
                uncond = policy.conditioning(embedding, policy.domain_code(target, drop=drop))
            actions = policy.sample(cond, uncond=uncond, generator=generator,
                                    cfg_weight=self.policy_config.strategy.cfg_weight)
            predicted = policy.norm.unnormalize("action", actions)
            recorded = batch["action"].float()
            errors.append(((predicted - recorded) ** 2).mean(dim=(1, 2)))
            still.append(((stand_still_actions(batch, recorded.shape[1]) - recorded) ** 2)
                         .mean(dim=(1, 2)))
        return offline_metrics(torch.cat(losses), torch.cat(errors), torch.cat(still))

    # -- checkpoints -----------------------------------------------------------------------
    def _info(self) -> dict[str, Any]:
        return {"step": self.step, "steps": self.config.steps, "code_version": code_version(),
                "data": self.data_ids, "metrics": self.metrics.get(self.step, {}),
                "trainer": self.config.to_dict(), "tuning": self.tuning,
                POLICY_TUNING: tuning.choices(self.ema.averaged), "written_at": time.time()}

    def save(self, *, milestone: bool) -> Path:
        """Write the resumable state at the current step and point LATEST at it."""
        self._read_losses()
        optimizer_tensors, groups = optimizer_state(self.optimizer)
        strategy_tensors, strategy_data = self.strategy.state()
        tensors = {f"optimizer.{k}": v for k, v in optimizer_tensors.items()}
        tensors.update({f"strategy.{k}": v for k, v in strategy_tensors.items()})
        tensors["rng.generator"] = self.generator.get_state()
        tensors["rng.torch"] = torch.get_rng_state()
        state = {"step": self.step, "optimizer_groups": groups,
                 "scheduler": scheduler_state(self.scheduler),
                 "sampler": self.mixture.state_dict(), "ema_step": self.ema.step_count,
                 "strategy": strategy_data, "loss_window": self.loss_window,
                 "metrics": {str(k): v for k, v in self.metrics.items()},
                 "milestones": sorted(int(m) for m in self._kept_milestones(milestone)),
                 "tuning": self.tuning}
        folder = write_checkpoint(self.root / str(self.step), CheckpointContents(
            config=self.policy_config, normalizer=self.normalizer,
            ema_weights=self.ema.averaged.state_dict(), info=self._info(),
            model_weights=self.policy.state_dict(), state_tensors=tensors, state=state))
        previous = latest_checkpoint(self.root)
        write_latest_pointer(self.root, folder.name)
        if previous is not None and previous != folder:
            if int(previous.name) in self.config.checkpoint_steps():
                strip_training_state(previous)  # keep what evaluation needs, not 3x the weights
            else:
                shutil.rmtree(previous, ignore_errors=True)
        return folder

    def _kept_milestones(self, milestone: bool) -> list[int]:
        kept = [s for s in self.config.checkpoint_steps() if s < self.step]
        return [*kept, self.step] if milestone else kept

    def resume(self) -> bool:
        """Load the newest resumable state from the workdir, if any. Returns True if loaded."""
        folder = latest_checkpoint(self.root)
        if folder is None:
            return False
        contents = read_checkpoint(folder, with_state=True)
        state = contents.state or {}
        tensors = contents.state_tensors or {}
        if state.get("tuning") and hasattr(self.policy, "tune"):
            self.tuning = dict(state["tuning"])  # compute with the kernels the run started with
            tuning.apply(self.policy, self.tuning)
            tuning.apply(self.ema.averaged, self.tuning)
        self.policy.load_state_dict(contents.model_weights or {})
        self.ema.averaged.load_state_dict(contents.ema_weights)
        self.ema.step_count = int(state["ema_step"])
        load_optimizer_state(self.optimizer, _strip(tensors, "optimizer."),
                             state["optimizer_groups"])
        for group in self.optimizer.param_groups:  # states saved by other versions name theirs
            group.update(OPTIMIZER_KERNEL)
        match_state_layouts(self.optimizer)
        load_scheduler_state(self.scheduler, state["scheduler"])
        self.mixture.load_state_dict(state["sampler"])
        self.strategy.load_state(_strip(tensors, "strategy."), state["strategy"])
        self.generator.set_state(tensors["rng.generator"])
        torch.set_rng_state(tensors["rng.torch"])
        self.loss_window = list(state["loss_window"])
        self._pending_losses = []
        self.metrics = {int(k): v for k, v in state["metrics"].items()}
        self.step = int(state["step"])
        return True

    def checkpoint_dir(self, step: int) -> Path:
        """The workdir folder of a checkpoint step."""
        return self.root / str(step)


def match_state_layouts(optimizer: torch.optim.Optimizer) -> None:
    """Lay every per-parameter state tensor out in memory like its parameter.

    Saved states are contiguous (NCHW) while NHWC-stage weights are not, and the fused AdamW
    kernel walks a parameter, its gradient and its moments as flat memory alike: a moment in
    another layout would be updated with the wrong elements.
    """
    for group in optimizer.param_groups:
        for param in group["params"]:
            state = optimizer.state.get(param, {})
            for name, value in state.items():
                if (torch.is_tensor(value) and value.shape == param.shape
                        and value.stride() != param.stride()):
                    state[name] = torch.empty_like(param, dtype=value.dtype).copy_(value)


def grad_norm(parameters: Any) -> torch.Tensor | None:
    """The global L2 norm of the parameters' gradients (a device tensor, not read), or None
    when no parameter has one."""
    grads = [p.grad.detach() for p in parameters if p.grad is not None]
    if not grads:
        return None
    norms = torch.stack([torch.linalg.vector_norm(g.float()) for g in grads])
    return torch.linalg.vector_norm(norms)


def stand_still_actions(batch: dict[str, torch.Tensor], horizon: int) -> torch.Tensor:
    """The trivial baseline's chunk: the pusher stays where it is now (newest observation)."""
    pusher = batch["state"][:, -1, :2].float()
    return pusher[:, None, :].expand(-1, horizon, -1)


def offline_metrics(losses: torch.Tensor, errors: torch.Tensor, still: torch.Tensor,
                    ) -> dict[str, float]:
    """Means over the test windows with their standard errors, and the stand-still baseline.

    ``test_loss`` (ε-MSE in the policy's normalized units: shared by every α of a cell, and
    by every policy with the workspace normalizer), ``action_mse`` (m²,
    whole chunk) and ``stand_still_mse`` (the same error for a pusher that does not move);
    ``*_se`` is the standard error of the mean over the windows (what a bootstrap over test
    windows estimates). The windows and the noise are the same for every policy of a cell.
    """
    def mean_se(values: torch.Tensor) -> tuple[float, float]:
        values = values.double()
        n = values.numel()
        se = float(values.std(unbiased=True) / math.sqrt(n)) if n > 1 else float("nan")
        return float(values.mean()), se

    metrics = {}
    for name, values in (("test_loss", losses), ("action_mse", errors),
                         ("stand_still_mse", still)):
        metrics[name], metrics[f"{name}_se"] = mean_se(values)
    return metrics


def _strip(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k.removeprefix(prefix): v for k, v in tensors.items() if k.startswith(prefix)}
