"""UDP probe tools for measuring an emulated link (no `ping` binary needed):

  python -m teleop.netem.probe echo --bind 0.0.0.0 --port 9000        # echoes datagrams back
  python -m teleop.netem.probe ping --host H --port 9000 --count 200 --interval 0.01 [--size 64]

`ping` sends `count` sequence-numbered datagrams open-loop at `interval` and collects echoes until
every probe has been echoed, or else until `--wait` seconds after the last send (then it also reads
whatever echoes are already queued on the socket, so a ping process that was descheduled past its
deadline still counts them). It prints one JSON line: sent, received, rtt_ms (per received probe, in
send order), order (sequence numbers in arrival order), first_send, last_recv (monotonic s).

The default wait is long (2 s) because it costs nothing when nothing is lost; a caller that expects
losses waits the full `--wait` and may pass a shorter one.
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import struct
import time

_HEADER = struct.Struct("!Id")  # sequence number, send time


def echo(bind: str, port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((bind, port))
        print("READY", flush=True)
        while True:
            data, peer = sock.recvfrom(65536)
            sock.sendto(data, peer)


def ping(host: str, port: int, count: int, interval: float, size: int, wait: float) -> dict:
    size = max(size, _HEADER.size)
    rtts: dict[int, float] = {}
    order: list[int] = []
    last_recv = 0.0

    def take(data: bytes) -> None:
        nonlocal last_recv
        got, sent_at = _HEADER.unpack_from(data)
        now = time.monotonic()
        rtts.setdefault(got, (now - sent_at) * 1000.0)
        order.append(got)
        last_recv = now

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setblocking(False)
        start = time.monotonic()
        seq = 0
        end = None
        while True:
            now = time.monotonic()
            if seq < count and now >= start + seq * interval:
                packet = _HEADER.pack(seq, now).ljust(size, b"\0")
                try:
                    sock.sendto(packet, (host, port))
                except OSError:
                    pass  # e.g. no route while cut: the probe counts as lost
                seq += 1
                if seq == count:
                    end = now + wait
            if seq == count and len(rtts) == count:
                break  # every probe echoed: nothing left to wait for
            if end is not None and now >= end:
                # Deadline: first read what is already queued (non-blocking), so echoes that arrived
                # while this process was not scheduled still count.
                while True:
                    try:
                        data, _ = sock.recvfrom(65536)
                    except BlockingIOError:
                        break
                    take(data)
                break
            next_event = start + seq * interval if seq < count else end
            readable, _, _ = select.select([sock], [], [], max(0.0, next_event - time.monotonic()))
            if readable:
                take(sock.recvfrom(65536)[0])
    return {"sent": count, "received": len(rtts), "rtt_ms": [rtts[k] for k in sorted(rtts)],
            "order": order, "first_send": start, "last_recv": last_recv}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="UDP echo / ping probes for link emulation tests")
    sub = parser.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("echo")
    e.add_argument("--bind", default="0.0.0.0")
    e.add_argument("--port", type=int, required=True)
    p = sub.add_parser("ping")
    p.add_argument("--host", required=True)
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--count", type=int, default=100)
    p.add_argument("--interval", type=float, default=0.01)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--wait", type=float, default=2.0,
                   help="seconds to wait for missing echoes after the last send (0 extra when all are in)")
    args = parser.parse_args(argv)
    if args.cmd == "echo":
        echo(args.bind, args.port)
    else:
        print(json.dumps(ping(args.host, args.port, args.count, args.interval, args.size, args.wait)))


if __name__ == "__main__":
    main()
