"""`two_hosts()` / `three_hosts()`: emulated test networks as context managers.

    with two_hosts(delay_ms=20, jitter_ms=5, loss=0.01) as net:
        pong = net.b.popen([...]); ping = net.a.run([...])
        net.cut(); net.restore(); net.set(delay_ms=100)

Addresses: A = 10.231.1.1, B = 10.231.1.2 (two hosts). Three hosts A - R - B: A = 10.231.1.1 and
R = 10.231.1.2 on link `ar`; B = 10.231.2.1 and R = 10.231.2.2 on link `rb`; R forwards IP between
them, so A can also reach B directly through R. Each namespace is private, so concurrent networks
reuse these addresses without clashing. Everything (processes, forwarders, namespaces) is removed on
exit, also when the body raises.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from dataclasses import dataclass, field

from teleop.netem.impairment import Impairment
from teleop.netem.links import NetemLink, TunLink, make_link
from teleop.netem.netns import PREFIX, Host, cleanup_stale, create_ns, delete_ns, ip


@dataclass
class Network:
    """The hosts and links of one emulated network. `links` maps a link name ("ab", or "ar"/"rb")
    to its link; `set`/`cut`/`restore` act on all links unless `link=` names one."""

    hosts: dict[str, Host]
    links: dict[str, TunLink | NetemLink]
    _stack: contextlib.ExitStack = field(repr=False, default_factory=contextlib.ExitStack)

    def __getattr__(self, name: str) -> Host:
        hosts = self.__dict__.get("hosts", {})
        if name in hosts:
            return hosts[name]
        raise AttributeError(name)

    @property
    def backend(self) -> str:
        return next(iter(self.links.values())).backend

    def _select(self, link: str | None) -> list[TunLink | NetemLink]:
        if link is None:
            return list(self.links.values())
        if link not in self.links:
            raise KeyError(f"no link {link!r}; links are {sorted(self.links)}")
        return [self.links[link]]

    def set(self, impairment: Impairment | None = None, *, link: str | None = None, direction: str = "both",
            **changes) -> None:
        """Change impairments at run time: `net.set(delay_ms=100)` edits the current values;
        `net.set(Impairment(...))` replaces them. direction: "ab" (A->B), "ba" or "both"."""
        for lk in self._select(link):
            for d in ("ab", "ba") if direction == "both" else (direction,):
                base = impairment if impairment is not None else lk.current(d)
                lk.set(base.replace(**changes), d)

    def cut(self, link: str | None = None) -> None:
        for lk in self._select(link):
            lk.cut()

    def restore(self, link: str | None = None) -> None:
        for lk in self._select(link):
            lk.restore()

    def stats(self, link: str | None = None) -> dict[str, dict[str, dict[str, int]]]:
        return {name: lk.stats() for name, lk in self.links.items() if link in (None, name)}


def _impairment(impairment: Impairment | None, kwargs: dict) -> Impairment:
    return (impairment or Impairment()).replace(**kwargs)


@contextlib.contextmanager
def _network(roles: list[str], wiring: list[tuple[str, str, str, str, str]], impairment: Impairment,
             backend: str) -> Iterator[Network]:
    cleanup_stale()
    token = secrets.token_hex(3)
    hosts = {role: Host(ns=f"{PREFIX}{os.getpid()}-{token}-{role}") for role in roles}
    net = Network(hosts=hosts, links={})
    with net._stack:
        for host in hosts.values():
            net._stack.callback(delete_ns, host.ns)
            net._stack.callback(host.kill_all)
            create_ns(host.ns)
        for name, left, right, addr_l, addr_r in wiring:
            link = make_link(backend, hosts[left].ns, hosts[right].ns, addr_l, addr_r, impairment)
            net._stack.callback(link.close)
            net.links[name] = link
            for host, addr in ((hosts[left], addr_l), (hosts[right], addr_r)):
                host.addrs.append(addr)
                host.addr = host.addr or addr
        yield net


@contextlib.contextmanager
def two_hosts(impairment: Impairment | None = None, *, backend: str = "auto", **kwargs) -> Iterator[Network]:
    """Hosts `a` (10.231.1.1) and `b` (10.231.1.2) joined by one link `ab` with the given impairment
    (both directions; keyword arguments are `Impairment` fields)."""
    imp = _impairment(impairment, kwargs)
    with _network(["a", "b"], [("ab", "a", "b", "10.231.1.1", "10.231.1.2")], imp, backend) as net:
        yield net


@contextlib.contextmanager
def three_hosts(impairment: Impairment | None = None, *, backend: str = "auto",
                **kwargs) -> Iterator[Network]:
    """Hosts `a`, `r` (router), `b`: links `ar` (a=10.231.1.1, r=10.231.1.2) and `rb` (r=10.231.2.2,
    b=10.231.2.1), each with the given impairment. `r.addrs` lists both of R's addresses."""
    imp = _impairment(impairment, kwargs)
    wiring = [("ar", "a", "r", "10.231.1.1", "10.231.1.2"), ("rb", "b", "r", "10.231.2.1", "10.231.2.2")]
    with _network(["a", "r", "b"], wiring, imp, backend) as net:
        r = net.hosts["r"]
        r.run(["sysctl", "-qw", "net.ipv4.ip_forward=1"])
        ip("route", "add", "10.231.2.0/24", "via", "10.231.1.2", netns=net.hosts["a"].ns, check=False)
        ip("route", "add", "10.231.1.0/24", "via", "10.231.2.2", netns=net.hosts["b"].ns, check=False)
        yield net
