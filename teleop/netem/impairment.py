"""The link impairment model shared by every emulator backend (TUN forwarder, loopback proxy).

`Impairment` is the typed, immutable description of one direction of a link; `Scheduler` turns it into a
per-packet decision: drop it, or release it at an absolute time. The model follows `tc netem`:

- delay +- jitter: per-packet delay drawn uniformly from [delay - jitter, delay + jitter] (clamped >= 0);
- loss: independent Bernoulli drop with a seeded RNG (reproducible runs);
- reorder: probability that a packet skips the delay and overtakes the queue (netem's `reorder`);
- keep_order: when True (default) a jittered packet never overtakes an earlier one, as on a real wire;
  set False to let jitter alone reorder packets (what netem does with jitter and no rate);
- rate_kbit: serialisation at a fixed bit rate before the propagation delay, with a queue limit;
- cut: every packet is dropped (a cable pull); packets already in flight are flushed by the backend.
"""

from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Impairment:
    """One direction of an emulated link. All fields are plain numbers so the struct crosses process
    boundaries as JSON."""

    delay_ms: float = 0.0  # mean one-way propagation delay
    jitter_ms: float = 0.0  # half-width of the uniform delay spread (0 <= jitter <= delay is sensible)
    loss: float = 0.0  # drop probability per packet, 0..1
    reorder: float = 0.0  # probability a packet is sent without delay (overtakes), 0..1
    keep_order: bool = True  # jitter does not reorder packets (FIFO wire)
    rate_kbit: float = 0.0  # serialisation rate in kbit/s; 0 = unlimited
    limit: int = 1000  # max packets queued in this direction; extra packets are tail-dropped
    cut: bool = False  # drop everything
    seed: int = 0  # RNG seed for loss, jitter and reorder decisions

    def __post_init__(self) -> None:
        if self.delay_ms < 0 or self.jitter_ms < 0:
            raise ValueError(f"delay_ms and jitter_ms must be >= 0, got {self.delay_ms}, {self.jitter_ms}")
        for name in ("loss", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
        if self.rate_kbit < 0:
            raise ValueError(f"rate_kbit must be >= 0 (0 = unlimited), got {self.rate_kbit}")
        if self.limit < 1:
            raise ValueError(f"limit must be >= 1 packet, got {self.limit}")

    def replace(self, **changes: Any) -> Impairment:
        """A copy with some fields changed; unknown names raise TypeError."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Impairment:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown impairment fields: {sorted(unknown)}")
        return cls(**data)


class Scheduler:
    """Per-direction packet scheduler. Call `release_time(now, size, queued)` for every packet; it
    returns the absolute time to deliver it, or None to drop it. `drops` counts drops by reason."""

    def __init__(self, impairment: Impairment) -> None:
        self.impairment = impairment
        self._rng = random.Random(impairment.seed)
        self._link_free_at = 0.0
        self._last_release = 0.0
        self.drops = {"loss": 0, "cut": 0, "queue": 0}

    def update(self, impairment: Impairment) -> None:
        """Change the impairment at run time; re-seed only if the seed changed."""
        if impairment.seed != self.impairment.seed:
            self._rng = random.Random(impairment.seed)
        self.impairment = impairment

    def release_time(self, now: float, size: int, queued: int) -> float | None:
        imp = self.impairment
        if imp.cut:
            self.drops["cut"] += 1
            return None
        if queued >= imp.limit:
            self.drops["queue"] += 1
            return None
        if imp.loss > 0.0 and self._rng.random() < imp.loss:
            self.drops["loss"] += 1
            return None
        start = now
        if imp.rate_kbit > 0.0:
            start = max(now, self._link_free_at) + size * 8.0 / (imp.rate_kbit * 1000.0)
            self._link_free_at = start
        if imp.reorder > 0.0 and self._rng.random() < imp.reorder:
            return start  # overtakes everything queued, does not move the FIFO horizon
        delay = imp.delay_ms
        if imp.jitter_ms > 0.0:
            delay += self._rng.uniform(-imp.jitter_ms, imp.jitter_ms)
        release = start + max(0.0, delay) / 1000.0
        if imp.keep_order:
            release = max(release, self._last_release)
        self._last_release = max(self._last_release, release)
        return release
