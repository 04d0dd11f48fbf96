"""``cotrainctl teleop``: drive the target simulator by hand and save the episodes to a dataset.

With pygame installed a window shows both cameras and the arrow keys (or WASD, or a gamepad's
left stick) move the pusher while held. Without it, the terminal front end reads keys in raw mode: a direction key sets
the pusher's heading, space stops it; ``--view frame.png`` keeps an image of both cameras
up to date for an image viewer. An episode's clock starts with the first key; ``r`` drops the
current episode, ``q`` (or Esc) quits.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Literal

import typer

from cotrainctl.cli.common import err, out
from cotrainctl.errors import UsageError
from cotrainctl.fsutil import atomic_path

_ARROWS = {"\x1b[A": "up", "\x1b[B": "down", "\x1b[C": "right", "\x1b[D": "left"}


def teleop(
    output: Annotated[Path, typer.Option("-o", "--output", help="Episode store to append to.")],
    env: Annotated[str, typer.Option(help="Scenario preset or YAML path.")] = "target",
    shift: Annotated[list[str] | None, typer.Option(
        "--shift", help="A shift NAME=VALUE (repeatable).")] = None,
    episodes: Annotated[int, typer.Option(help="Stop after this many saved episodes.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the initial conditions.")] = 0,
    image_size: Annotated[int, typer.Option(help="Camera image side in pixels.")] = 96,
    frontend: Annotated[str, typer.Option(help="auto, pygame or terminal.")] = "auto",
    view: Annotated[Path | None, typer.Option(
        help="Terminal front end: PNG of both cameras rewritten every step.")] = None,
) -> None:
    """Drive the pusher with the keyboard; successful episodes are appended to OUTPUT."""
    from cotrainctl.cli.sim import parse_shifts
    from cotrainctl.experts.human import TeleopSession
    from cotrainctl.sim.env import PushTEnv
    from cotrainctl.sim.scenario import load_scenario

    scenario = load_scenario(env, shifts=parse_shifts(shift or []))
    chosen = _pick_frontend(frontend)
    session = TeleopSession(PushTEnv(scenario, image_size=image_size, render=True), output,
                            seed=seed, attrs={"env": env, "shifts": scenario.shifts,
                                              "seed": seed, "image_size": image_size})
    err.print(f"teleop on {scenario.name}: {session.saved} episodes already in {output}; "
              f"{'arrow keys' if chosen == 'pygame' else 'WASD/arrows, space stops'}, "
              f"r drops the episode, q quits")
    if chosen == "pygame":
        _run_pygame(session, episodes)
    else:
        _run_terminal(session, episodes, view)
    out.print(f"saved {session.saved} episodes to {output} ({session.dropped} dropped)")


def _pick_frontend(frontend: str) -> Literal["pygame", "terminal"]:
    if frontend not in ("auto", "pygame", "terminal"):
        raise UsageError(f"--frontend: must be auto, pygame or terminal, got {frontend!r}")
    try:
        import pygame  # noqa: F401

        has_pygame = True
    except ImportError:
        has_pygame = False
    if frontend == "pygame" and not has_pygame:
        raise UsageError("--frontend pygame: pygame is not installed (pip install pygame)")
    if frontend == "pygame" or (frontend == "auto" and has_pygame):
        return "pygame"
    if not sys.stdin.isatty():
        raise UsageError("teleop needs an interactive terminal (or pygame for a window)")
    return "terminal"


def _status(session) -> str:  # noqa: ANN001
    import numpy as np  # here, not at the top: `teleop --help` does without it

    info = session.last_info
    if info is None:
        return f"episode {session.saved + session.dropped}: ready"
    return (f"episode {session.saved + session.dropped}  t={info.time_s:5.1f}s  "
            f"pos err {info.position_error_m * 100:5.1f} cm  "
            f"angle err {np.degrees(info.angle_error_rad):5.1f}°  saved {session.saved}")


def _run_terminal(session, episodes: int, view: Path | None) -> None:  # noqa: ANN001
    import select
    import termios
    import tty

    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    heading = (0.0, 0.0)
    try:
        tty.setcbreak(fd)
        while session.saved < episodes:
            started = time.monotonic()
            keys = ""
            while select.select([sys.stdin], [], [], 0)[0]:
                keys += sys.stdin.read(1)
            for code, name in _ARROWS.items():
                if code in keys:
                    heading = _heading(name)
                    keys = keys.replace(code, "")
            for char in keys.lower():
                if char == "q" or (char == "\x1b" and keys == "\x1b"):
                    return
                if char == "r":
                    session.finish(keep=False)
                    heading = (0.0, 0.0)
                elif char == " ":
                    heading = (0.0, 0.0)
                elif char in "wasd":
                    heading = _heading(char)
            if session.last_info is not None or heading != (0.0, 0.0):  # clock starts on a key
                session.step(heading)
            if view is not None:
                _write_view(session, view)
            sys.stderr.write("\r" + _status(session) + "   ")
            sys.stderr.flush()
            time.sleep(max(0.0, session.env.control_period_s - (time.monotonic() - started)))
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)
        sys.stderr.write("\n")


def _heading(name: str) -> tuple[float, float]:
    from cotrainctl.experts.human import KEY_DIRECTIONS

    return KEY_DIRECTIONS[name]


def _write_view(session, path: Path) -> None:  # noqa: ANN001
    import numpy as np
    from PIL import Image

    frame = np.concatenate([session.obs["overhead_camera"], session.obs["wrist_camera"]], 1)
    with atomic_path(path, keep_suffix=True) as tmp:  # PIL picks the format by the suffix
        Image.fromarray(frame).resize((frame.shape[1] * 4, frame.shape[0] * 4)).save(tmp)


def _run_pygame(session, episodes: int) -> None:  # noqa: ANN001
    import numpy as np
    import pygame

    from cotrainctl.experts.human import direction_from_keys

    pygame.init()
    scale = 4
    size = session.env.image_size
    screen = pygame.display.set_mode((2 * size * scale, size * scale))
    clock = pygame.time.Clock()
    pygame.joystick.init()
    pads = [pygame.joystick.Joystick(i) for i in range(pygame.joystick.get_count())]
    names = {pygame.K_UP: "up", pygame.K_DOWN: "down", pygame.K_LEFT: "left",
             pygame.K_RIGHT: "right", pygame.K_w: "w", pygame.K_a: "a", pygame.K_s: "s",
             pygame.K_d: "d"}
    try:
        while session.saved < episodes:
            for event in pygame.event.get():
                if event.type == pygame.QUIT or (event.type == pygame.KEYDOWN
                                                 and event.key in (pygame.K_ESCAPE, pygame.K_q)):
                    return
                if event.type == pygame.KEYDOWN and event.key == pygame.K_r:
                    session.finish(keep=False)
            held = pygame.key.get_pressed()
            direction = direction_from_keys({n for k, n in names.items() if held[k]})
            if direction == (0.0, 0.0) and pads:
                direction = _stick(pads[0])
            if session.last_info is not None or direction != (0.0, 0.0):  # clock starts on a key
                session.step(direction)
            frame = np.concatenate([session.obs["overhead_camera"],
                                    session.obs["wrist_camera"]], 1)
            surface = pygame.surfarray.make_surface(frame.swapaxes(0, 1))
            screen.blit(pygame.transform.scale(surface, screen.get_size()), (0, 0))
            pygame.display.set_caption(_status(session))
            pygame.display.flip()
            clock.tick(1.0 / session.env.control_period_s)
    finally:
        pygame.quit()


def _stick(pad, deadzone: float = 0.15) -> tuple[float, float]:  # noqa: ANN001
    """Left-stick direction of a gamepad (screen y points down, world y up)."""
    import numpy as np

    x, y = pad.get_axis(0), -pad.get_axis(1)
    if np.hypot(x, y) < deadzone:
        return (0.0, 0.0)
    return (float(x), float(y))


def register(app: typer.Typer) -> None:
    """Add the ``teleop`` command."""
    app.command("teleop")(teleop)
