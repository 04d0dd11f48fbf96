"""Diffusion-policy and cotraining-strategy configuration. Imports no torch.

A :class:`PolicyConfig` fixes everything needed to rebuild a policy from its weights: the
vision encoders, the temporal U-Net, the diffusion schedule, the horizons and the cotraining
strategy (which decides whether a domain code is part of the conditioning). It round-trips
through JSON (``to_dict``/``from_dict``) and is stored next to every checkpoint.

Presets:

* ``paper`` — the sizes of the paper's configs: two width-64 ResNet18s, U-Net (256, 512, 1024),
  diffusion-step embedding 128, 128² images cropped to 112².
* ``small`` — width-32 ResNet18s, U-Net (128, 256, 512), 64² images cropped to 56².
* ``tiny`` — width-16 ResNet18s, U-Net (64, 128, 256), 48² images cropped to 42²; a training
  step at batch 64 takes about half a second on one CPU core.

Observations are ``pixels`` (the paper: both cameras plus the pusher pose) or ``state`` (pusher
pose, slider pose and goal, no cameras: the low-dimensional diffusion policy of
diffusion_policy's ``*_lowdim`` workspaces). State policies share the denoiser, the schedule,
the strategies and the checkpoints; their presets set the U-Net only:

* ``paper`` — U-Net (256, 512, 1024), step embedding 128 (diffusion_policy's Push-T lowdim);
* ``small`` — U-Net (128, 256, 512), step embedding 128;
* ``tiny`` — U-Net (64, 128, 256), step embedding 64.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar, Literal, Self, get_args

# domain labels used throughout training and evaluation (defined in cotrainctl.domains)
from cotrainctl.domains import SIM_DOMAIN, TARGET_DOMAIN, check_alpha  # noqa: F401
from cotrainctl.registry import Registry

ObservationMode = Literal["pixels", "state"]
OBSERVATION_MODES: tuple[str, ...] = get_args(ObservationMode)
CAMERAS: tuple[str, ...] = ("overhead_camera", "wrist_camera")
#: fraction of the stored image side kept by the crop (the paper: 112 of 128)
CROP_FRACTION = 0.875


#: the :class:`StrategyConfig` fields a strategy's λ (the recipe's ``policy.loss_weight``) may set
LOSS_WEIGHT_FIELDS: tuple[str, ...] = ("mmd_lambda", "adversarial_lambda")


@dataclass(frozen=True)
class StrategyInfo:
    """A cotraining strategy as recipes, the planner and the trainer see it.

    Attributes:
        implementation: ``"module:Class"`` of its :class:`cotrainctl.train.strategies.Strategy`
            subclass (imported only to train, so listing strategies never imports torch).
        domain_code: the domain code is part of the denoiser's conditioning.
        guidance: classifier-free guidance: trains with ``cfg_drop_prob`` and is evaluated
            at the recipe's ``eval.cfg_weight``.
        loss_weight: the :class:`StrategyConfig` field (one of :data:`LOSS_WEIGHT_FIELDS`) the
            recipe's ``policy.loss_weight`` sets; a recipe must give it then.
        description: one line for the recipe reference.
    """

    implementation: str
    domain_code: bool = False
    guidance: bool = False
    loss_weight: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if self.loss_weight is not None and self.loss_weight not in LOSS_WEIGHT_FIELDS:
            raise ValueError(f"StrategyInfo.loss_weight must be one of "
                             f"{', '.join(LOSS_WEIGHT_FIELDS)} or None; got {self.loss_weight!r}")


def _strategy_info(entry: object) -> StrategyInfo:
    if not isinstance(entry, StrategyInfo):
        raise TypeError(f"a cotraining strategy entry must be a StrategyInfo, got "
                        f"{type(entry).__name__}")
    return entry


#: the cotraining strategies by name; entry-point group ``cotrainctl.strategies`` (an entry
#: names a :class:`StrategyInfo`)
STRATEGIES: Registry[StrategyInfo] = Registry(
    "cotraining strategy", "cotrainctl.strategies", adapt=_strategy_info, builtins={
        "vanilla": StrategyInfo("cotrainctl.train.strategies:Strategy",
                                description="plain α-mixing"),
        "one_hot": StrategyInfo("cotrainctl.train.strategies:OneHotStrategy", domain_code=True,
                                description="condition the denoiser on the domain"),
        "cfg": StrategyInfo("cotrainctl.train.strategies:CfgStrategy", domain_code=True,
                            guidance=True, description="one-hot code dropped at random; "
                                                       "classifier-free guidance at inference"),
        "mmd": StrategyInfo("cotrainctl.train.strategies:MmdStrategy", loss_weight="mmd_lambda",
                            description="λ·MMD² between target and sim embeddings"),
        "adversarial": StrategyInfo("cotrainctl.train.strategies:AdversarialStrategy",
                                    loss_weight="adversarial_lambda",
                                    description="−λ·BCE of a domain discriminator"),
    })




@dataclass(frozen=True)
class StrategyConfig:
    """How sim and target data are combined beyond mixing.

    Attributes:
        name: a name in :data:`STRATEGIES` (``vanilla``, ``one_hot``, ``cfg``, ``mmd``,
            ``adversarial`` and the registered ones).
        cfg_drop_prob: probability of dropping the domain code in training (``cfg``).
        cfg_weight: guidance weight w used at inference when the caller gives none (``cfg``):
            ε = (1 + w)·ε(c) − w·ε(∅).
        mmd_lambda: weight of the MMD term (``mmd``).
        mmd_bandwidths: RBF bandwidth multipliers of the data-derived base (``mmd``).
        adversarial_lambda: weight of the discriminator term (``adversarial``).
        discriminator_hidden: hidden widths of the MLP discriminator (``adversarial``).
        discriminator_lr: learning rate of the discriminator's AdamW (``adversarial``).
    """

    name: str = "vanilla"
    cfg_drop_prob: float = 0.1
    cfg_weight: float = 0.0
    mmd_lambda: float = 0.01
    mmd_bandwidths: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0)
    adversarial_lambda: float = 0.01
    discriminator_hidden: tuple[int, ...] = (64, 64)
    discriminator_lr: float = 1e-4

    @property
    def uses_domain_code(self) -> bool:
        """True when the domain code is part of the denoiser's conditioning."""
        return STRATEGIES.get(self.name).domain_code

    def validate(self) -> StrategyConfig:
        """Check every field; raise ValueError naming the first bad one. Returns self."""
        if self.name not in STRATEGIES:
            raise ValueError(f"strategy.name must be one of {', '.join(STRATEGIES)}; "
                             f"got {self.name!r}")
        if not 0.0 <= self.cfg_drop_prob < 1.0:
            raise ValueError(f"strategy.cfg_drop_prob must be in [0, 1); got {self.cfg_drop_prob}")
        if self.cfg_weight < 0:
            raise ValueError(f"strategy.cfg_weight must be >= 0; got {self.cfg_weight}")
        for name in ("mmd_lambda", "adversarial_lambda"):
            if getattr(self, name) < 0:
                raise ValueError(f"strategy.{name} must be >= 0; got {getattr(self, name)}")
        if not self.mmd_bandwidths or any(b <= 0 for b in self.mmd_bandwidths):
            raise ValueError("strategy.mmd_bandwidths must be a non-empty list of positive "
                             f"numbers; got {list(self.mmd_bandwidths)}")
        if not self.discriminator_hidden or any(h <= 0 for h in self.discriminator_hidden):
            raise ValueError("strategy.discriminator_hidden must be a non-empty list of "
                             f"positive widths; got {list(self.discriminator_hidden)}")
        if self.discriminator_lr <= 0:
            raise ValueError(f"strategy.discriminator_lr must be > 0; got {self.discriminator_lr}")
        return self


@dataclass(frozen=True)
class VisionFields:
    """The fields every policy config starts with, in this order: its preset, what it observes,
    and its cameras (image and crop side, which cameras, the ResNet's width)."""

    preset: str = "tiny"
    observations: ObservationMode = "pixels"
    image_size: int = 48
    crop_size: int = 42
    cameras: tuple[str, ...] = CAMERAS
    resnet_width: int = 16


class _ChunkPolicyConfig(ABC):
    """What the policy configs share (mixed into each frozen dataclass; it adds no fields).

    A subclass is a dataclass over :class:`VisionFields`, declares ``n_obs_steps``,
    ``horizon``, ``n_action_steps`` and ``strategy`` as fields, and sets the class attributes
    below.
    """

    #: how error messages name the config (``unknown {label} field(s)``)
    _label: ClassVar[str]
    #: fields that must be > 0
    _positive: ClassVar[tuple[str, ...]]
    #: list-valued fields (JSON lists become tuples again in :meth:`from_dict`)
    _tuple_fields: ClassVar[tuple[str, ...]] = ("cameras",)
    #: the smallest ResNet18 feature-map side the policy can use, and what to say below it
    _min_feature_side: ClassVar[int] = 1
    _small_crop: ClassVar[str] = "policy.crop_size {crop} is too small for a ResNet18"

    preset: str
    observations: str
    image_size: int
    crop_size: int
    cameras: tuple[str, ...]
    resnet_width: int
    n_obs_steps: int
    horizon: int
    n_action_steps: int
    strategy: StrategyConfig

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_preset(cls, preset: str, *, image_size: int | None = None,
                    strategy: StrategyConfig | None = None, observations: str = "pixels",
                    **overrides: Any) -> Self:
        """A preset's config; ``image_size`` derives the crop; other fields may be overridden."""
        if preset not in PRESETS:
            raise ValueError(f"policy.preset must be one of {', '.join(sorted(PRESETS))}; got {preset!r}")
        if observations not in OBSERVATION_MODES:
            raise ValueError(f"policy.observations must be one of "
                             f"{', '.join(OBSERVATION_MODES)}; got {observations!r}")
        values = cls._preset_values(preset, observations)
        if observations != "state" and image_size is not None:
            values["image_size"] = image_size
            values["crop_size"] = crop_for(image_size)
        values.update(overrides)
        unknown = sorted(set(values) - {f.name for f in fields(cls)})  # type: ignore[arg-type]
        if unknown:
            raise ValueError(f"unknown {cls._label} field(s): {', '.join(unknown)}")
        return cls(strategy=strategy or StrategyConfig(),  # type: ignore[call-arg]
                   **values).validate()

    @classmethod
    @abstractmethod
    def _preset_values(cls, preset: str, observations: str) -> dict[str, Any]:
        """The fields a preset sets for an observation mode."""

    # -- derived sizes -----------------------------------------------------------------------
    @property
    def domain_code_dim(self) -> int:
        """Width of the domain code in the conditioning (0 when the strategy uses none)."""
        return 2 if self.strategy.uses_domain_code else 0

    @property
    def uses_slider_aux(self) -> bool:
        """True when training regresses the slider pose from the image features (a config
        without ``slider_aux_weight``, ACT's, never does)."""
        return float(getattr(self, "slider_aux_weight", 0.0)) > 0

    @property
    def uses_state(self) -> bool:
        """True when the policy observes the slider pose instead of camera images."""
        return self.observations == "state"

    @property
    def lowdim_obs_keys(self) -> tuple[str, ...]:
        """Low-dimensional observation fields, in embedding order."""
        return ("state", "target", "slider_state") if self.uses_state else ("state", "target")

    @property
    @abstractmethod
    def embedding_dim(self) -> int:
        """Width of the observation embedding (each subclass says how it is made)."""

    @property
    def global_cond_dim(self) -> int:
        """Width of the conditioning: the embedding plus the domain code."""
        return self.embedding_dim + self.domain_code_dim

    # -- checks and JSON ---------------------------------------------------------------------
    @abstractmethod
    def validate(self) -> Self:
        """Check every field and the cross-field rules; raise ValueError. Returns self."""

    def _validate_observations(self) -> None:
        """The positive fields, the observation mode and the cameras and crops it needs."""
        for name in self._positive:
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"policy.{name} must be > 0; got {getattr(self, name)}")
        if self.observations not in OBSERVATION_MODES:
            raise ValueError(f"policy.observations must be one of "
                             f"{', '.join(OBSERVATION_MODES)}; got {self.observations!r}")
        if self.uses_state:
            if self.cameras:
                raise ValueError("policy.cameras must be empty with observations 'state'; got "
                                 f"{list(self.cameras)}")
            return
        if self.crop_size > self.image_size:
            raise ValueError(f"policy.crop_size ({self.crop_size}) must be <= policy.image_size "
                             f"({self.image_size})")
        encoder = getattr(self, "encoder", "resnet18")
        if encoder not in ENCODERS:
            raise ValueError(f"policy.encoder must be one of {', '.join(ENCODERS)}; "
                             f"got {encoder!r}")
        if feature_map_side(self.crop_size, encoder) < self._min_feature_side:
            raise ValueError(self._small_crop.format(crop=self.crop_size))
        if not self.cameras:
            raise ValueError("policy.cameras must name at least one camera")
        if self.resnet_width % 16:
            raise ValueError(f"policy.resnet_width must be a multiple of 16 (GroupNorm uses "
                             f"channels/16 groups); got {self.resnet_width}")

    def _validate_chunk(self) -> None:
        """The executed actions fit the predicted chunk after the observation window."""
        if self.n_action_steps + self.n_obs_steps - 1 > self.horizon:
            raise ValueError(f"policy.n_action_steps ({self.n_action_steps}) + n_obs_steps - 1 "
                             f"must be <= horizon ({self.horizon})")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        return asdict(self)  # type: ignore[call-overload, no-any-return]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        data = dict(data)
        strategy_data = dict(data.pop("strategy", {}))
        unknown = sorted(set(data) - {f.name for f in fields(cls)})  # type: ignore[arg-type]
        if unknown:
            raise ValueError(f"unknown {cls._label} field(s): {', '.join(unknown)}")
        strategy = _strategy_from_dict(strategy_data)
        for name in cls._tuple_fields:
            if name in data:
                data[name] = tuple(data[name])
        return cls(strategy=strategy, **data).validate()  # type: ignore[call-arg]


@dataclass(frozen=True)
class PolicyConfig(_ChunkPolicyConfig, VisionFields):
    """Architecture, horizons and diffusion schedule of one diffusion policy.

    Attributes:
        preset: the preset the sizes came from (informational once overridden).
        observations: ``pixels`` (cameras + pusher pose + goal) or ``state`` (pusher pose,
            slider pose and goal; no cameras).
        image_size: side of the stored (square) camera images, in pixels.
        crop_size: side of the random (training) / centre (evaluation) crop.
        cameras: camera keys, one encoder each (none with ``state`` observations).
        encoder: camera trunk, ``resnet18`` (the paper) or ``convnet`` (four convolutions
            downsampling 4×: a CPU-sized encoder whose keypoints still resolve the T at 56²).
        resnet_width: channels of the first trunk stage (64 in the standard ResNet18; the
            convnet's first layer, its others have twice as many).
        keypoints: spatial-softmax keypoints per camera (features = 2 × keypoints).
        slider_aux_weight: weight of an auxiliary training loss (pixels only): a linear head
            regresses the slider pose (x, y, cos θ, sin θ, normalized) from each observation
            step's features. Training-time supervision of the encoder from the demos' recorded
            slider pose; the policy never observes the slider pose (0: off).
        down_dims: channel widths of the U-Net levels.
        kernel_size: temporal convolution kernel of the U-Net.
        n_groups: GroupNorm groups in the U-Net.
        diffusion_step_embed_dim: size of the sinusoidal diffusion-step embedding.
        n_obs_steps: observation horizon.
        horizon: predicted actions per chunk.
        n_action_steps: executed actions per chunk.
        state_dim: pusher pose (x, y, θ).
        target_dim: goal slider pose (x, y, θ).
        slider_dim: slider pose (x, y, θ), observed with ``state`` observations only; it enters
            the embedding as (x, y, cos θ, sin θ).
        action_dim: next pusher (x, y).
        num_train_timesteps: DDPM steps in training.
        num_inference_steps: DDIM steps at inference.
        beta_schedule: diffusers beta schedule name.
        clip_sample: clip denoised samples to [-1, 1].
        strategy: the cotraining strategy (decides the domain-code conditioning).
    """

    #: the policy registry's name of the class this config builds
    policy_class: ClassVar[str] = "diffusion"
    _label: ClassVar[str] = "policy config"
    _positive: ClassVar[tuple[str, ...]] = (
        "image_size", "crop_size", "resnet_width", "keypoints", "kernel_size", "n_groups",
        "diffusion_step_embed_dim", "n_obs_steps", "horizon", "n_action_steps",
        "num_train_timesteps", "num_inference_steps")
    _tuple_fields: ClassVar[tuple[str, ...]] = ("cameras", "down_dims")
    #: spatial softmax over a 1×1 map is constant
    _min_feature_side: ClassVar[int] = 2
    _small_crop: ClassVar[str] = (
        "policy.crop_size {crop} leaves a 1x1 ResNet18 feature map (the trunk downsamples "
        "32x), where spatial softmax is constant; use crop_size >= 33 (image_size >= 38)")

    keypoints: int = 16
    encoder: str = "resnet18"
    slider_aux_weight: float = 0.0
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 64
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    state_dim: int = 3
    target_dim: int = 3
    slider_dim: int = 3
    action_dim: int = 2
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    strategy: StrategyConfig = field(default_factory=StrategyConfig)

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def _preset_values(cls, preset: str, observations: str) -> dict[str, Any]:
        if observations == "state":
            return {"preset": preset, "observations": "state", "cameras": (),
                    **_STATE_PRESET_FIELDS[preset]}
        return {"preset": preset, **_PRESET_FIELDS[preset]}

    # -- derived sizes -----------------------------------------------------------------------
    @property
    def feature_dim_per_step(self) -> int:
        """Observation features per step: cameras (or the slider pose) + pusher pose + goal."""
        slider = self.slider_dim + 1 if self.uses_state else 0  # θ enters as cos θ, sin θ
        return (len(self.cameras) * 2 * self.keypoints + self.state_dim + self.target_dim
                + slider)

    @property
    def embedding_dim(self) -> int:
        """Width of the observation embedding (all observation steps, no domain code)."""
        return self.n_obs_steps * self.feature_dim_per_step

    # -- checks ------------------------------------------------------------------------------
    def validate(self) -> PolicyConfig:
        """Check every field and the cross-field rules; raise ValueError. Returns self."""
        self._validate_observations()
        if not self.down_dims or any(d <= 0 or d % self.n_groups for d in self.down_dims):
            raise ValueError(f"policy.down_dims must be positive multiples of n_groups "
                             f"({self.n_groups}); got {list(self.down_dims)}")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"policy.kernel_size must be odd; got {self.kernel_size}")
        factor = 2 ** (len(self.down_dims) - 1)
        if self.horizon % factor:
            raise ValueError(f"policy.horizon ({self.horizon}) must be divisible by "
                             f"2^(len(down_dims)-1) = {factor}")
        self._validate_chunk()
        if self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(f"policy.num_inference_steps ({self.num_inference_steps}) must be "
                             f"<= num_train_timesteps ({self.num_train_timesteps})")
        if self.beta_schedule not in ("squaredcos_cap_v2", "linear", "scaled_linear"):
            raise ValueError("policy.beta_schedule must be one of squaredcos_cap_v2, linear, "
                             f"scaled_linear; got {self.beta_schedule!r}")
        if not 0.0 <= self.slider_aux_weight < 1e6:
            raise ValueError(f"policy.slider_aux_weight must be in [0, 1e6); got "
                             f"{self.slider_aux_weight}")
        if self.slider_aux_weight and self.uses_state:
            raise ValueError("policy.slider_aux_weight is for pixel policies (a state policy "
                             "observes the slider pose)")
        self.strategy.validate()
        return self



def crop_for(image_size: int) -> int:
    """The crop side for a stored image side (112 for 128, as in the paper)."""
    if image_size <= 0:
        raise ValueError(f"image_size must be > 0; got {image_size}")
    return max(1, int(round(image_size * CROP_FRACTION)))


#: camera trunks (:mod:`cotrainctl.policy.vision`) and their stride-2 stages
ENCODERS: dict[str, int] = {"resnet18": 5, "convnet": 2}


def feature_map_side(crop_size: int, encoder: str = "resnet18") -> int:
    """Side of a camera trunk's output for a square input (ResNet18: five stride-2 stages;
    convnet: two)."""
    side = crop_size
    for _ in range(ENCODERS[encoder]):
        side = (side + 1) // 2
    return side


_PRESET_FIELDS: dict[str, dict[str, Any]] = {
    "paper": {"image_size": 128, "crop_size": 112, "resnet_width": 64, "keypoints": 32,
              "down_dims": (256, 512, 1024), "diffusion_step_embed_dim": 128},
    "small": {"image_size": 64, "crop_size": 56, "resnet_width": 32, "keypoints": 32,
              "down_dims": (128, 256, 512), "diffusion_step_embed_dim": 128},
    "tiny": {"image_size": 48, "crop_size": 42, "resnet_width": 16, "keypoints": 16,
             "down_dims": (64, 128, 256), "diffusion_step_embed_dim": 64},
}

#: the model-size presets (smallest first), and the image side each renders at when a recipe
#: does not say
PRESETS: tuple[str, ...] = tuple(sorted(_PRESET_FIELDS,
                                        key=lambda name: _PRESET_FIELDS[name]["image_size"]))
PRESET_IMAGE_SIZE: dict[str, int] = {name: int(values["image_size"])
                                     for name, values in _PRESET_FIELDS.items()}
Preset = Literal[PRESETS]  # type: ignore[valid-type]

#: state-observation presets: the U-Net only (no vision fields)
_STATE_PRESET_FIELDS: dict[str, dict[str, Any]] = {
    "paper": {"down_dims": (256, 512, 1024), "diffusion_step_embed_dim": 128},
    "small": {"down_dims": (128, 256, 512), "diffusion_step_embed_dim": 128},
    "tiny": {"down_dims": (64, 128, 256), "diffusion_step_embed_dim": 64},
}


#: strategies an ACT policy trains with (the others act on a denoiser's conditioning or on a
#: fixed-width embedding that ACT's token sequence is not)
ACT_STRATEGIES: tuple[str, ...] = ("vanilla", "one_hot")


@dataclass(frozen=True)
class ActConfig(_ChunkPolicyConfig, VisionFields):
    """Architecture and horizons of one ACT policy (action chunking transformer with a CVAE).

    ACT (Zhao et al. 2023, as LeRobot implements it) encodes the observation as tokens — one
    per camera feature-map cell of a ResNet18, one for the pusher pose and goal, one for the
    slider pose (``state`` observations), one for the CVAE latent and, with ``one_hot``, one
    for the domain code — runs a transformer encoder over them and a transformer decoder with
    ``horizon`` learned queries that regress the action chunk. In training a transformer
    encoder over [CLS, pusher pose and goal, the action chunk] gives the latent's posterior;
    at inference the latent is the prior's mean (zero). Loss: L1 on the normalized chunk plus
    ``kl_weight`` × KL(posterior ‖ N(0, I)).

    Attributes:
        preset: the preset the sizes came from.
        observations: ``pixels`` or ``state`` (as :class:`PolicyConfig`).
        image_size: side of the stored camera images.
        crop_size: side of the random (training) / centre (evaluation) crop.
        cameras: camera keys (one shared ResNet18, as in LeRobot; none with ``state``).
        resnet_width: channels of the first ResNet18 stage.
        dim_model: width of every transformer token.
        n_heads: attention heads.
        dim_feedforward: hidden width of the transformer MLPs.
        n_encoder_layers: layers of the observation encoder.
        n_decoder_layers: layers of the action decoder.
        n_vae_encoder_layers: layers of the CVAE's encoder over the action chunk.
        latent_dim: size of the CVAE latent.
        dropout: dropout in the transformers.
        kl_weight: weight β of the KL term (10 in the ACT paper and LeRobot).
        use_vae: train with the CVAE (else the latent is always zero: plain L1 regression).
        n_obs_steps: observation horizon (1 in ACT).
        horizon: predicted actions per chunk (ACT's chunk size).
        n_action_steps: executed actions per chunk.
        state_dim, target_dim, slider_dim, action_dim: as in :class:`PolicyConfig`.
        strategy: the cotraining strategy (``vanilla`` or ``one_hot``).
    """

    policy_class: ClassVar[str] = "act"
    _label: ClassVar[str] = "ACT config"
    _positive: ClassVar[tuple[str, ...]] = (
        "image_size", "crop_size", "resnet_width", "dim_model", "n_heads", "dim_feedforward",
        "n_encoder_layers", "n_decoder_layers", "n_vae_encoder_layers", "latent_dim",
        "n_obs_steps", "horizon", "n_action_steps")

    dim_model: int = 64
    n_heads: int = 4
    dim_feedforward: int = 256
    n_encoder_layers: int = 2
    n_decoder_layers: int = 1
    n_vae_encoder_layers: int = 2
    latent_dim: int = 16
    dropout: float = 0.1
    kl_weight: float = 10.0
    use_vae: bool = True
    n_obs_steps: int = 1
    horizon: int = 16
    n_action_steps: int = 8
    state_dim: int = 3
    target_dim: int = 3
    slider_dim: int = 3
    action_dim: int = 2
    strategy: StrategyConfig = field(default_factory=StrategyConfig)

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def _preset_values(cls, preset: str, observations: str) -> dict[str, Any]:
        values: dict[str, Any] = {"preset": preset, "observations": observations,
                                  **_ACT_PRESET_FIELDS[preset]}
        if observations == "state":
            for name in ("image_size", "crop_size", "resnet_width"):
                values.pop(name)
            values["cameras"] = ()
        return values

    # -- derived sizes ---------------------------------------------------------------------
    @property
    def feature_side(self) -> int:
        """Side of the ResNet18 feature map: tokens per camera = side²."""
        return feature_map_side(self.crop_size) if self.cameras else 0

    @property
    def tokens_per_step(self) -> int:
        """Observation tokens per observation step: camera cells, pusher pose, slider pose."""
        return len(self.cameras) * self.feature_side ** 2 + 1 + int(self.uses_state)

    @property
    def embedding_dim(self) -> int:
        """Width of the flattened observation tokens (what ``embed`` returns)."""
        return self.n_obs_steps * self.tokens_per_step * self.dim_model

    # -- checks ------------------------------------------------------------------------------
    def validate(self) -> ActConfig:
        """Check every field and the cross-field rules; raise ValueError. Returns self."""
        self._validate_observations()
        if self.dim_model % self.n_heads:
            raise ValueError(f"policy.dim_model ({self.dim_model}) must be a multiple of "
                             f"policy.n_heads ({self.n_heads})")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"policy.dropout must be in [0, 1); got {self.dropout}")
        if self.kl_weight < 0:
            raise ValueError(f"policy.kl_weight must be >= 0; got {self.kl_weight}")
        self._validate_chunk()
        self.strategy.validate()
        if self.strategy.name not in ACT_STRATEGIES:
            raise ValueError(f"strategy '{self.strategy.name}' is not available for policy "
                             f"class 'act'; use one of {', '.join(ACT_STRATEGIES)}")
        return self


def _strategy_from_dict(data: dict[str, Any]) -> StrategyConfig:
    bad = sorted(set(data) - {f.name for f in fields(StrategyConfig)})
    if bad:
        raise ValueError(f"unknown strategy field(s): {', '.join(bad)}")
    for name in ("mmd_bandwidths", "discriminator_hidden"):
        if name in data:
            data[name] = tuple(data[name])
    return StrategyConfig(**data)


#: ACT presets. ``paper`` is LeRobot's ACTConfig (dim 512, 8 heads, MLP 3200, 4 encoder
#: layers, 1 decoder layer, 4 CVAE-encoder layers, latent 32, dropout 0.1, KL weight 10) on
#: the diffusion paper preset's images; its chunk is ACT's 2 s (100 steps at ALOHA's 50 Hz)
#: at this platform's 10 Hz, all of it executed, as LeRobot executes its whole chunk.
#: ``small`` and ``tiny`` shrink the transformer by 2× and 8× in width (and tiny to 2 + 2
#: layers; ResNet18 widths and images as the diffusion presets') and keep the diffusion
#: presets' horizons (16 predicted, 8 executed), so that both classes replan at the same rate
#: in a comparison.
_ACT_PRESET_FIELDS: dict[str, dict[str, Any]] = {
    "paper": {"image_size": 128, "crop_size": 112, "resnet_width": 64, "dim_model": 512,
              "n_heads": 8, "dim_feedforward": 3200, "n_encoder_layers": 4,
              "n_decoder_layers": 1, "n_vae_encoder_layers": 4, "latent_dim": 32,
              "horizon": 20, "n_action_steps": 20},
    "small": {"image_size": 64, "crop_size": 56, "resnet_width": 32, "dim_model": 256,
              "n_heads": 8, "dim_feedforward": 1024, "n_encoder_layers": 4,
              "n_decoder_layers": 1, "n_vae_encoder_layers": 4, "latent_dim": 32,
              "horizon": 16, "n_action_steps": 8},
    "tiny": {"image_size": 48, "crop_size": 42, "resnet_width": 16, "dim_model": 64,
             "n_heads": 4, "dim_feedforward": 256, "n_encoder_layers": 2,
             "n_decoder_layers": 1, "n_vae_encoder_layers": 2, "latent_dim": 16,
             "horizon": 16, "n_action_steps": 8},
}
