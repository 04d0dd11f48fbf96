"""``cotrainctl dashboard``: a live, read-only web app over the store.

Server-rendered pages (Starlette + Jinja2, inline SVG charts, a little vanilla JS that polls
JSON endpoints) over the same store the coordinator writes. The app never writes: it opens
read-only sessions on a connection that SQLite itself keeps read-only (``query_only``). The
aggregate views the pages render (GROUP BY) are :mod:`cotrainctl.store.dashboard_queries`.

- :mod:`cotrainctl.dashboard.config`: the typed settings and the bind rule (loopback, or a token).
- :mod:`cotrainctl.dashboard.svg`: line charts and parallel coordinates as inline SVG.
- :mod:`cotrainctl.dashboard.templates`: the pages' Jinja2 templates, CSS and JS.
- :mod:`cotrainctl.dashboard.app`: the Starlette app (routes, token check, artifact serving).
- :mod:`cotrainctl.dashboard.server`: running it under uvicorn until Ctrl-C.
"""

from __future__ import annotations

from typing import Any

__all__ = ["DashboardConfig", "create_app"]


def __getattr__(name: str) -> Any:
    """``create_app`` and ``DashboardConfig`` on first use: the command line imports
    :mod:`cotrainctl.dashboard.config` for its defaults, which must not pull in the app, the
    store's result queries and SciPy (seconds on every ``--help``)."""
    if name == "create_app":
        from cotrainctl.dashboard.app import create_app

        return create_app
    if name == "DashboardConfig":
        from cotrainctl.dashboard.config import DashboardConfig

        return DashboardConfig
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
