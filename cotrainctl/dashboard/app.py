"""The dashboard's Starlette app: pages, JSON endpoints, published files, reports.

Routes (all ``GET``; nothing here writes to the store):

=================================  ===========================================================
``/``                              sweeps: counts by state and kind, progress, ETA, failures
``/sweeps/<name>``                 the cell grid (state / success), running tasks
``/sweeps/<name>/report``          the sweep's report, built from the store on demand
``/sweeps/<name>/compare``         the curves of selected policies overlaid in one chart
``/sweeps/<name>/parallel``        the sweep's cells in parallel coordinates
``/policies/<task id>``            curves, per-checkpoint MSE and success, videos, trials
``/api/overview``                  JSON (+ HTML fragments) the pages poll for live updates
``/api/sweeps/<name>``             …
``/api/sweeps/<name>/overlay.svg`` the overlay chart alone (``?policy=…&cell=…&metric=…``)
``/api/sweeps/<name>/parallel.svg`` the parallel-coordinates chart alone (``?role=…``)
``/api/sweeps/<name>/parallel.json`` the cells' figures it draws
``/api/policies/<task id>``        …
``/artifacts/<task id>/<path>``    a file of a task's outputs, only if its manifest lists it
``/static/dashboard.{css,js}``     the page's style and script
=================================  ===========================================================

With a token, every request must carry it: ``?token=…`` once (answered with a redirect that
sets a cookie), the cookie, or the header ``Authorization: Bearer …``; anything else is 401.
"""

from __future__ import annotations

import contextlib
import hmac
import json
import math
import mimetypes
import shutil
import tempfile
import threading
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlencode

from markupsafe import Markup, escape
from starlette.applications import Starlette
from starlette.datastructures import Headers
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    RedirectResponse,
    Response,
)
from starlette.routing import Route
from starlette.types import ASGIApp, Receive, Scope, Send

from cotrainctl.dashboard import svg
from cotrainctl.dashboard.config import DEFAULT_POLL_S
from cotrainctl.dashboard.templates import CSS, JS, SHORT_STATE, environment
from cotrainctl.errors import CotrainError
from cotrainctl.settings.coords import CellCoords
from cotrainctl.store import dashboard_queries as queries
from cotrainctl.store.db import Store
from cotrainctl.store.models import TaskState
from cotrainctl.store.queries import running_tasks
from cotrainctl.tasks.base import ANALYSIS, POLICY
from cotrainctl.tasks.registry import kinds_producing

TOKEN_COOKIE = "cotrainctl_dashboard_token"
SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; media-src 'self'; "
                               "style-src 'self' 'unsafe-inline'; script-src 'self'; "
                               "connect-src 'self'; frame-ancestors 'none'",
}
#: a page polls no more often than this many times what its last answer cost the server
POLL_COST_FACTOR = 5.0
#: running tasks listed on a sweep's page, oldest first
RUNNING_SHOWN = 50
#: loss-like metrics drawn on the policy page's first chart
LOSS_METRICS = ("train_loss", "test_loss")


class TokenGate:
    """ASGI middleware: every request needs the token (query once, then cookie, or header)."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = token

    def _valid(self, value: str | None) -> bool:
        return bool(value) and hmac.compare_digest(str(value).encode(), self.token.encode())

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        given = request.query_params.get("token")
        if given is not None and self._valid(given):
            rest = [(k, v) for k, v in request.query_params.multi_items() if k != "token"]
            # one leading slash: "//host/…" would send the browser to another site
            target = "/" + request.url.path.lstrip("/") + (f"?{urlencode(rest)}" if rest else "")
            response: Response = RedirectResponse(target, status_code=303)
            response.set_cookie(TOKEN_COOKIE, self.token, httponly=True, samesite="strict")
            await response(scope, receive, send)
            return
        header = request.headers.get("authorization", "")
        bearer = header[7:].strip() if header.lower().startswith("bearer ") else None
        if self._valid(bearer) or self._valid(request.cookies.get(TOKEN_COOKIE)):
            await self.app(scope, receive, send)
            return
        response = PlainTextResponse(
            "401 unauthorized: this dashboard needs its token; open it once with ?token=TOKEN "
            "(a cookie keeps it) or send the header 'Authorization: Bearer TOKEN'\n",
            status_code=401, headers={"WWW-Authenticate": "Bearer"})
        await response(scope, receive, send)


def host_name(header: str) -> str:
    """The host of a ``Host`` header without its port (``[::1]:8265`` → ``[::1]``)."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[:header.find("]") + 1] if "]" in header else header
    return header.split(":", 1)[0]


class HostGate:
    """ASGI middleware: only requests whose ``Host`` names one of ``allowed`` (any port)."""

    def __init__(self, app: ASGIApp, allowed: list[str]) -> None:
        self.app = app
        self.allowed = {name.lower() for name in allowed}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and host_name(Headers(scope=scope).get("host", "")) \
                not in self.allowed:
            response = PlainTextResponse(
                "400 bad request: this dashboard answers to "
                f"{', '.join(sorted(self.allowed))} only\n", status_code=400)
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)


class ReportCache:
    """Reports built on demand into a private temporary folder, rebuilt when the sweep changed.

    One build per sweep at a time; a request for a report being built waits for it.
    """

    def __init__(self) -> None:
        self.root: Path | None = None  # made at the first build
        self._lock = threading.Lock()
        self._sweep_locks: dict[str, threading.Lock] = {}
        self._built: dict[str, tuple[tuple[Any, ...], Path]] = {}
        self._counter = 0

    def _lock_for(self, name: str) -> threading.Lock:
        with self._lock:
            return self._sweep_locks.setdefault(name, threading.Lock())

    def get(self, name: str, fingerprint: tuple[Any, ...], build: Callable[[Path], Path]) -> Path:
        """The report HTML of sweep ``name`` for this state of the store (``build`` makes it)."""
        with self._lock_for(name):
            cached = self._built.get(name)
            if cached is not None and cached[0] == fingerprint and cached[1].exists():
                return cached[1]
            with self._lock:
                if self.root is None:
                    self.root = Path(tempfile.mkdtemp(prefix="cotrainctl-dashboard-"))
                self._counter += 1
                folder = self.root / f"report-{self._counter}"
            html = build(folder)
            if cached is not None:
                shutil.rmtree(cached[1].parent, ignore_errors=True)
            self._built[name] = (fingerprint, html)
            return html

    def video(self, name: str, file: str) -> Path | None:
        """A video the cached report of sweep ``name`` wrote next to its page (``videos/``),
        or None: only a plain file directly in that folder is ever served."""
        cached = self._built.get(name)
        if cached is None:
            return None
        folder = (cached[1].parent / "videos").resolve()
        path = (folder / file).resolve()
        return path if path.parent == folder and path.is_file() else None

    def close(self) -> None:
        """Remove every report built (the app's shutdown)."""
        if self.root is not None:
            shutil.rmtree(self.root, ignore_errors=True)
        self._built.clear()


def finite(value: Any) -> Any:
    """``value`` with every NaN or infinite float replaced by None (JSON has neither; a
    diverged training records them)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


def _hue(rate: float) -> str:
    return f"hsl({round(120 * rate)},62%,42%)"


def _tile_label(coords: CellCoords | None, tile: queries.Tile) -> str:
    if coords is None:
        return f"cell {tile.cell} {tile.role}"
    return (f"cell {tile.cell} {tile.role}: α={coords.alpha_text} |D_T|={coords.target_demos} "
            f"|D_S|={coords.sim_demos} {coords.strategy} seed {coords.seed}")


def tiles_html(grid: queries.Grid, indices: list[int]) -> Markup:
    """The tiles of some cells of the grid: one link per policy, coloured by its state (CSS
    class) and success rate (``--sc``), showing the rate over s/n ± SE (the report's smoothed
    SE, :class:`queries.Rate`) and outlined dashed under :data:`queries.LOW_N_TRIALS` trials.
    Built here rather than in the template: a sweep has thousands; every value is escaped."""
    parts = []
    for index in indices:
        coords = grid.cells[index]
        for tile in grid.tiles[index]:
            figure = tile.rate
            rate = figure.rate
            state = escape(tile.state)
            text = (f"{100 * rate:.0f}%" if rate is not None
                    else SHORT_STATE.get(tile.state, tile.state))
            title = _tile_label(coords, tile) + (f" — {figure.text}" if rate is not None else "")
            parts.append(
                f'<a class="tile st-{state}{" low-n" if figure.low_n else ""}" '
                f'data-cell="{tile.cell}" data-role="{escape(tile.role)}" data-state="{state}"'
                + (f' style="--sc:{_hue(rate)}"' if rate is not None else "")
                + f' title="{escape(title)}"'
                + (f' href="/policies/{escape(tile.policy_id)}"' if tile.policy_id else "")
                + f'><span class="t1">{escape(text)}</span>'
                f'<span class="t2">{escape(figure.short)}</span></a>')
    return Markup("".join(parts))


def _colour(index: int, count: int) -> str:
    """The palette for a few series; distinct hues (golden angle) for more."""
    if count <= len(svg.PALETTE):
        return svg.PALETTE[index % len(svg.PALETTE)]
    return f"hsl({(index * 137.508) % 360:.0f},70%,40%)"


def overlay_chart(curves: list[queries.OverlayCurve], metric: str) -> str:
    """One SVG chart with the curve of ``metric`` of every selected policy (one polyline per
    policy that has points; success with ± the report's smoothed SE, dashed under low n)."""
    success = metric == "success"
    series = []
    for index, curve in enumerate(curves):
        name = f"{curve.label} · {(curve.tile.policy_id or '')[:6]}"
        series.append(svg.Series(
            name, curve.points, markers=success or metric == "action_mse",
            errors=[r.se for r in curve.rates] if success else None,
            notes=[f"step {step}: {r.text}" for (step, _), r in zip(curve.points, curve.rates,
                                                                  strict=True)]
            if success else None,
            dashed=success and any(r.low_n for r in curve.rates),
            color=_colour(index, len(curves))))
    label = queries.OVERLAY_METRICS[metric]
    return svg.line_chart(
        series, title=f"{label} of {len(curves)} selected policies"
        + (" (± SE from p̃ = (s+1)/(n+2); dashed: low n)" if success else ""),
        x_label="step", y_label=label, width=860, height=380,
        y_range=(-0.04, 1.04) if success else None, chart_id="chart-overlay",
        legend_below=True)


def _scale(values: list[Any]) -> str:
    """``log`` for positive numbers spanning more than 10×, else ``linear``."""
    numbers = [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]
    return "log" if numbers and min(numbers) > 0 and max(numbers) / min(numbers) > 10 \
        else "linear"


#: the parallel-coordinates axes: (name, CellFigures.to_json key, scale or None: decided)
PARALLEL_AXES = (("|D_T|", "target_demos", None), ("|D_S|", "sim_demos", None),
                 ("α", "alpha", "alpha"), ("seed", "seed", "category"),
                 ("strategy", "strategy", "category"), ("success", "rate", "rate"),
                 ("action MSE", "action_mse", None), ("test loss", "test_loss", None))


def parallel_svg(cells: list[queries.CellFigures], role: str) -> str:
    """The sweep's cells in parallel coordinates: one polyline per cell, coloured by its
    success rate (grey: no trials yet), dashed under low n, linked to its policy."""
    rows = [c.to_json() for c in cells]
    axes = []
    for name, key, scale in PARALLEL_AXES:
        values = [row.get(key) for row in rows]
        if scale in ("alpha", "rate"):
            axes.append(svg.Axis(name, values, "linear", (0.0, 1.0)))
        elif scale == "category":
            axes.append(svg.Axis(name, values, "category"))
        else:
            axes.append(svg.Axis(name, values, _scale(values)))
    items = []
    for cell, row in zip(cells, rows, strict=True):
        rate = cell.tile.rate
        metrics = ", ".join(f"{k} {v:.4g}" for k, v in cell.metrics.items() if v is not None)
        items.append(svg.Item(
            name=f"cell {cell.cell}", color=_hue(rate.rate) if rate.rate is not None
            else "#9aa3ad", dashed=rate.low_n,
            note=f"cell {cell.cell}: {cell.label} — success {rate.text}"
                 + (f"; {metrics}" if metrics else "")
                 + (f" (step {row['step']})" if row["step"] is not None else ""),
            href=f"/policies/{cell.tile.policy_id}" if cell.tile.policy_id else ""))
    return svg.parallel_chart(
        axes, items, title=f"{len(cells)} cells ({role} policies)", chart_id="chart-parallel",
        note=f"colour: success rate (red 0 % → green 100 %; grey: no trials yet); dashed: "
             f"fewer than {queries.LOW_N_TRIALS} trials; n/a: not recorded")


def policy_charts(view: queries.PolicyView) -> list[str]:
    """The policy page's SVG charts: losses, offline action MSE, success per checkpoint."""
    charts = [svg.line_chart(
        [svg.Series(name, view.series.get(name, [])) for name in LOSS_METRICS],
        title="training and test loss", x_label="step", y_label="loss", chart_id="chart-loss")]
    mse = view.series.get("action_mse", [])
    se = dict(view.series.get("action_mse_se", []))
    baseline = view.series.get("stand_still_mse", [])
    charts.append(svg.line_chart(
        [svg.Series("action MSE", mse, errors=[se.get(s) for s, _ in mse], markers=True),
         svg.Series("stand-still baseline", baseline, markers=True)],
        title="offline action MSE per checkpoint (± SE)", x_label="step", y_label="MSE",
        chart_id="chart-mse"))
    by_eval: dict[str, list[queries.CheckpointRow]] = {}
    for row in view.checkpoints:
        if row.step is not None and row.success_rate is not None:
            by_eval.setdefault(row.eval_id, []).append(row)
    charts.append(svg.line_chart(
        [svg.Series(f"{'real ' if rows[0].real else ''}eval {eval_id[:8]}",
                    [(float(r.step or 0), r.success_rate or 0.0) for r in rows],
                    errors=[r.success_se for r in rows], markers=True,
                    notes=[f"step {r.step}: {r.rate.text}" for r in rows],
                    dashed=any(r.rate.low_n for r in rows))
         for eval_id, rows in by_eval.items()],
        title="success rate per checkpoint (± SE, p̃ = (s+1)/(n+2))", x_label="step",
        y_label="success", y_range=(-0.04, 1.04), chart_id="chart-success"))
    return charts


class Dashboard:
    """The pages and endpoints over one store (read-only sessions only)."""

    def __init__(self, db: Store, *, poll_s: float = DEFAULT_POLL_S,
                 store_label: str = "") -> None:
        self.db = db
        self.poll_s = poll_s
        self.store_label = store_label or db.url
        self.env = environment()
        self.env.filters["q"] = lambda value: quote(str(value), safe="")
        self.env.globals.update(tiles_html=tiles_html, percent=queries.percent,
                                low_n=queries.LOW_N_TRIALS)
        self.reports = ReportCache()
        self.timings = queries.TimingCache()
        #: the kinds that produce policies and analyses (``TaskKind.produces``)
        self.outputs = queries.KindOutputs(kinds_producing(POLICY), kinds_producing(ANALYSIS))
        db.make_reads_query_only()

    # -- helpers ---------------------------------------------------------------------------------
    def render(self, template: str, **context: Any) -> str:
        return self.env.get_template(template).render(
            states=TaskState.ALL, now=time.time(), poll_s=self.poll_s,
            store_label=self.store_label, **context)

    def page(self, template: str, status_code: int = 200, **context: Any) -> HTMLResponse:
        return HTMLResponse(self.render(template, **context), status_code=status_code,
                            headers=SECURITY_HEADERS)

    def not_found(self, message: str) -> HTMLResponse:
        return self.page("error.html", status_code=404, status="404 not found", message=message)

    @staticmethod
    def json(data: Any) -> JSONResponse:
        return JSONResponse(finite(data),
                            headers={**SECURITY_HEADERS, "Cache-Control": "no-store"})

    def live(self, data: dict[str, Any], started: float) -> JSONResponse:
        """A polled answer. Its ``poll_s`` tells the page when to ask again: the configured
        interval, stretched to :data:`POLL_COST_FACTOR` × what this answer cost, so that pages
        of a huge sweep never keep the server busy."""
        data["poll_s"] = max(self.poll_s, POLL_COST_FACTOR * (time.perf_counter() - started))
        return self.json(data)

    # -- the sweeps page -------------------------------------------------------------------------
    def overview_data(self) -> tuple[list[queries.SweepSummary], dict[str, str]]:
        with self.db.session(readonly=True) as session:
            sweeps = queries.sweep_summaries(session, timings=self.timings)
        return sweeps, {"sweeps": self.render("sweeps_fragment.html", sweeps=sweeps)}

    def index(self, request: Request) -> Response:
        sweeps, _ = self.overview_data()
        return self.page("index.html", sweeps=sweeps, poll_url="/api/overview")

    def api_overview(self, request: Request) -> Response:
        started = time.perf_counter()
        sweeps, fragments = self.overview_data()
        return self.live({"sweeps": [s.to_json() for s in sweeps], "fragments": fragments},
                         started)

    # -- a sweep ---------------------------------------------------------------------------------
    def sweep_data(self, name: str) -> dict[str, Any] | None:
        with self.db.session(readonly=True) as session:
            found = queries.sweep_summaries(session, name, timings=self.timings)
            if not found:
                return None
            summary = found[0]
            return {"s": summary, "grid": queries.sweep_grid(session, summary.id, self.outputs),
                    "running": running_tasks(session, summary.id, limit=RUNNING_SHOWN)}

    def sweep(self, request: Request) -> Response:
        name = request.path_params["name"]
        data = self.sweep_data(name)
        if data is None:
            return self.not_found(f"no sweep named {name!r} in the store")
        return self.page("sweep.html", poll_url=f"/api/sweeps/{quote(name, safe='')}", **data)

    def api_sweep(self, request: Request) -> Response:
        started = time.perf_counter()
        name = request.path_params["name"]
        data = self.sweep_data(name)
        if data is None:
            return self.json_error(404, f"no sweep named {name!r} in the store")
        summary = data["s"]
        return self.live({
            "sweep": summary.to_json(), "grid": data["grid"].to_json(),
            "running": [r.to_json() for r in data["running"]],
            "fragments": {"summary": self.render("sweep_summary.html", **data),
                          "running": self.render("sweep_running.html", **data),
                          "failures": self.render("sweep_failures.html", **data)}}, started)

    def json_error(self, status: int, message: str) -> JSONResponse:
        return JSONResponse({"error": message}, status_code=status, headers=SECURITY_HEADERS)

    def report(self, request: Request) -> Response:
        name = request.path_params["name"]
        with self.db.session(readonly=True) as session:
            sweep_id = queries.find_sweep_id(session, name)
            if sweep_id is None:
                return self.not_found(f"no sweep named {name!r} in the store")
            fingerprint = queries.sweep_fingerprint(session, sweep_id)
        try:
            html = self.reports.get(name, fingerprint,
                                    lambda folder: self._build_report(name, folder))
        except Exception as exc:  # a report that cannot be built is a page, not a crash
            return self.page("error.html", status_code=500, status="500 report failed",
                             message=f"the report of sweep {name!r} could not be built: "
                                     f"{exc.__class__.__name__}: {exc}; try cotrainctl "
                                     "report for the full error")
        return HTMLResponse(html.read_text(encoding="utf-8"), headers=SECURITY_HEADERS)

    def _build_report(self, name: str, folder: Path) -> Path:
        """``cotrainctl report``'s sections and figures for one sweep, as one HTML file."""
        from cotrainctl.api import demo_behaviour
        from cotrainctl.recipe.loader import report_block
        from cotrainctl.report.build import build_report
        from cotrainctl.store.results import load_sweep_results

        with self.db.session(readonly=True) as session:
            results = load_sweep_results(session, name)
            results.recipe.update(report_block(results.recipe))
            results.dataset_behaviour = demo_behaviour(self.db, session, name)
        files = build_report(results, folder, formats=("html",))
        assert files.html is not None
        return files.html

    # -- comparing policies and cells ------------------------------------------------------------
    def compare_data(self, name: str, request: Request) -> dict[str, Any] | str | None:
        """The overlay view's data; None for an unknown sweep, a message for bad input."""
        metric = request.query_params.get("metric", "train_loss")
        if metric not in queries.OVERLAY_METRICS:
            return (f"metric must be one of {', '.join(queries.OVERLAY_METRICS)}, "
                    f"got {metric!r}")
        policies = request.query_params.getlist("policy")
        cells = [int(c) for c in request.query_params.getlist("cell") if c.isdigit()]
        with self.db.session(readonly=True) as session:
            sweep_id = queries.find_sweep_id(session, name)
            if sweep_id is None:
                return None
            grid = queries.sweep_grid(session, sweep_id, self.outputs)
            default = not policies and not cells
            if default and grid.rows:  # the first row: its α values side by side
                cells = [i for indices in grid.rows[0].columns.values() for i in indices]
            chosen = queries.select_tiles(grid, policies, cells)
            shown = chosen[:queries.MAX_OVERLAY]
            curves = queries.overlay_curves(session, grid, shown, metric)
        query = urlencode([("metric", metric)]
                          + [("policy", t.policy_id or "") for t in shown])
        return {"name": name, "grid": grid, "metric": metric, "metrics": queries.OVERLAY_METRICS,
                "curves": curves, "selected": {t.policy_id for t in shown},
                "left_out": len(chosen) - len(shown), "default": default,
                "max_overlay": queries.MAX_OVERLAY, "svg_query": query,
                "chart": overlay_chart(curves, metric)}

    def chart_page(self, name: str, data: dict[str, Any] | str | None, template: str,
                   **extra: Any) -> Response:
        """A chart view's page: 404 for an unknown sweep, 400 for a bad query."""
        if data is None:
            return self.not_found(f"no sweep named {name!r} in the store")
        if isinstance(data, str):
            return self.page("error.html", status_code=400, status="400 bad request",
                             message=data)
        return self.page(template, **extra, **data)

    @staticmethod
    def chart_svg(data: dict[str, Any] | str | None) -> Response:
        """A chart view's SVG alone: 404 for an unknown sweep, 400 for a bad query."""
        if data is None or isinstance(data, str):
            return PlainTextResponse(f"{'404 not found' if data is None else data}\n",
                                     status_code=404 if data is None else 400)
        return Response(data["chart"], media_type="image/svg+xml", headers=SECURITY_HEADERS)

    def compare(self, request: Request) -> Response:
        name = request.path_params["name"]
        return self.chart_page(name, self.compare_data(name, request), "compare.html",
                               policy_label=queries.policy_label)

    def api_overlay_svg(self, request: Request) -> Response:
        return self.chart_svg(self.compare_data(request.path_params["name"], request))

    def parallel_data(self, name: str, request: Request) -> dict[str, Any] | str | None:
        role = request.query_params.get("role", "train")
        with self.db.session(readonly=True) as session:
            sweep_id = queries.find_sweep_id(session, name)
            if sweep_id is None:
                return None
            grid = queries.sweep_grid(session, sweep_id, self.outputs)
            roles = sorted({t.role for ts in grid.tiles.values() for t in ts})
            if role not in roles:
                return (f"role must be one of the sweep's policy roles "
                        f"({', '.join(roles) or 'none yet'}), got {role!r}")
            cells = queries.parallel_cells(session, sweep_id, grid, role)
        return {"name": name, "role": role, "roles": roles, "cells": cells,
                "chart": parallel_svg(cells, role)}

    def parallel(self, request: Request) -> Response:
        name = request.path_params["name"]
        return self.chart_page(name, self.parallel_data(name, request), "parallel.html")

    def api_parallel_svg(self, request: Request) -> Response:
        return self.chart_svg(self.parallel_data(request.path_params["name"], request))

    def api_parallel_json(self, request: Request) -> Response:
        name = request.path_params["name"]
        data = self.parallel_data(name, request)
        if data is None:
            return self.json_error(404, f"no sweep named {name!r} in the store")
        if isinstance(data, str):
            return self.json_error(400, data)
        return self.json({"role": data["role"], "cells": [c.to_json() for c in data["cells"]]})

    # -- a policy --------------------------------------------------------------------------------
    def policy_data(self, ref: str) -> dict[str, Any] | None:
        with self.db.session(readonly=True) as session:
            task_id = queries.resolve_task_id(session, ref)
            view = queries.policy_view(session, self.db.layout, task_id,
                                      self.outputs.analyses) if task_id else None
        if view is None:
            return None
        return {"p": view, "charts": policy_charts(view)}

    def policy(self, request: Request) -> Response:
        ref = request.path_params["task_id"]
        data = self.policy_data(ref)
        if data is None:
            return self.not_found(f"no task with id {ref!r} (give a full id or a unique prefix "
                                  "of at least 6 hex digits)")
        view = data["p"]
        return self.page("policy.html", poll_url=f"/api/policies/{view.id}",
                         params_text=json.dumps(view.params, indent=1, sort_keys=True),
                         trials_shown=queries.TRIALS_SHOWN, **data)

    def api_policy(self, request: Request) -> Response:
        started = time.perf_counter()
        ref = request.path_params["task_id"]
        data = self.policy_data(ref)
        if data is None:
            return self.json_error(404, f"no task with id {ref!r}")
        return self.live({"policy": data["p"].to_json(),
                          "fragments": {"policy-live": self.render("policy_live.html", **data)}},
                         started)

    def report_video(self, request: Request) -> Response:
        """A rollout video of a built report (the page refers to ``videos/<file>``)."""
        path = self.reports.video(request.path_params["name"], request.path_params["file"])
        if path is None:
            return PlainTextResponse("404 not found\n", status_code=404)
        media = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        return FileResponse(path, media_type=media, headers=SECURITY_HEADERS)

    # -- files -----------------------------------------------------------------------------------
    def artifact(self, request: Request) -> Response:
        """A file of a task's published outputs: the task id and a path its manifest lists."""
        task_id, relpath = request.path_params["task_id"], request.path_params["path"]
        if not queries.TASK_ID.match(task_id) or len(task_id) != 64:
            return PlainTextResponse("404 not found\n", status_code=404)
        with self.db.session(readonly=True) as session:
            kind = queries.task_kind(session, task_id)
        path = queries.published_file(self.db.layout, kind, task_id, relpath) if kind else None
        if path is None:
            return PlainTextResponse("404 not found\n", status_code=404)
        media = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        return FileResponse(path, media_type=media, headers=SECURITY_HEADERS)

    @staticmethod
    def css(request: Request) -> Response:
        return Response(CSS, media_type="text/css")

    @staticmethod
    def js(request: Request) -> Response:
        return Response(JS, media_type="text/javascript")

    # -- the app ---------------------------------------------------------------------------------
    def routes(self) -> list[Route]:
        return [
            Route("/", self.index),
            Route("/api/overview", self.api_overview),
            Route("/api/sweeps/{name:path}/overlay.svg", self.api_overlay_svg),
            Route("/api/sweeps/{name:path}/parallel.svg", self.api_parallel_svg),
            Route("/api/sweeps/{name:path}/parallel.json", self.api_parallel_json),
            Route("/api/sweeps/{name:path}", self.api_sweep),
            Route("/sweeps/{name:path}/report", self.report),
            Route("/sweeps/{name:path}/compare", self.compare),
            Route("/sweeps/{name:path}/parallel", self.parallel),
            Route("/sweeps/{name:path}/videos/{file}", self.report_video),
            Route("/sweeps/{name:path}", self.sweep),
            Route("/api/policies/{task_id}", self.api_policy),
            Route("/policies/{task_id}", self.policy),
            Route("/artifacts/{task_id}/{path:path}", self.artifact),
            Route("/static/dashboard.css", self.css),
            Route("/static/dashboard.js", self.js),
        ]

    async def store_error(self, request: Request, exc: Exception) -> Response:
        message = str(exc) if isinstance(exc, CotrainError) else exc.__class__.__name__
        if request.url.path.startswith("/api/"):
            return self.json_error(503, message)
        return self.page("error.html", status_code=503, status="503 store unavailable",
                         message=message)


def create_app(db: Store, *, token: str | None = None, poll_s: float = DEFAULT_POLL_S,
               store_label: str = "", allowed_hosts: list[str] | None = None) -> Starlette:
    """The dashboard over an open store.

    Args:
        db: The store (read through read-only sessions only).
        token: When set, every request must carry it (see :class:`TokenGate`).
        poll_s: Seconds between the pages' refreshes.
        store_label: What the header shows (default: the store's URL).
        allowed_hosts: ``Host`` header values accepted (any port); None accepts any. The
            server gives the loopback names when it listens on loopback, so that a web page
            elsewhere cannot reach the dashboard through a host name it re-points at
            127.0.0.1 (DNS rebinding).
    """
    dashboard = Dashboard(db, poll_s=poll_s, store_label=store_label)

    @contextlib.asynccontextmanager
    async def lifespan(_app: Starlette) -> AsyncIterator[None]:
        try:
            yield
        finally:
            dashboard.reports.close()

    app = Starlette(routes=dashboard.routes(),
                    exception_handlers={CotrainError: dashboard.store_error},
                    lifespan=lifespan)
    app.state.dashboard = dashboard
    if token:
        app.add_middleware(TokenGate, token=token)
    if allowed_hosts is not None:
        app.add_middleware(HostGate, allowed=allowed_hosts)
    return app
