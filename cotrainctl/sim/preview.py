"""Contact sheets: every shift level of a scenario rendered side by side from both cameras."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cotrainctl.sim.env import PushTEnv
from cotrainctl.sim.initial_conditions import InitialCondition
from cotrainctl.sim.scenario import SHIFTS, Scenario, apply_shifts, load_scenario

#: the shifts a sheet shows, in row order (section swaps are shown as the "gap" row)
SHEET_SHIFTS: tuple[str, ...] = ("color_mean", "color_randomization", "camera_yaw",
                                 "com_y_offset", "goal_y_offset", "object")
GAP_VARIANTS: tuple[str, ...] = ("sim", "target", "sim_no_visual_gap", "sim_no_physics_gap")


@dataclass(frozen=True)
class SheetCell:
    """One rendered variant: a label and the two camera images."""

    label: str
    overhead: np.ndarray
    wrist: np.ndarray


def _level_label(name: str, value: object) -> str:
    if isinstance(value, str):
        return value
    number = float(value)  # type: ignore[arg-type]
    if name == "camera_yaw":
        return "β=0" if number == 0 else f"β=−π/{round(math.pi / abs(number))}"
    if name in ("com_y_offset", "goal_y_offset"):
        return f"{number * 100:+.1f} cm"
    if name == "color_randomization" and abs(number - math.sqrt(3)) < 1e-9:
        return "r=√3"
    return f"{'γ' if name == 'color_mean' else 'r'}={number:g}"


def render_variant(scenario: Scenario, image_size: int, seed: int = 0) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """Both camera images of ``scenario`` with the slider near its goal and the pusher beside it."""
    env = PushTEnv(scenario, image_size=image_size, render=True)
    goal = env.goal
    pose = (goal[0] + 0.03, goal[1] + 0.02, goal[2] + 0.5)
    obs = env.reset(InitialCondition(pose, (goal[0] - 0.10, goal[1] + 0.12)), seed=seed)
    env.close()
    return obs["overhead_camera"], obs["wrist_camera"]


def sheet_rows(base: str | Path, image_size: int = 128) -> list[tuple[str, list[SheetCell]]]:
    """Rendered rows: one per shift (each paper level) plus the sim/target gap variants."""
    scenario = load_scenario(base)
    rows: list[tuple[str, list[SheetCell]]] = []
    for name in SHEET_SHIFTS:
        cells = []
        for level in SHIFTS[name][2]:
            if level == "mixed":
                continue
            variant = apply_shifts(scenario, {name: level})
            overhead, wrist = render_variant(variant, image_size)
            cells.append(SheetCell(_level_label(name, level), overhead, wrist))
        rows.append((name, cells))
    gap_cells = []
    for preset in GAP_VARIANTS:
        overhead, wrist = render_variant(load_scenario(preset), image_size)
        gap_cells.append(SheetCell(preset, overhead, wrist))
    rows.append(("sim2target", gap_cells))
    return rows


def write_contact_sheet(base: str | Path, path: Path | str, image_size: int = 128) -> Path:
    """Render :func:`sheet_rows` into one labelled PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sheet_rows(base, image_size)
    n_cols = max(len(cells) for _, cells in rows)
    fig, axes = plt.subplots(len(rows), n_cols, figsize=(2.6 * n_cols, 1.45 * len(rows)),
                             squeeze=False)
    for r, (name, cells) in enumerate(rows):
        for c in range(n_cols):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
            if c >= len(cells):
                continue
            cell = cells[c]
            ax.imshow(np.concatenate([cell.overhead, cell.wrist], axis=1))
            ax.set_title(cell.label, fontsize=8)
            if c == 0:
                ax.set_ylabel(name, fontsize=8)
    fig.suptitle(f"scenario {load_scenario(base).name}: shift levels (overhead | wrist)",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
