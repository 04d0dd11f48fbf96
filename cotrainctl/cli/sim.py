"""``cotrainctl sim``: inspect scenarios — list presets, show one, render contact sheets, GIFs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from cotrainctl.cli.common import out

sim_app = typer.Typer(help="Planar-pushing scenarios: presets, shifts, previews.",
                      no_args_is_help=True)

ScenarioArg = Annotated[str, typer.Argument(help="Scenario preset name or YAML path.",
                                            show_default=False)]


@sim_app.command("list")
def list_presets(as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
                 ) -> None:
    """List the scenario presets and the shifts with their paper levels."""
    from cotrainctl.sim.scenario import SHIFTS, preset_names

    shifts = {name: list(levels) for name, (_, _, levels) in SHIFTS.items()}
    if as_json:
        out.print_json(json.dumps({"presets": preset_names(), "shifts": shifts}))
        return
    out.print("presets: " + ", ".join(preset_names()))
    for name, levels in shifts.items():
        out.print(f"  shift {name}: " + ", ".join(f"{v:.4g}" if isinstance(v, float) else str(v)
                                                  for v in levels))


@sim_app.command("show")
def show(scenario: ScenarioArg,
         shift: Annotated[list[str] | None, typer.Option(
             "--shift", help="A shift NAME=VALUE (repeatable), e.g. com_y_offset=0.03.")] = None,
         ) -> None:
    """Print a scenario (after shifts) as JSON."""
    from cotrainctl.sim.scenario import load_scenario

    loaded = load_scenario(scenario, shifts=parse_shifts(shift or []))
    out.print_json(loaded.model_dump_json())


@sim_app.command("preview")
def preview(scenario: ScenarioArg,
            output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")] = Path(
                "sheet.png"),
            image_size: Annotated[int, typer.Option(help="Image side in pixels.")] = 128,
            ) -> None:
    """Render every shift level of SCENARIO from both cameras into one contact sheet."""
    from cotrainctl.sim.preview import write_contact_sheet

    path = write_contact_sheet(scenario, output, image_size)
    out.print(f"wrote {path}")


@sim_app.command("gif")
def gif(scenario: ScenarioArg,
        expert: Annotated[str, typer.Option(help="planner or teleop.")] = "planner",
        output: Annotated[Path, typer.Option("-o", "--output", help="GIF to write.")] = Path(
            "demo.gif"),
        seed: Annotated[int, typer.Option(help="Episode seed.")] = 0,
        image_size: Annotated[int, typer.Option(help="Image side in pixels.")] = 96,
        ) -> None:
    """Write one demonstration of EXPERT in SCENARIO as an animated GIF."""
    from cotrainctl.experts.media import write_demo_gif

    path = write_demo_gif(scenario, expert, output, seed=seed, image_size=image_size)
    out.print(f"wrote {path}")


def parse_shifts(items: list[str]) -> dict[str, float | str]:
    """``["com_y_offset=0.03", "object=plus"]`` → ``{"com_y_offset": 0.03, "object": "plus"}``."""
    from cotrainctl.errors import UsageError

    shifts: dict[str, float | str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"--shift: expected NAME=VALUE, got {item!r}")
        try:
            shifts[name] = float(value)
        except ValueError:
            shifts[name] = value
    return shifts


def register(app: typer.Typer) -> None:
    """Add the ``sim`` sub-app."""
    app.add_typer(sim_app, name="sim")
