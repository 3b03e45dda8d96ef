"""Network namespaces as test hosts: create, run commands inside, and tear down without leftovers.

Namespace names are `otl-<creator pid>-<token>-<role>`, so `cleanup_stale()` can remove namespaces
whose creating process died (e.g. a SIGKILLed pytest) without touching anyone else's.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

PREFIX = "otl-"


class NetnsError(RuntimeError):
    """A namespace or link operation failed; the message carries the command and its stderr."""


def ip(*args: str, netns: str | None = None, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run `ip ARGS` (inside `netns` if given) and raise NetnsError with stderr on failure."""
    cmd = ["ip", *(["-n", netns] if netns else []), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise NetnsError(f"{' '.join(cmd)} failed: {proc.stderr.strip()}")
    return proc


def can_use_netns() -> tuple[bool, str]:
    """(True, "") if this process may create network namespaces, else (False, reason)."""
    if os.geteuid() != 0:
        return False, "network namespaces need root (CAP_SYS_ADMIN + CAP_NET_ADMIN)"
    if not os.path.exists("/dev/net/tun"):
        return False, "/dev/net/tun is missing"
    probe = f"{PREFIX}{os.getpid()}-probe"
    proc = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if proc.returncode != 0:
        return False, f"ip netns add failed: {proc.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return True, ""


@dataclass
class Host:
    """One emulated host (a network namespace). `addr` is its address on its first link."""

    ns: str
    addr: str = ""
    addrs: list[str] = field(default_factory=list)
    _procs: list[subprocess.Popen] = field(default_factory=list, repr=False)

    def cmd(self, args: Sequence[str]) -> list[str]:
        """The argv that runs `args` inside this namespace."""
        return ["ip", "netns", "exec", self.ns, *args]

    def run(self, args: Sequence[str], check: bool = True, timeout: float | None = 60.0,
            **kwargs) -> subprocess.CompletedProcess[str]:
        """Run to completion inside the namespace, capturing text output."""
        kwargs.setdefault("capture_output", True)
        kwargs.setdefault("text", True)
        proc = subprocess.run(self.cmd(args), timeout=timeout, **kwargs)
        if check and proc.returncode != 0:
            raise NetnsError(f"[{self.ns}] {' '.join(args)} exited {proc.returncode}: {proc.stderr}")
        return proc

    def popen(self, args: Sequence[str], **kwargs) -> subprocess.Popen:
        """Start a process inside the namespace (own session, so teardown can kill its whole group)."""
        kwargs.setdefault("start_new_session", True)
        proc = subprocess.Popen(self.cmd(args), **kwargs)
        self._procs.append(proc)
        return proc

    def kill_all(self) -> None:
        """SIGKILL every process started here and anything else still running inside the namespace."""
        for proc in self._procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for proc in self._procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        for pid in pids_in(self.ns):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def pids_in(ns: str) -> list[int]:
    proc = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
    return [int(p) for p in proc.stdout.split()] if proc.returncode == 0 else []


def create_ns(name: str) -> None:
    ip("netns", "add", name)
    ip("link", "set", "lo", "up", netns=name)


def delete_ns(name: str) -> None:
    """Kill whatever still runs inside, then delete the namespace (idempotent)."""
    for _ in range(3):
        pids = pids_in(name)
        if not pids:
            break
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.05)
    subprocess.run(["ip", "netns", "del", name], capture_output=True)


def list_ns() -> list[str]:
    proc = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    return [line.split()[0] for line in proc.stdout.splitlines() if line.strip()]


def cleanup_stale() -> list[str]:
    """Delete `otl-<pid>-*` namespaces whose creator pid is gone; returns the names removed."""
    removed = []
    for name in list_ns():
        if not name.startswith(PREFIX):
            continue
        try:
            pid = int(name[len(PREFIX):].split("-")[0])
        except ValueError:
            continue
        if pid != os.getpid() and not os.path.exists(f"/proc/{pid}"):
            delete_ns(name)
            removed.append(name)
    return removed
