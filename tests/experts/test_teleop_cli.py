"""The terminal front end of ``cotrainctl teleop``, driven through a pseudo-terminal."""

import os
import pty
import select
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="needs a Linux pty")


def _read_until(fd: int, needle: bytes, timeout: float) -> bytes:
    out = b""
    end = time.time() + timeout
    while time.time() < end and needle not in out:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                out += os.read(fd, 4096)
            except OSError:
                break
    return out


def test_terminal_keys_move_the_pusher_and_q_quits(tmp_path) -> None:
    view = tmp_path / "view.png"
    exe = Path(sys.executable).parent / "cotrainctl"
    pid, fd = pty.fork()
    if pid == 0:  # the child: the real command on a real terminal
        os.execv(str(exe), [str(exe), "teleop", "-o", str(tmp_path / "t.zarr"), "--env", "sim",
                            "--frontend", "terminal", "--image-size", "16", "--view", str(view)])
    # the status line appears once the terminal is in cbreak mode
    assert b"episode 0: ready" in _read_until(fd, b"episode 0: ready", 60)
    os.write(fd, b"d")  # heading +x
    status = _read_until(fd, b"t=  0.5s", 20)
    os.write(fd, b"q")
    tail = _read_until(fd, b"dropped", 20)
    _, code = os.waitpid(pid, 0)
    assert code == 0
    assert b"t=  0.5s" in status and b"saved" in tail
    from PIL import Image

    assert np.asarray(Image.open(view)).shape == (64, 128, 3)
