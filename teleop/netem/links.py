"""Emulated point-to-point links between two namespaces. Two backends, one interface:

- `TunLink`: a TUN device in each namespace and a userspace forwarder process (root namespace) in
  between; works on kernels without `sch_netem` (this project's CI machine has none).
- `NetemLink`: a veth pair with `tc qdisc ... netem` on each end, used where the kernel has netem.

Both expose `set(impairment, direction)`, `cut()`, `restore()`, `stats()` and `close()`. Direction "ab"
is traffic leaving host A towards host B.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from functools import lru_cache

from teleop.netem.control import ForwarderControl
from teleop.netem.impairment import Impairment
from teleop.netem.netns import NetnsError, create_ns, delete_ns, ip


@lru_cache(maxsize=1)
def netem_available() -> bool:
    """True if `tc qdisc add ... netem` works (probed once, in a throwaway namespace)."""
    if shutil.which("tc") is None or os.geteuid() != 0:
        return False
    probe = f"otl-{os.getpid()}-netemprobe"
    try:
        create_ns(probe)
        cmd = ["tc", "-n", probe, "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        return proc.returncode == 0
    except NetnsError:
        return False
    finally:
        delete_ns(probe)


class _LinkBase:
    def __init__(self, impairment: Impairment) -> None:
        self._current = {"ab": impairment, "ba": impairment}

    def set(self, impairment: Impairment, direction: str = "both") -> None:
        for name in ("ab", "ba") if direction == "both" else (direction,):
            if name not in ("ab", "ba"):
                raise ValueError(f"direction must be 'ab', 'ba' or 'both', got {direction!r}")
            self._current[name] = impairment
            self._apply(name, impairment)

    def current(self, direction: str) -> Impairment:
        return self._current[direction]

    def cut(self) -> None:
        """Drop every packet both ways (and what is in flight) until `restore()`."""
        for name in ("ab", "ba"):
            self._apply(name, self._current[name].replace(cut=True))

    def restore(self) -> None:
        """Undo `cut()`: the impairments set before the cut apply again."""
        for name in ("ab", "ba"):
            self._apply(name, self._current[name].replace(cut=False))

    def _apply(self, direction: str, impairment: Impairment) -> None:
        raise NotImplementedError


class TunLink(_LinkBase):
    backend = "userspace"

    def __init__(self, ns_a: str, ns_b: str, addr_a: str, addr_b: str, impairment: Impairment,
                 prefix: int = 24) -> None:
        super().__init__(impairment)
        token = secrets.token_hex(3)
        self.dev_a, self.dev_b = f"ot{token}a", f"ot{token}b"
        self._dir = tempfile.mkdtemp(prefix="otl-link-")
        ctl = os.path.join(self._dir, "ctl.sock")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "teleop.netem.forwarder", "--dev", self.dev_a, self.dev_b, "--ctl", ctl,
             "--impairment", json.dumps(impairment.to_dict())],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            line = self.proc.stdout.readline().strip()
            if line != "READY":
                raise NetnsError(f"link forwarder failed to start: {line} {self.proc.stderr.read()}")
            self.control = ForwarderControl(ctl)
            for dev, ns, addr in ((self.dev_a, ns_a, addr_a), (self.dev_b, ns_b, addr_b)):
                ip("link", "set", dev, "netns", ns)
                ip("addr", "add", f"{addr}/{prefix}", "dev", dev, netns=ns)
                ip("link", "set", dev, "up", netns=ns)
        except BaseException:
            self.close()
            raise

    def _apply(self, direction: str, impairment: Impairment) -> None:
        self.control.set(impairment, direction)

    def stats(self) -> dict[str, dict[str, int]]:
        """Per-direction counters: rx, tx, queued, loss, cut, queue (drops by reason)."""
        return self.control.stats()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream:
                stream.close()
        shutil.rmtree(self._dir, ignore_errors=True)


def netem_args(imp: Impairment) -> list[str]:
    """`tc ... netem` arguments for one direction (egress of the sending end)."""
    args = ["limit", str(imp.limit)]
    if imp.delay_ms or imp.jitter_ms:
        args += ["delay", f"{imp.delay_ms}ms", f"{imp.jitter_ms}ms"]
    loss = 1.0 if imp.cut else imp.loss
    if loss:
        args += ["loss", f"{loss * 100:.6f}%"]
    if imp.reorder:
        args += ["reorder", f"{imp.reorder * 100:.6f}%"]
    if imp.rate_kbit:
        args += ["rate", f"{imp.rate_kbit}kbit"]
    return args


class NetemLink(_LinkBase):
    backend = "netem"

    def __init__(self, ns_a: str, ns_b: str, addr_a: str, addr_b: str, impairment: Impairment,
                 prefix: int = 24) -> None:
        super().__init__(impairment)
        token = secrets.token_hex(3)
        self.dev_a, self.dev_b = f"ot{token}a", f"ot{token}b"
        self._ns = {"ab": ns_a, "ba": ns_b}
        self._dev = {"ab": self.dev_a, "ba": self.dev_b}
        ip("link", "add", self.dev_a, "netns", ns_a, "type", "veth",
           "peer", "name", self.dev_b, "netns", ns_b)
        for dev, ns, addr in ((self.dev_a, ns_a, addr_a), (self.dev_b, ns_b, addr_b)):
            ip("addr", "add", f"{addr}/{prefix}", "dev", dev, netns=ns)
            ip("link", "set", dev, "up", netns=ns)
        self._added = set()
        for name in ("ab", "ba"):
            self._apply(name, impairment)

    def _apply(self, direction: str, impairment: Impairment) -> None:
        verb = "change" if direction in self._added else "add"
        cmd = ["tc", "-n", self._ns[direction], "qdisc", verb, "dev", self._dev[direction], "root", "netem",
               *netem_args(impairment)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise NetnsError(f"{' '.join(cmd)} failed: {proc.stderr.strip()}")
        self._added.add(direction)

    def stats(self) -> dict[str, dict[str, int]]:
        raise NotImplementedError("per-packet counters are only kept by the userspace backend")

    def close(self) -> None:
        ip("link", "del", self.dev_a, netns=self._ns["ab"], check=False)


def make_link(backend: str, *args, **kwargs) -> TunLink | NetemLink:
    """backend: "auto" (netem if the kernel has it, else userspace), "netem" or "userspace"."""
    if backend == "auto":
        backend = "netem" if netem_available() else "userspace"
    if backend == "netem":
        return NetemLink(*args, **kwargs)
    if backend == "userspace":
        return TunLink(*args, **kwargs)
    raise ValueError(f"unknown link backend {backend!r} (expected auto, netem or userspace)")
