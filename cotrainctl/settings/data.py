"""The data settings: how a dataset of demonstrations is generated or imported."""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from cotrainctl.settings.common import (
    MAX_DEMOS,
    MAX_IMAGE_SIZE,
    MAX_SEED,
    MAX_SHARDS,
    Demos,
    Settings,
    ShiftValue,
    choices,
    environments,
    known,
)

#: the experts' registry, read by path (as the environments are) when a name is checked or the
#: schema is made: the settings sit below the experts' package, which imports the analyses
EXPERT_NAMES = "cotrainctl.experts:EXPERTS"


class GeneratorSettings(Settings):
    """A generator of demonstrations: scenario, shifts, expert, seed, stream and sizes.

    Episode i of a generator is the same whatever the dataset it ends up in."""

    env: str = Field("target", description="Environment (sim, target, a registered one) or "
                                           "scenario YAML path.",
                     json_schema_extra=environments())
    expert: str | None = Field(
        None, description="Demonstrator: planner (sim), teleop (target; the planner's strategy "
                          "with human timing and noise), operator (a person's translate-turn-"
                          "tap strategy) or a registered one. Default by env.",
        json_schema_extra=choices(EXPERT_NAMES))
    seed: int = Field(0, ge=0, le=MAX_SEED,
                      description="Generator seed; episode i is drawn from the random "
                                  "stream (seed, stream, i).")
    stream: str | None = Field(
        None, description="Name of the random stream (default: the env name, so target and "
                          "sim data never share initial conditions); give two datasets the "
                          "same stream and seed to pair their episodes.")
    shard_size: int = Field(50, gt=0, le=MAX_DEMOS,
                            description="Episodes per generation task (shard).")
    shifts: dict[str, ShiftValue] = Field(
        default_factory=dict, description="Distribution shifts applied to the scenario; a shift "
                                          "that changes nothing (color_mean: 0) plans the "
                                          "tasks of no shift, and appearance-only shifts "
                                          "re-render the unshifted data.")
    image_size: int | None = Field(None, gt=0, le=MAX_IMAGE_SIZE,
                                   description="Rendered image size (pixels).")

    @field_validator("expert")
    @classmethod
    def _expert(cls, value: str | None) -> str | None:
        if value is None:
            return None
        from cotrainctl.registry import Registry, load_path

        experts = load_path(EXPERT_NAMES)
        assert isinstance(experts, Registry)
        return known(experts, value)

    def resolved_expert(self) -> str:
        """The expert named, else the env's: the planner in sim, teleoperation elsewhere."""
        if self.expert is not None:
            return self.expert
        return "planner" if self.env == "sim" else "teleop"


class DataSettings(GeneratorSettings):
    """A dataset: ``demos`` episodes of a generator, or an imported one (``path``).

    The recipe's ``datasets.target`` and ``datasets.sim`` are this model."""

    demos: Demos | list[Demos] | None = Field(
        None, description="Number of demonstrations; a list makes it a sweep axis.")
    path: str | None = Field(None, description="Import an existing zarr dataset from this path.")
    copy_data: bool = Field(False, description="Copy an imported dataset into the store.")

    @model_validator(mode="after")
    def _source(self) -> DataSettings:
        if self.path is None and self.demos is None:
            raise ValueError("give 'demos' (generate) or 'path' (import)")
        if isinstance(self.demos, list) and len(self.demos) == 0:
            raise ValueError("'demos' list is empty")
        most = max(self.demos) if isinstance(self.demos, list) else self.demos or 0
        if -(-most // self.shard_size) > MAX_SHARDS:
            raise ValueError(f"{most} demos in shards of {self.shard_size} make "
                             f"{-(-most // self.shard_size):,} generation tasks, more than "
                             f"{MAX_SHARDS:,}; raise shard_size")
        return self
