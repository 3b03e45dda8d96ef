"""The shipped TLS / mTLS / ACL zenoh configs (deploy/zenoh/) on 127.0.0.1 with fresh certificates.

Every session is built from the deploy file itself; tests only swap in endpoints and certificate
paths. Negative cases assert the link never comes up (no peer in `info.peers_zid()`) or, for ACL cases
where the link is legitimately up, that the denied key delivers nothing while an allowed key in the
same session does.
"""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
import zenoh

REPO = Path(__file__).resolve().parents[2]
ZENOH_DIR = REPO / "deploy" / "zenoh"
MAKE_CERTS = REPO / "deploy" / "certs" / "make_certs.sh"
CMD, FEEDBACK = "omniteleop/v1/cmd/twist", "omniteleop/v1/feedback/wrench"
pytestmark = pytest.mark.integration
SETTLE_S = 3.0  # > two connect retries (zenoh retries every 1 s at first)


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> dict[str, Path]:
    good = tmp_path_factory.mktemp("certs")
    rogue = tmp_path_factory.mktemp("rogue")
    subprocess.run(["bash", str(MAKE_CERTS), "-o", str(good), "-s", "aerial=DNS:aerial,IP:127.0.0.1",
                    "-s", "router=DNS:router,IP:127.0.0.1"], check=True, capture_output=True)
    subprocess.run(["bash", str(MAKE_CERTS), "-o", str(rogue), "-r", "master aerial",
                    "-s", "aerial=DNS:aerial,IP:127.0.0.1"], check=True, capture_output=True)
    return {"good": good, "rogue": rogue}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def load(name: str, **overrides) -> zenoh.Config:
    """A deploy config with overrides given as `path__to__key=value` (value JSON-encoded)."""
    conf = zenoh.Config.from_file(str(ZENOH_DIR / name))
    for key, value in overrides.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    return conf


def tls_paths(side: str, ca: Path, cert: Path | None, key: Path | None) -> dict:
    paths = {"transport__link__tls__root_ca_certificate": str(ca)}
    if side == "listen":
        paths |= {"transport__link__tls__listen_certificate": str(cert),
                  "transport__link__tls__listen_private_key": str(key)}
    if cert is not None:
        paths |= {"transport__link__tls__connect_certificate": str(cert),
                  "transport__link__tls__connect_private_key": str(key)}
    return paths


class Inbox:
    def __init__(self) -> None:
        self.samples: list[bytes] = []
        self._lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append(sample.payload.to_bytes())

    def __len__(self) -> int:
        with self._lock:
            return len(self.samples)


@contextmanager
def sessions(aerial_conf: zenoh.Config, master_conf: zenoh.Config) -> Iterator[tuple]:
    with ExitStack() as stack:
        aerial = zenoh.open(aerial_conf)
        stack.callback(aerial.close)
        master = zenoh.open(master_conf)
        stack.callback(master.close)
        yield aerial, master


def linked(session: zenoh.Session, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(session.info.peers_zid()):
            return True
        time.sleep(0.05)
    return False


def deliveries(sender: zenoh.Session, receiver: zenoh.Session, key: str, payload: bytes = b"x" * 64,
               count: int = 20) -> int:
    inbox = Inbox()
    receiver.declare_subscriber(key, inbox)
    time.sleep(0.3)  # let the subscriber declaration cross the link (if there is one)
    for _ in range(count):
        sender.put(key, payload)
        time.sleep(0.02)
    time.sleep(0.5)
    return len(inbox)


def aerial_conf(certs, name="acl_aerial.json5", port=None) -> tuple[zenoh.Config, int]:
    good = certs["good"]
    port = port or free_port()
    conf = load(name, listen__endpoints=[f"tls/127.0.0.1:{port}"],
                **tls_paths("listen", good / "ca.crt", good / "aerial.crt", good / "aerial.key"))
    return conf, port


def master_conf(port: int, ca: Path, cert: Path | None, key: Path | None, name="mtls_master.json5",
                proto="tls") -> zenoh.Config:
    overrides = {"connect__endpoints": [f"{proto}/127.0.0.1:{port}"]}
    if proto != "tls":
        overrides["transport__link__protocols"] = [proto]
    return load(name, **overrides, **tls_paths("connect", ca, cert, key))


def test_every_shipped_security_config_parses():
    for path in sorted(ZENOH_DIR.glob("*.json5")):
        if path.name.startswith(("tls_", "mtls_", "acl_")):
            conf = zenoh.Config.from_file(str(path))
            assert json.loads(conf.get_json("transport/link/tx/lease")) == 1000, path.name
            assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"], path.name


def test_correct_mtls_delivers_both_ways(certs):
    good = certs["good"]
    a_conf, port = aerial_conf(certs)
    with sessions(a_conf, master_conf(port, good / "ca.crt", good / "master.crt", good / "master.key")) as (
            aerial, master):
        assert linked(master, 10.0), "master never linked to the aerial over mTLS"
        assert deliveries(master, aerial, CMD) == 20
        assert deliveries(aerial, master, FEEDBACK) == 20


def test_tls_server_auth_only_delivers(certs):
    good = certs["good"]
    a_conf, port = aerial_conf(certs, name="tls_aerial.json5")
    with sessions(a_conf, master_conf(port, good / "ca.crt", None, None, name="tls_master.json5")) as (
            aerial, master):
        assert linked(master, 10.0)
        assert deliveries(master, aerial, CMD) == 20


@pytest.mark.parametrize("case", ["plain_tcp", "wrong_ca", "no_client_cert", "cert_from_other_ca"])
def test_rejected_links_deliver_nothing(certs, case):
    good, rogue = certs["good"], certs["rogue"]
    a_conf, port = aerial_conf(certs)
    m_conf = {
        "plain_tcp": lambda: master_conf(port, good / "ca.crt", None, None, name="tls_master.json5",
                                         proto="tcp"),
        "wrong_ca": lambda: master_conf(port, rogue / "ca.crt", good / "master.crt", good / "master.key"),
        "no_client_cert": lambda: master_conf(port, good / "ca.crt", None, None, name="tls_master.json5"),
        "cert_from_other_ca": lambda: master_conf(port, good / "ca.crt", rogue / "master.crt",
                                                  rogue / "master.key"),
    }[case]()
    with sessions(a_conf, m_conf) as (aerial, master):
        assert not linked(master, SETTLE_S) and not linked(aerial, 0.1)
        assert deliveries(master, aerial, CMD) == 0


def test_valid_certificate_of_the_wrong_role_cannot_command(certs):
    good = certs["good"]
    a_conf, port = aerial_conf(certs)
    # the router's certificate is signed by the right CA, so the TLS link comes up; the ACL denies it
    with sessions(a_conf, master_conf(port, good / "ca.crt", good / "router.crt", good / "router.key")) as (
            aerial, intruder):
        assert linked(intruder, 10.0)
        assert deliveries(intruder, aerial, CMD) == 0


def test_master_cannot_put_feedback_but_can_command(certs):
    good = certs["good"]
    a_conf, port = aerial_conf(certs)
    with sessions(a_conf, master_conf(port, good / "ca.crt", good / "master.crt", good / "master.key")) as (
            aerial, master):
        assert linked(master, 10.0)
        assert deliveries(master, aerial, FEEDBACK) == 0
        assert deliveries(master, aerial, "omniteleop/v1/other/key") == 0
        assert deliveries(master, aerial, CMD) == 20


def test_oversized_control_payload_is_dropped(certs):
    good = certs["good"]
    a_conf, port = aerial_conf(certs)
    with sessions(a_conf, master_conf(port, good / "ca.crt", good / "master.crt", good / "master.key")) as (
            aerial, master):
        assert linked(master, 10.0)
        assert deliveries(master, aerial, CMD, payload=b"x" * 4096) == 0
        assert deliveries(master, aerial, CMD, payload=b"x" * 900) == 20


@contextmanager
def routed(certs, master_role: str = "master") -> Iterator[tuple]:
    """acl_router.json5 on 127.0.0.1 with two mTLS clients: (master-side session, aerial session)."""
    good = certs["good"]
    port = free_port()
    router_conf = load("acl_router.json5", listen__endpoints=[f"tls/127.0.0.1:{port}"],
                       **tls_paths("listen", good / "ca.crt", good / "router.crt", good / "router.key"))

    def client(name: str, role: str) -> zenoh.Config:
        return load(name, connect__endpoints=[f"tls/127.0.0.1:{port}"],
                    **tls_paths("connect", good / "ca.crt", good / f"{role}.crt", good / f"{role}.key"))

    with ExitStack() as stack:
        router = zenoh.open(router_conf)
        stack.callback(router.close)
        aerial = zenoh.open(client("mtls_client_aerial.json5", "aerial"))
        stack.callback(aerial.close)
        master = zenoh.open(client("mtls_client_master.json5", master_role))
        stack.callback(master.close)
        yield master, aerial


def test_router_mtls_acl_delivers_commands_and_feedback(certs):
    with routed(certs) as (master, aerial):
        assert deliveries(master, aerial, CMD) == 20
        assert deliveries(aerial, master, FEEDBACK) == 20
        assert deliveries(master, aerial, FEEDBACK) == 0  # master may not forge feedback
        assert deliveries(master, aerial, CMD, payload=b"x" * 4096) == 0  # size limit at the router


def test_router_denies_commands_from_a_valid_certificate_of_another_role(certs):
    with routed(certs, master_role="router") as (intruder, aerial):
        assert deliveries(intruder, aerial, CMD) == 0
