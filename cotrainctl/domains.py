"""The two data domains of cotraining, as the integer codes batches carry, and the mixing ratio.

A neutral module (no imports): the samplers (``data.mixture``) label each sample with its
domain and the policy and trainers (``policy``, ``train``) read the labels, so neither package
has to import the other for them. The one check of a mixing ratio α (:func:`check_alpha`) and
the natural ratio (:func:`natural_alpha`) live here too, used by recipes, configs and samplers.
"""

#: a sample from the target domain (real or target-sim demos)
TARGET_DOMAIN = 0
#: a sample from the simulation domain
SIM_DOMAIN = 1


def check_alpha(value: float, name: str = "alpha", *, open_interval: bool = False,
                alternative: str = "") -> float:
    """The one check of a mixing ratio α (P(sample from target)): in [0, 1], or in (0, 1) with
    ``open_interval``; ``ValueError`` naming ``name`` (and the ``alternative`` a caller also
    accepts, e.g. ``'natural'``) otherwise. Pydantic validators and configs use it."""
    inside = 0.0 < value < 1.0 if open_interval else 0.0 <= value <= 1.0
    if not inside:
        span = "(0, 1)" if open_interval else "[0, 1]"
        also = f" or {alternative}" if alternative else ""
        raise ValueError(f"{name} must be in {span}{also}, got {value}")
    return value


def natural_alpha(n_target: int, n_sim: int) -> float:
    """The "natural" mixing ratio |D_T| / (|D_T| + |D_S|) (each demo equally likely).

    Raises:
        ValueError: when a count is negative or both are zero.
    """
    if n_target < 0 or n_sim < 0:
        raise ValueError(f"natural_alpha: demo counts must be >= 0; got n_target={n_target}, "
                         f"n_sim={n_sim}")
    if n_target + n_sim == 0:
        raise ValueError("natural_alpha: n_target and n_sim are both 0; at least one dataset "
                         "must have demos")
    return n_target / (n_target + n_sim)
