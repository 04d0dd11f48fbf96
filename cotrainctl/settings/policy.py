"""The policy settings: the class, its size, what it observes, how it cotrains."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, field_validator, model_validator

from cotrainctl.errors import UsageError
from cotrainctl.policy.config import PRESET_IMAGE_SIZE, STRATEGIES, ObservationMode, Preset
from cotrainctl.policy.registry import (
    DEFAULT_POLICY_CLASS,
    POLICIES,
    check_policy_class,
    policy_class,
)
from cotrainctl.settings.common import MAX_IMAGE_SIZE, Settings, choices, known

#: the settings of the camera encoder (pixel policies of the diffusion class only)
VISION_FIELDS = ("encoder", "cameras", "crop_size", "slider_aux_weight")


class PolicyShape(Settings):
    """What sizes a policy's tasks: its preset and what it observes.

    They set a task's resource requests and time priors. A finetuning's params carry only
    these; the rest is in its parent."""

    preset: Preset = Field("paper", description="Model size preset.")
    observations: ObservationMode = Field(
        "pixels", description="What the policy observes: pixels (both cameras + pusher pose, "
                              "the paper) or state (pusher pose, slider pose and goal; no "
                              "cameras, no rendering: fast studies on a CPU).")


class PolicySettings(PolicyShape):
    """Which policy is trained, and how it cotrains.

    The recipe's ``policy:`` section (less the λ of a strategy, which the planner turns into
    the strategy's own weight) and part of the ``train`` task params. The fields left None take
    the preset's values; the planner names them in a task's params only when a recipe sets
    them, so that other tasks keep their ids."""

    # ``class`` is a Python keyword: the field is ``policy_class``, written ``class``
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    policy_class: str = Field(
        DEFAULT_POLICY_CLASS, alias="class",
        description="Policy class: diffusion (Diffusion Policy, the paper), act (action "
                    "chunking transformer with a CVAE) or one registered by a package under "
                    "the entry-point group cotrainctl.policies.",
        json_schema_extra=choices(POLICIES))
    strategy: str = Field("vanilla", description="Cotraining strategy.",
                          json_schema_extra=choices(STRATEGIES))
    cfg_drop_prob: float = Field(0.1, ge=0, lt=1, allow_inf_nan=False,
                                 description="CFG: domain-code dropout.")
    image_size: int | None = Field(None, gt=0, le=MAX_IMAGE_SIZE,
                                   description="Image size; default by preset.")
    down_dims: tuple[Annotated[int, Field(le=4096)], ...] | None = Field(
        None, min_length=1, max_length=5,
        description="U-Net channel widths, multiples of 8 (default by preset: tiny "
                    "[64, 128, 256], small [128, 256, 512], paper [256, 512, 1024]).")
    encoder: Literal["resnet18", "convnet"] | None = Field(
        None, description="Camera trunk (pixels): resnet18 (the paper's, the default) or "
                          "convnet (four convolutions downsampling 4x; CPU-sized, see "
                          "docs/policy.md).")
    cameras: tuple[Literal["overhead_camera", "wrist_camera"], ...] | None = Field(
        None, min_length=1, max_length=2,
        description="Cameras the policy sees (pixels; default both).")
    crop_size: int | None = Field(
        None, gt=0, le=MAX_IMAGE_SIZE,
        description="Side of the random (training) / centre (evaluation) crop; equal to the "
                    "image size: no crop. Default: 7/8 of the image size, as the paper.")
    slider_aux_weight: float | None = Field(
        None, ge=0, le=1000, allow_inf_nan=False,
        description="Pixels: weight of an auxiliary training loss regressing the slider pose "
                    "from the image features (training-time supervision from the demos; the "
                    "policy never observes the slider pose). Default 0: off.")

    @field_validator("down_dims")
    @classmethod
    def _down_dims(cls, value: tuple[int, ...] | None) -> tuple[int, ...] | None:
        if value is not None and any(d <= 0 or d % 8 for d in value):
            raise ValueError(f"down_dims must be positive multiples of 8, got {list(value)}")
        return value

    @field_validator("strategy")
    @classmethod
    def _strategy(cls, value: str) -> str:
        return known(STRATEGIES, value)

    @field_validator("policy_class")
    @classmethod
    def _policy_class(cls, value: str) -> str:
        return check_policy_class(value)

    @model_validator(mode="after")
    def _class_supports(self) -> PolicySettings:
        if self.policy_class == DEFAULT_POLICY_CLASS:
            return self
        try:
            entry = policy_class(self.policy_class)
        except UsageError as error:
            raise ValueError(str(error)) from None
        entry.check(self.strategy, self.observations)
        if self.down_dims is not None:
            raise ValueError(f"down_dims sets the diffusion U-Net; policy class "
                             f"'{self.policy_class}' has none")
        for name in VISION_FIELDS:
            if getattr(self, name) is not None:
                raise ValueError(f"{name} is a diffusion policy setting; policy class "
                                 f"'{self.policy_class}' has none")
        return self

    @model_validator(mode="after")
    def _vision(self) -> PolicySettings:
        if self.observations == "state":
            given = [name for name in VISION_FIELDS if getattr(self, name) is not None]
            if given:
                raise ValueError(f"{', '.join(given)} set(s) the camera encoder; observations "
                                 f"'state' have no cameras")
        elif self.crop_size is not None and self.crop_size > self.resolved_image_size():
            raise ValueError(f"crop_size ({self.crop_size}) must be <= the image size "
                             f"({self.resolved_image_size()})")
        return self

    def resolved_image_size(self) -> int:
        return self.image_size or PRESET_IMAGE_SIZE[self.preset]

    def overrides(self) -> dict[str, Any]:
        """The architecture settings given (the U-Net widths and the encoder's), each of which
        replaces the preset's value; none given: the preset as it is."""
        return {name: getattr(self, name) for name in ("down_dims", *VISION_FIELDS)
                if getattr(self, name) is not None}

    def policy_config(self, image_size: int | None, strategy: Any = None) -> Any:
        """The config of the policy these settings describe, as its class builds it from the
        preset and :meth:`overrides` (``image_size``: the data's image side, None for a state
        policy; ``strategy``: a :class:`~cotrainctl.policy.config.StrategyConfig`, by default
        this strategy's with its default weights). ValueError for settings that do not fit."""
        from cotrainctl.policy.config import StrategyConfig

        return policy_class(self.policy_class).config_from_preset(
            self.preset, image_size=image_size,
            strategy=strategy if strategy is not None else StrategyConfig(name=self.strategy),
            observations=self.observations, **self.overrides())
