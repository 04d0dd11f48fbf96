"""``$COTRAINCTL_TUNING``: what the start-up tuning (:mod:`cotrainctl.policy.tuning`) does for a
shape no cache knows. Apart from that module (which imports torch), so that ``cotrainctl run``
checks the variable before anything runs."""

from __future__ import annotations

from cotrainctl.errors import env_choice

#: environment variable choosing what :func:`~cotrainctl.policy.tuning.tune` does for a shape no
#: cache knows
MODE_ENV = "COTRAINCTL_TUNING"
#: the values of :data:`MODE_ENV` (the first is the default)
MODES: tuple[str, ...] = ("measure", "defaults", "off")


def tuning_mode() -> str:
    """``$COTRAINCTL_TUNING``: ``measure`` (unset or empty), ``defaults`` or ``off``."""
    return env_choice(MODE_ENV, MODES)
