"""Policy classes by name: ``diffusion`` (the default), ``act`` and third-party ones.

Each entry is a :class:`PolicyClass`: its name, its config class (plain data, no torch), its
model class (a ``torch.nn.Module`` satisfying :class:`cotrainctl.policy.base.Policy`) and the
cotraining strategies and observation modes it supports. Built-in entries name their classes
as ``"module:attribute"`` paths, so that listing and checking names (recipe validation,
planning) imports no torch.

A package adds a policy class through the entry-point group ``cotrainctl.policies``::

    [project.entry-points."cotrainctl.policies"]
    my_policy = "my_package.policy:MyPolicy"

where the entry is either a :class:`PolicyClass` or the model class itself carrying
``name``, ``config_class`` and optionally ``strategies`` and ``observations`` attributes.
A recipe then selects it with ``policy: {class: my_policy}``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cotrainctl.errors import UsageError
from cotrainctl.policy.config import OBSERVATION_MODES, STRATEGIES
from cotrainctl.registry import Registry, load_path

#: the class of recipes, tasks and checkpoints that name none
DEFAULT_POLICY_CLASS = "diffusion"


@dataclass(frozen=True)
class PolicyClass:
    """One registered policy class.

    Attributes:
        name: the registry name (``policy.class`` in a recipe).
        config: the config class, or its ``"module:attribute"`` path.
        model: the model class, or its ``"module:attribute"`` path; built as
            ``model(config, normalizer)``.
        strategies: cotraining strategies it trains with (None: every registered one).
        observations: observation modes it supports.
        summary: one line for listings.
    """

    name: str
    config: str | type
    model: str | type
    #: None: every registered strategy (:data:`~cotrainctl.policy.config.STRATEGIES`)
    strategies: tuple[str, ...] | None = None
    observations: tuple[str, ...] = OBSERVATION_MODES
    summary: str = ""

    def config_class(self) -> Any:
        """The config class (imported on first use)."""
        return load_path(self.config) if isinstance(self.config, str) else self.config

    def model_class(self) -> Any:
        """The model class (imports torch)."""
        return load_path(self.model) if isinstance(self.model, str) else self.model

    def config_from_preset(self, preset: str, **options: Any) -> Any:
        """The config of a preset (``image_size``, ``strategy``, ``observations``, overrides)."""
        return self.config_class().from_preset(preset, **options)

    def config_from_dict(self, data: dict[str, Any]) -> Any:
        """A config from its ``to_dict`` form."""
        return self.config_class().from_dict(data)

    def build(self, config: Any, normalizer: Any) -> Any:
        """A fresh (untrained) policy of ``config`` with ``normalizer``."""
        return self.model_class()(config, normalizer)

    def check(self, strategy: str, observations: str) -> None:
        """ValueError naming what this class does not support."""
        strategies = self.strategies if self.strategies is not None else STRATEGIES.names()
        if strategy not in strategies:
            raise ValueError(f"strategy '{strategy}' is not available for policy class "
                             f"'{self.name}'; use one of {', '.join(strategies)}")
        if observations not in self.observations:
            raise ValueError(f"observations '{observations}' are not available for policy "
                             f"class '{self.name}'; use one of {', '.join(self.observations)}")


def _adapt(entry: object) -> PolicyClass:
    """A registry entry → :class:`PolicyClass` (a plugin may give the model class itself)."""
    if isinstance(entry, PolicyClass):
        return entry
    if isinstance(entry, type) and hasattr(entry, "name") and hasattr(entry, "config_class"):
        return PolicyClass(
            name=str(entry.name), config=entry.config_class, model=entry,
            strategies=tuple(getattr(entry, "strategies", ("vanilla",))),
            observations=tuple(getattr(entry, "observations", OBSERVATION_MODES)),
            summary=(entry.__doc__ or "").strip().splitlines()[0] if entry.__doc__ else "")
    raise UsageError(f"policy class entry {entry!r} is neither a PolicyClass nor a class with "
                     "'name' and 'config_class' attributes")


POLICIES: Registry[PolicyClass] = Registry(
    "policy class", "cotrainctl.policies",
    builtins={
        "diffusion": PolicyClass(
            "diffusion", "cotrainctl.policy.config:PolicyConfig",
            "cotrainctl.policy.model:DiffusionPolicy",
            summary="Diffusion Policy: temporal U-Net denoiser, DDPM training, DDIM sampling"),
        "act": PolicyClass(
            "act", "cotrainctl.policy.config:ActConfig", "cotrainctl.policy.act:ActPolicy",
            strategies=("vanilla", "one_hot"),
            summary="ACT: action chunking transformer with a CVAE (L1 + KL)"),
    },
    adapt=_adapt)


def policy_class(name: str) -> PolicyClass:
    """The entry ``name``; :class:`UsageError` listing the known names when unknown."""
    return POLICIES.get(name)


def check_policy_class(name: str) -> str:
    """``name`` if registered, else ValueError listing the known names (for validators)."""
    return POLICIES.check(name)


def class_name_of(config: Any) -> str:
    """The registry name of the class a config builds (``diffusion`` when it says none)."""
    return str(getattr(config, "policy_class", DEFAULT_POLICY_CLASS))


def build_policy(config: Any, normalizer: Any) -> Any:
    """A fresh policy of the class ``config`` belongs to."""
    return policy_class(class_name_of(config)).build(config, normalizer)


def config_from_dict(data: dict[str, Any], name: str | None = None) -> Any:
    """A stored config of class ``name`` (default ``diffusion``) from its ``to_dict`` form."""
    return policy_class(name or DEFAULT_POLICY_CLASS).config_from_dict(data)
