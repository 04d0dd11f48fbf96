"""cotrainctl: declarative experiment management for sim-and-real cotraining of diffusion policies."""

__version__ = "0.1.0"

#: the library API, imported on first use so that ``import cotrainctl`` stays cheap
_API = ("run_sweep", "results", "SweepOutcome", "SweepProgress")


def __getattr__(name: str):  # type: ignore[no-untyped-def]
    if name in _API:
        from cotrainctl import api

        return getattr(api, name)
    raise AttributeError(f"module 'cotrainctl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
