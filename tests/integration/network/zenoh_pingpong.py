"""Zenoh ping/pong probe run inside a test namespace (a script, not a test module).

  python zenoh_pingpong.py pong --listen tcp/10.231.1.2:7447
  python zenoh_pingpong.py ping --connect tcp/10.231.1.2:7447 --count 600 --interval 0.005

Peers with scouting off and explicit endpoints. `ping` waits until the path works (first echo), then
sends `count` stamped messages open-loop at `interval` (200 Hz = the command rate) and prints JSON:
sent, received, rtt_ms, seqs, sent_at (monotonic send stamp) and recv_at (monotonic receipt time, taken
in the subscriber callback) per echoed message; it prints STREAMING when the timed stream starts.

`--congestion` picks zenoh's congestion control for both publishers. `drop` (the stations' control-stream
QoS) may discard a message at the sender when the transmit queue has no free batch for 1 ms (zenoh's
default: 2 batches per priority, and an express message takes a batch of its own), e.g. when a burst
released by a TCP retransmission is echoed back at once. `block` never discards, so over TCP every message
put is delivered.
"""

from __future__ import annotations

import argparse
import json
import struct
import threading
import time

import zenoh

PING, PONG = "omniteleop/test/cmd/ping", "omniteleop/test/feedback/pong"
_HDR = struct.Struct("!Id")


def session(listen: list[str], connect: list[str], lease_ms: int | None = None) -> zenoh.Session:
    conf = zenoh.Config()
    if lease_ms:
        conf.insert_json5("transport/link/tx/lease", str(lease_ms))
        conf.insert_json5("connect/retry", '{"period_init_ms": 200, "period_max_ms": 400}')
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(conf)


CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}


def pong(args: argparse.Namespace) -> None:
    s = session(args.listen, args.connect, args.lease_ms)
    pub = s.declare_publisher(PONG, express=True, congestion_control=CONGESTION[args.congestion])
    s.declare_subscriber(PING, lambda sample: pub.put(sample.payload.to_bytes()))
    print("READY", flush=True)
    while True:
        time.sleep(3600)


def ping(args: argparse.Namespace) -> None:
    s = session(args.listen, args.connect, args.lease_ms)
    rtts: dict[int, float] = {}
    recv_at: dict[int, float] = {}
    sent_at: dict[int, float] = {}
    got_any = threading.Event()

    def on_pong(sample: zenoh.Sample) -> None:
        seq, sent = _HDR.unpack_from(sample.payload.to_bytes())
        rtts.setdefault(seq, (time.monotonic() - sent) * 1000.0)
        recv_at.setdefault(seq, time.monotonic())
        sent_at.setdefault(seq, sent)
        got_any.set()

    s.declare_subscriber(PONG, on_pong)
    pub = s.declare_publisher(PING, express=True, congestion_control=CONGESTION[args.congestion])
    deadline = time.monotonic() + args.warmup
    while not got_any.is_set() and time.monotonic() < deadline:  # path up and both sides declared
        pub.put(_HDR.pack(0xFFFFFFFF, time.monotonic()))
        got_any.wait(0.1)
    ready = got_any.is_set()
    time.sleep(0.2)
    rtts.clear()
    recv_at.clear()
    sent_at.clear()
    print("STREAMING", flush=True)
    start = time.monotonic()
    for seq in range(args.count if ready else 0):
        time.sleep(max(0.0, start + seq * args.interval - time.monotonic()))
        pub.put(_HDR.pack(seq, time.monotonic()))
    time.sleep(args.wait)
    rtts.pop(0xFFFFFFFF, None)
    recv_at.pop(0xFFFFFFFF, None)
    sent_at.pop(0xFFFFFFFF, None)
    print(json.dumps({"ready": ready, "sent": args.count, "received": len(rtts),
                      "rtt_ms": [rtts[k] for k in sorted(rtts)], "seqs": sorted(recv_at),
                      "sent_at": [sent_at[k] for k in sorted(sent_at)],
                      "recv_at": [recv_at[k] for k in sorted(recv_at)]}), flush=True)
    s.close()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("role", choices=["ping", "pong"])
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--interval", type=float, default=0.005)
    parser.add_argument("--wait", type=float, default=1.0)
    parser.add_argument("--warmup", type=float, default=15.0)
    parser.add_argument("--congestion", choices=sorted(CONGESTION), default="drop",
                        help="zenoh congestion control of both publishers (drop = the stations' control QoS)")
    parser.add_argument("--lease-ms", type=int, default=None, help="link lease; also fast reconnect")
    args = parser.parse_args()
    pong(args) if args.role == "pong" else ping(args)


if __name__ == "__main__":
    main()
