"""Teleop in a terminal: keys one at a time (cbreak, no echo; Ctrl-C quits), the banner, then one status line
redrawn in place at every tick, fitted to the terminal's width as it is at that tick (a resize is followed
at the next redraw), so that it never wraps and scrolls the key map away (`screen.py`)."""

from __future__ import annotations

import contextlib
import os
import select
import sys
import termios
import time
import tty

from schemas import keys
from schemas.messages import Twist
from services.teleop.keys import apply_key
from services.teleop.screen import banner, status_line


@contextlib.contextmanager
def raw_terminal(fd: int):
    """cbreak mode (keys one at a time, no echo, Ctrl-C still a signal); always restored."""
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def read_key(fd: int, timeout: float) -> str | None:
    ready, _, _ = select.select([fd], [], [], timeout)
    if not ready:
        return None
    data = os.read(fd, 1)
    return data.decode(errors="ignore") if data else ""  # "" is EOF


def terminal_width(fd: int, fallback: int = 80) -> int:
    """Columns of the terminal on `fd` now (`fallback` if it is none, or does not say: 0 columns)."""
    try:
        return os.get_terminal_size(fd).columns or fallback
    except OSError:
        return fallback


def run_terminal(teleop, fd: int, out=sys.stdout) -> None:
    """Drive `teleop` (service.Teleop) from the terminal `fd` until Ctrl-C or end of input."""
    if not teleop.wait_for_environment(None, say=lambda *a, **k: print(*a, file=out, **k)):
        return
    last_key = time.monotonic()
    with raw_terminal(fd):
        print(banner(teleop.robot), file=out, flush=True)  # keys are read one by one now: ready
        print(f"ready: Twists go to {keys.env_cmd_vel(teleop.robot)}", file=out, flush=True)
        while not teleop.rt.stopping:
            for line in teleop.news():
                print(f"\r\x1b[K{line}", file=out, flush=True)
            line = status_line(teleop.state, teleop.newest(), terminal_width(fd) - 1)  # the last column wraps
            print(f"\r\x1b[K{line}", end="", file=out, flush=True)
            key = read_key(fd, teleop.period)
            now = time.monotonic()
            if key == "" or key == "\x03":
                break  # end of input, or Ctrl-C read as a key
            if key is not None:
                teleop.state = apply_key(teleop.state, key)
                last_key = now
            elif now - last_key > teleop.key_timeout:
                teleop.state = apply_key(teleop.state, "k")  # dead-man: no key, no motion
            teleop.send(teleop.state.twist())
    print(file=out, flush=True)
    teleop.send(Twist())
