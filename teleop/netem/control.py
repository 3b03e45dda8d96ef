"""Client for the forwarder's unix control socket (see `teleop.netem.forwarder`)."""

from __future__ import annotations

import json
import socket
import time
from typing import Any

from teleop.netem.impairment import Impairment


class ControlError(RuntimeError):
    """The forwarder refused a request or is not reachable."""


class ForwarderControl:
    def __init__(self, path: str, timeout_s: float = 5.0) -> None:
        self.path = path
        self.timeout_s = timeout_s

    def request(self, payload: dict[str, Any]) -> dict[str, Any]:
        deadline = time.monotonic() + self.timeout_s
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(self.timeout_s)
            while True:
                try:
                    sock.connect(self.path)
                    break
                except (FileNotFoundError, ConnectionRefusedError) as exc:
                    if time.monotonic() > deadline:
                        raise ControlError(f"forwarder control socket {self.path} not reachable") from exc
                    time.sleep(0.02)
            sock.sendall(json.dumps(payload).encode() + b"\n")
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = sock.recv(65536)
                if not chunk:
                    raise ControlError("forwarder closed the control connection")
                buf += chunk
        reply = json.loads(buf)
        if not reply.get("ok"):
            raise ControlError(reply.get("error", "unknown forwarder error"))
        return reply

    def set(self, impairment: Impairment, direction: str = "both") -> None:
        if direction not in ("ab", "ba", "both"):
            raise ValueError(f"direction must be 'ab', 'ba' or 'both', got {direction!r}")
        self.request({"op": "set", "dir": direction, "impairment": impairment.to_dict()})

    def stats(self) -> dict[str, dict[str, int]]:
        reply = self.request({"op": "stats"})
        return {"ab": reply["ab"], "ba": reply["ba"]}
