"""Two "hosts" on 127.0.0.1 joined through the UDP impairment proxy: the no-root fallback of
``two_hosts()`` with the interface the station matrix uses (``a``/``b`` with ``popen``, ``cut``,
``restore``, ``stats``, ``endpoints``).

What it cannot model (see ``proxy.py``): UDP only (no TCP-over-lossy-link results), the master must be
pointed at the proxy port instead of the aerial's address, no IP-level effects (MTU, ICMP).
"""

from __future__ import annotations

import subprocess
from typing import Any

from teleop.netem.impairment import Impairment
from teleop.netem.proxy import UdpImpairProxy

REASON = ("loopback proxy instead of network namespaces: UDP only, applications address the proxy port, "
          "no IP-level effects")


class LoopbackHost:
    addr = "127.0.0.1"

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def popen(self, args: list[str], **kw: Any) -> subprocess.Popen:
        proc = subprocess.Popen(args, **kw)
        self.procs.append(proc)
        return proc


class LoopbackHosts:
    """``with LoopbackHosts(impairment) as net: listen, connect = net.endpoints("udp", 7450)``."""

    backend = "loopback-proxy"

    def __init__(self, impairment: Impairment | None = None) -> None:
        self.impairment = impairment or Impairment()
        self.a, self.b = LoopbackHost(), LoopbackHost()
        self.proxy: UdpImpairProxy | None = None

    def endpoints(self, proto: str, port: int) -> tuple[str, str]:
        """(listen endpoint for the aerial on b, connect endpoint for the master on a)."""
        if proto != "udp":
            raise ValueError(f"the loopback proxy carries UDP only, not {proto!r} ({REASON})")
        self.proxy = UdpImpairProxy(("127.0.0.1", port), self.impairment)
        return f"udp/127.0.0.1:{port}", f"udp/127.0.0.1:{self.proxy.port}"

    def cut(self) -> None:
        if self.proxy is not None:
            self.proxy.cut()

    def restore(self) -> None:
        if self.proxy is not None:
            self.proxy.restore()

    def stats(self) -> dict[str, Any]:
        return {"backend": self.backend}

    def __enter__(self) -> LoopbackHosts:
        return self

    def __exit__(self, *exc: object) -> None:
        for host in (self.a, self.b):
            for p in host.procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        if self.proxy is not None:
            self.proxy.close()


def endpoints(net: Any, proto: str, port: int) -> tuple[str, str]:
    """Listen/connect endpoints for a station pair on ``net`` (namespaces: both the aerial host's address)."""
    if hasattr(net, "endpoints"):
        return net.endpoints(proto, port)
    ep = f"{proto}/{net.b.addr}:{port}"
    return ep, ep
