"""A second host on this machine: a network namespace joined to this one by a veth pair, for what must cross
a real network stack (a remote learner, a cut link). Needs root and iproute2 (`ip`).

`here_ip` is this host's end, `there_ip` the namespace's; `command(argv)` runs argv over there; `link(False)`
cuts the pair, `link(True)` mends it.
"""

from __future__ import annotations

import os
import shutil
import subprocess

from schemas.errors import SarlError


class NamespaceError(SarlError, RuntimeError):
    """The second host cannot be built: no root, no `ip`, or a step that failed (named)."""


def sh(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=30)


class SecondHost:
    def __init__(self, tag: str, octet: int):
        """`tag` names the namespace and the veth ends (unique per concurrent user); `octet` picks the /30
        of 10.213.<octet>.0 they use."""
        self.ns, self.veth_here, self.veth_there = f"sarl-{tag}", f"sa{tag}", f"sb{tag}"
        self.here_ip, self.there_ip = f"10.213.{octet}.1", f"10.213.{octet}.2"
        self.built = False

    def __enter__(self) -> SecondHost:
        if os.geteuid() != 0 or not shutil.which("ip"):
            raise NamespaceError("a second host needs network namespaces: root and iproute2 (`ip`)")
        steps = [
            ("ip", "netns", "add", self.ns),
            ("ip", "link", "add", self.veth_here, "type", "veth", "peer", "name", self.veth_there),
            ("ip", "link", "set", self.veth_there, "netns", self.ns),
            ("ip", "addr", "add", f"{self.here_ip}/30", "dev", self.veth_here),
            ("ip", "link", "set", self.veth_here, "up"),
            ("ip", "-n", self.ns, "addr", "add", f"{self.there_ip}/30", "dev", self.veth_there),
            ("ip", "-n", self.ns, "link", "set", self.veth_there, "up"),
            ("ip", "-n", self.ns, "link", "set", "lo", "up"),
        ]
        self.built = True
        for step in steps:
            done = sh(*step)
            if done.returncode != 0:
                self.__exit__()
                raise NamespaceError(f"cannot build the second host: {' '.join(step)}: {done.stderr.strip()}")
        return self

    def command(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns, *argv]

    def link(self, up: bool) -> None:
        done = sh("ip", "link", "set", self.veth_here, "up" if up else "down")
        if done.returncode != 0:
            raise NamespaceError(f"cannot set {self.veth_here} {'up' if up else 'down'}: {done.stderr.strip()}")

    def __exit__(self, *exc) -> None:
        if self.built:
            sh("ip", "link", "del", self.veth_here)
            sh("ip", "netns", "del", self.ns)
            self.built = False
