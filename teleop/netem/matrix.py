"""`teleop netem-matrix`: both real station processes in two namespaces over the emulated link, one
push-and-slide with haptic feedback per cell of a delay x loss (+ cable cut) matrix.

    teleop netem-matrix [--out DIR] [--quick] [--proto udp|tcp] [--cells d50_l1,d20_cut3]

Per cell: the aerial station (sim backend, scenario ``push_and_slide``) listens in namespace ``b``, the
master (sim arm, the scripted operator below) connects from namespace ``a``; one-way delay d with
uniform +-25 % jitter and Bernoulli loss on both directions. The operator engages, flies the tool to
the wall 1 m ahead and keeps pushing, comes back to neutral and disengages. A cut cell pulls the cable
for ``cut_s`` while the tool presses on the wall, keeps leaning on the handle after the restore, then
disengages and engages again: the aerial station must HOLD within the command timeout and resume only
after that re-engage. The recordings are read back (:func:`analyse`) into the figures of the table
(markdown + JSON in DIR): latency from our stamps against the model of the injected impairment,
rotor thrusts against T_max, the position error while engaged/holding, the feedback bound, and for a
cut the HOLD latency and the resume. The stations are spawned by module name (DESIGN.md section 2).
"""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teleop.config import doc
from teleop.netem.impairment import Impairment, Scheduler


@dataclass(frozen=True)
class Cell:
    delay_ms: float = field(default=0.0, metadata=doc("mean one-way delay, both directions [ms]"))
    loss: float = field(default=0.0, metadata=doc("packet loss probability per direction [-]"))
    cut_s: float = field(default=0.0, metadata=doc("cable cut while pressing on the wall (0 = none) [s]"))
    jitter_frac: float = field(default=0.25, metadata=doc("uniform jitter half-width / delay [-]"))

    @property
    def jitter_ms(self) -> float:
        return self.jitter_frac * self.delay_ms

    @property
    def name(self) -> str:
        cut = f"_cut{self.cut_s:g}" if self.cut_s > 0 else ""
        return f"d{self.delay_ms:g}_l{self.loss * 100:g}{cut}"

    def impairment(self, seed: int = 1) -> Impairment:
        return Impairment(delay_ms=self.delay_ms, jitter_ms=self.jitter_ms, loss=self.loss, seed=seed)


FULL = tuple(Cell(d, loss) for d in (0.0, 20.0, 50.0, 100.0) for loss in (0.0, 0.01, 0.05)) + (
    Cell(20.0, 0.0, cut_s=3.0), Cell(100.0, 0.05, cut_s=3.0))
# CI subset: the corners and the middle of the matrix plus the cut at the nominal WAN delay
QUICK = (Cell(0.0, 0.0), Cell(50.0, 0.01), Cell(100.0, 0.05), Cell(20.0, 0.0, cut_s=3.0))


@dataclass(frozen=True)
class MatrixParams:
    proto: str = field(default="udp", metadata=doc("zenoh endpoint protocol for the station link: udp | tcp"))
    port: int = field(default=7447, metadata=doc("aerial listen port in namespace b"))
    engage_s: float = field(default=2.5, metadata=doc("operator engages at this script time [s]"))
    push_s: float = field(default=6.0, metadata=doc("hand leans towards the wall this long [s]"))
    cut_at_s: float = field(default=7.5, metadata=doc("cut cells: cable cut at this script time [s]"))
    lean_after_s: float = field(default=2.0, metadata=doc("cut cells: hand keeps pushing after restore [s]"))
    open_timeout_ms: int = field(default=1000, metadata=doc(
        "zenoh transport/unicast/open_timeout and accept_timeout [ms]: > 2 RTT (the open handshake); the "
        "10 s default delays a UDP reconnect after a cut by up to 10 s (the lost InitSyn is not retried)"))
    retry_ms: tuple[int, int] = field(default=(250, 1000), metadata=doc("zenoh connect retry: initial, max [ms]"))
    t_max: float = field(default=10.0, metadata=doc("rotor thrust limit T_max [N]"))
    e_p_max: float = field(default=0.025, metadata=doc("position error bound e_p^M per axis [m]"))
    lead_max: float = field(default=0.07, metadata=doc("bound on p_d - p along the wall normal in contact [m] "
                                                         "(soft CBF lead; 6.0 cm on an ideal link)"))
    wall_x: float = field(default=1.0, metadata=doc("push_and_slide wall position along x [m]"))
    tool_x: float = field(default=0.40, metadata=doc("tool tip x in B1 [m]"))
    cmd_timeout_s: float = field(default=0.1, metadata=doc("aerial command timeout [s]"))
    period_s: float = field(default=0.005, metadata=doc("aerial control period [s]"))
    feedback_max: float = field(default=8.0, metadata=doc("master feedback force clamp [N]"))
    w_filt_bound: float = field(default=3.0, metadata=doc("bound on the aerial feedback force [N] "
                                                            "(1.1 N peak on an ideal link)"))
    ramp_s: float = field(default=0.3, metadata=doc("master feedback timeout + ramp to zero [s]"))
    seed: int = field(default=1, metadata=doc("impairment RNG seed"))


def operator_toml(cell: Cell, p: MatrixParams) -> tuple[str, float]:
    """Scripted operator (TOML text) for a cell and its duration [s] (master script time)."""
    hold = p.engage_s + 0.2
    inputs = [(p.engage_s, True)]
    if cell.cut_s > 0:
        push = p.cut_at_s + cell.cut_s + p.lean_after_s - hold
        t_back = hold + push
        inputs += [(t_back + 1.0, False), (t_back + 2.0, True), (t_back + 3.5, False)]
        duration = t_back + 4.0
    else:
        push = p.push_s
        duration = hold + push + 1.3
        inputs.append((duration - 0.5, False))
    lines = [f"duration_s = {duration:g}"]
    for t, eng in inputs:
        lines += ["[[input]]", f"t = {t:g}", f"engage = {str(eng).lower()}", 'mode = "position"']
    lines += ["[hand]", "stiffness_t = 200.0", "damping_t = 8.0"]
    for dur, off, mt, kind in ((hold, 0.0, 0.0, "hold"), (push, 0.05, 0.4, "move"), (30.0, 0.0, 0.3, "move")):
        lines += ["[[hand.segments]]", f'kind = "{kind}"', f"duration = {dur:g}", f"offset = [{off:g}, 0.0, 0.0]",
                  f"move_time = {max(mt, 0.01):g}"]
    return "\n".join(lines) + "\n", duration


def zenoh_json5(p: MatrixParams) -> str:
    """Station zenoh config of the matrix (peer, scouting off, deploy lease; endpoints come from the CLI)."""
    return ("{ mode: \"peer\", scouting: { multicast: { enabled: false }, gossip: { enabled: false } },\n"
            f"  connect: {{ retry: {{ period_init_ms: {p.retry_ms[0]}, period_max_ms: {p.retry_ms[1]}, "
            "period_increase_factor: 2 } },\n"
            "  transport: { link: { tx: { lease: 1000, keep_alive: 4 } },\n"
            f"    unicast: {{ open_timeout: {p.open_timeout_ms}, accept_timeout: {p.open_timeout_ms} }} }} }}\n")


def model_delays(imp: Impairment, n: int = 20000, period_s: float = 0.005) -> np.ndarray:
    """One-way delays [s] the emulator's model gives a 200 Hz stream (FIFO jitter included)."""
    sched = Scheduler(imp.replace(loss=0.0, seed=imp.seed + 7919))
    t = np.arange(n) * period_s
    return np.array([sched.release_time(float(x), 200, 0) for x in t]) - t


# ---- reading the recordings -------------------------------------------------------------------
def _scan(path: Path) -> tuple[dict[str, list[tuple[float, dict]]], dict[str, list[tuple[float, Any]]]]:
    from schemas import DecodeError, decode
    from teleop import logtools

    signals: dict[str, list[tuple[float, dict]]] = {}
    wire: dict[str, list[tuple[float, Any]]] = {}

    def on(ch, msg):
        t = msg.log_time * 1e-9
        if ch.topic.endswith("/signals"):
            signals.setdefault(ch.topic, []).append((t, logtools.decode(ch, msg.data)))
        elif "/rx/" in ch.topic:
            try:
                wire.setdefault(ch.topic, []).append((t, decode(msg.data)))
            except DecodeError:
                pass

    logtools.scan_log(path, on)
    return signals, wire


def _field(rows: list[tuple[float, dict]], key: str) -> tuple[np.ndarray, np.ndarray]:
    sel = [(t, d[key]) for t, d in rows if key in d]
    return np.array([t for t, _ in sel]), np.array([v for _, v in sel], dtype=float)


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if x.size else float("nan")


def _entries(states: list[str], state: str) -> int:
    return sum(1 for a, b in zip([""] + states[:-1], states, strict=True) if b == state and a != state)


def _latency(rx: list[tuple[float, Any]]) -> dict[str, float]:
    """LatencyTracker fed offline with the recorded receive times and stamps, plus the true one-way
    delay (namespaces share CLOCK_MONOTONIC, so receive time minus send stamp is the truth)."""
    from teleop.latency import LatencyTracker

    tr = LatencyTracker(window=4096)
    for t, msg in rx:
        tr.on_incoming(msg.stamp, round(t * 1e9))
    r = tr.report()
    true = np.array([t - msg.stamp.t_send_ns * 1e-9 for t, msg in rx])
    return {"rtt_p50_ms": r.rtt_p50 * 1e3, "rtt_p99_ms": r.rtt_p99 * 1e3, "up_p50_ms": r.up_p50 * 1e3,
            "down_p50_ms": r.down_p50 * 1e3, "bound_ms": r.asymmetry_bound * 1e3,
            "true_p50_ms": float(np.median(true)) * 1e3, "true_p99_ms": float(np.percentile(true, 99)) * 1e3,
            "samples": r.samples}


def analyse(out: Path, cell: Cell, p: MatrixParams, t_cut: float | None = None,
            t_restore: float | None = None) -> dict[str, Any]:
    """Figures of one cell from its recordings (absolute monotonic times for the cut)."""
    a_sig, a_wire = _scan(out / "aerial.mcap")
    m_sig, m_wire = _scan(out / "master.mcap")
    aer, mas = a_sig["aerial/signals"], m_sig["master/signals"]
    ts = np.array([t for t, _ in aer])
    states = [str(d.get("state")) for _, d in aer]
    engaged = np.array([s == "ENGAGED" for s in states])
    hold = np.array([s == "HOLD" for s in states])
    _, thrust = _field(aer, "thrust")
    _, p_w = _field(aer, "p_world")
    _, p_d = _field(aer, "p_d_world")
    e_p = np.abs(p_w - p_d)
    tm, w_fb = _field(mas, "w_feedback")
    _, w_filt = _field(aer, "w_filt_world")
    f_fb = np.linalg.norm(w_fb[:, :3], axis=1)
    model = model_delays(cell.impairment(p.seed), period_s=p.period_s)
    up = _latency(a_wire.get("aerial/rx/twist", []))  # master -> aerial, RTT seen by the aerial
    down = _latency(m_wire.get("master/rx/wrench", []))  # aerial -> master, RTT seen by the master
    rx_t = np.array([t for t, _ in a_wire.get("aerial/rx/twist", [])])
    contact = p_w[:, 0] + p.tool_x > p.wall_x - 0.03  # tool tip at the wall (level attitude)
    res: dict[str, Any] = {
        "cell": cell.name, "delay_ms": cell.delay_ms, "jitter_ms": cell.jitter_ms, "loss": cell.loss,
        "cut_s": cell.cut_s, "proto": p.proto,
        "model_one_way_p50_ms": float(np.median(model)) * 1e3,
        "model_rtt_p50_ms": float(np.median(model + np.roll(model, 7919))) * 1e3,
        "rtt_master_p50_ms": down["rtt_p50_ms"], "rtt_master_p99_ms": down["rtt_p99_ms"],
        "rtt_aerial_p50_ms": up["rtt_p50_ms"], "rtt_aerial_p99_ms": up["rtt_p99_ms"],
        "up_est_p50_ms": down["up_p50_ms"], "down_est_p50_ms": down["down_p50_ms"],
        "one_way_bound_ms": down["bound_ms"],
        "up_true_p50_ms": up["true_p50_ms"], "up_true_p99_ms": up["true_p99_ms"],
        "down_true_p50_ms": down["true_p50_ms"], "down_true_p99_ms": down["true_p99_ms"],
        "twist_rx": len(a_wire.get("aerial/rx/twist", [])), "wrench_rx": len(m_wire.get("master/rx/wrench", [])),
        "thrust_max_N": float(np.nanmax(thrust)),
        "engaged_s": float(engaged.sum() * p.period_s), "wall_reached": bool(np.any(contact & engaged)),
        "e_p_max_free_m": _max(e_p[engaged & ~contact]),
        "e_p_max_tangential_m": _max(e_p[engaged & contact][:, 1:]),
        "contact_lead_max_m": _max(e_p[engaged & contact][:, 0]),
        "e_p_max_hold_m": float("nan"),
        "max_cmd_gap_ms": _max(np.diff(rx_t if t_cut is None else rx_t[rx_t < t_cut])) * 1e3,
        "spurious_holds": _entries(states, "HOLD") - (1 if cell.cut_s > 0 else 0),
        "feedback_max_N": float(f_fb.max()), "w_filt_max_N": float(np.linalg.norm(w_filt[:, :3], axis=1).max()),
        "feedback_finite": bool(np.isfinite(w_fb).all() and np.isfinite(w_filt).all()),
        "states": sorted(set(states)),
    }
    settled = hold & (ts > (ts[hold][0] + 0.2 if hold.any() else 0.0))
    if settled.any():
        res["e_p_max_hold_m"] = float(e_p[settled].max())
    if t_cut is not None:
        res.update(_cut_figures(p, ts, states, a_wire, tm, f_fb, t_cut, t_restore))
    res["checks"] = checks(res, p)
    res["ok"] = all(res["checks"].values())
    return res


def _cut_figures(p, ts, states, a_wire, tm, f_fb, t_cut, t_restore) -> dict[str, Any]:
    rx = np.array([t for t, _ in a_wire.get("aerial/rx/twist", [])])
    last_rx = float(rx[rx < t_cut + 0.2].max())  # newest command that made it before the cut
    i_hold = next((i for i, (t, s) in enumerate(zip(ts, states, strict=True)) if t > t_cut - 0.2 and s == "HOLD"),
                  None)
    t_hold = float(ts[i_hold]) if i_hold is not None else float("nan")
    after = [(t, s) for t, s in zip(ts, states, strict=True) if t >= t_hold]
    i_idle = next((k for k, (_, s) in enumerate(after) if s != "HOLD"), None)
    resumed = [s for _, s in after[i_idle:]] if i_idle is not None else []
    first_resume = after[i_idle] if i_idle is not None else (float("nan"), "")
    after_restore = rx[rx > t_restore]
    return {
        "reconnect_s": float(after_restore[0] - t_restore) if after_restore.size else float("nan"),
        "engaged_at_cut": bool(any(s == "ENGAGED" for t, s in zip(ts, states, strict=True) if t_cut - 0.3 < t < t_cut)),
        "hold_after_last_rx_s": t_hold - last_rx, "hold_after_cut_s": t_hold - t_cut,
        "left_hold_via": first_resume[1], "left_hold_after_restore_s": float(first_resume[0]) - t_restore,
        "reengaged": "ENGAGED" in resumed,
        "feedback_zero_during_cut": bool(np.all(f_fb[(tm > t_cut + p.ramp_s + 0.05) & (tm < t_restore)] == 0.0)),
    }


def checks(r: dict[str, Any], p: MatrixParams, sched_slack_s: float = 0.05) -> dict[str, bool]:
    """Pass/fail facts of one cell; tolerances as in docs/network.md."""
    rtt_late = 10.0 + 0.1 * 2 * r["delay_ms"]  # [ms] scheduling of 5 processes on the path, batching
    ow_late = 6.0 + 0.1 * r["delay_ms"]
    model_rtt, model_ow = r["model_rtt_p50_ms"], r["model_one_way_p50_ms"]
    # early: the median of ~1500 correlated samples vs the model's 20000 (sampling error only)
    rtt_early, ow_early = 2.0 + 0.025 * model_rtt, 1.0 + 0.025 * model_ow
    c = {
        "rtt_matches": all(-rtt_early <= r[k] - model_rtt <= rtt_late
                           for k in ("rtt_master_p50_ms", "rtt_aerial_p50_ms")),
        "one_way_true_matches": all(-ow_early <= r[k] - model_ow <= ow_late
                                    for k in ("up_true_p50_ms", "down_true_p50_ms")),
        "one_way_est_within_bound": all(abs(r[k] - model_ow) <= r["one_way_bound_ms"] + ow_late
                                        for k in ("up_est_p50_ms", "down_est_p50_ms")),
        "thrust_within_T_max": r["thrust_max_N"] <= p.t_max,
        "engaged_and_reached_wall": r["wall_reached"],
        # a HOLD outside a cut is legitimate only if the commands really went stale (a host stall > 100 ms)
        "holds_explained": r["spurious_holds"] == 0 or r["max_cmd_gap_ms"] > 1e3 * p.cmd_timeout_s,
        "e_p_within_bounds": r["e_p_max_free_m"] <= p.e_p_max and r["e_p_max_tangential_m"] <= p.e_p_max
        and r["contact_lead_max_m"] <= p.lead_max and not r["e_p_max_hold_m"] > 2 * p.e_p_max,
        "feedback_bounded": r["feedback_finite"] and r["feedback_max_N"] <= p.feedback_max
        and r["w_filt_max_N"] <= p.w_filt_bound,
    }
    if r["cut_s"] > 0:
        c["hold_within_timeout"] = r["engaged_at_cut"] and \
            r["hold_after_last_rx_s"] <= p.cmd_timeout_s + p.period_s + sched_slack_s
        c["no_resume_until_reengage"] = r["left_hold_via"] == "IDLE" and r["left_hold_after_restore_s"] > 0 \
            and r["reengaged"]
        c["feedback_zero_during_cut"] = r["feedback_zero_during_cut"]
    return c


# ---- running a cell ----------------------------------------------------------------------------
def _wait_line(log: Path, text: str, procs: list[subprocess.Popen], timeout: float) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if log.exists() and text in log.read_text(errors="replace"):
            return time.monotonic()
        if any(pr.poll() is not None for pr in procs):
            raise RuntimeError(f"a station exited early; {log.name}:\n{log.read_text(errors='replace')[-2000:]}")
        time.sleep(0.02)
    raise RuntimeError(f"timeout waiting for {text!r} in {log}")


def _stop(proc: subprocess.Popen, timeout: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def stalled_before_contact(r: dict[str, Any], p: MatrixParams) -> bool:
    """A scheduling stall of a non-RT station or of the userspace forwarder made the commands stale
    (a correct HOLD) before the tool reached the wall: the cell says nothing about contact; rerun it."""
    return not r["wall_reached"] and r["spurious_holds"] > 0 and r["max_cmd_gap_ms"] > 1e3 * p.cmd_timeout_s


def run_cell(cell: Cell, out: Path, p: MatrixParams | None = None, attempts: int = 2) -> dict[str, Any]:
    """Run one cell (again, up to ``attempts`` times, if a host stall made it inconclusive)."""
    p = p or MatrixParams()
    for k in range(attempts):
        r = _run_once(cell, out if k == 0 else out / f"attempt{k + 1}", p)
        r["attempt"] = k + 1
        if not stalled_before_contact(r, p):
            break
    return r


def _run_once(cell: Cell, out: Path, p: MatrixParams) -> dict[str, Any]:
    """Run one cell in fresh namespaces (removed on exit, also on errors) and analyse it."""
    from teleop.demo import raise_priority
    from teleop.netem.topology import two_hosts

    out.mkdir(parents=True, exist_ok=True)
    text, duration = operator_toml(cell, p)
    (out / "operator.toml").write_text(text)
    (out / "zenoh.json5").write_text(zenoh_json5(p))
    vid = f"mx{cell.name.replace('.', 'p')}"
    t_cut = t_restore = None
    with two_hosts(cell.impairment(p.seed)) as net:
        ep = f"{p.proto}/{net.b.addr}:{p.port}"
        py = [sys.executable, "-m"]
        with open(out / "aerial.log", "w") as la, open(out / "master.log", "w") as lm:
            aerial = net.b.popen([*py, "aerial_station.cli", "--backend", "sim", "--scenario", "push_and_slide",
                                  "--vehicle-id", vid, "--zenoh", str(out / "zenoh.json5"), "--listen", ep,
                                  "--record", str(out / "aerial.mcap"),
                                  "--duration", str(duration + 20)], stdout=la, stderr=subprocess.STDOUT,
                                 preexec_fn=raise_priority)
            _wait_line(out / "aerial.log", "teleop-aerial: vehicle", [aerial], 60)
            master = net.a.popen([*py, "master_station.cli", "--device", "sim", "--operator",
                                  str(out / "operator.toml"), "--vehicle-id", vid, "--zenoh", str(out / "zenoh.json5"),
                                  "--connect", ep,
                                  "--record", str(out / "master.mcap")], stdout=lm, stderr=subprocess.STDOUT,
                                 preexec_fn=raise_priority)
            t0 = _wait_line(out / "master.log", "teleop-master: vehicle", [aerial, master], 60)
            if cell.cut_s > 0:
                time.sleep(max(0.0, t0 + p.cut_at_s - time.monotonic()))
                t_cut = time.monotonic()
                net.cut()
                time.sleep(cell.cut_s)
                t_restore = time.monotonic()
                net.restore()
            try:
                master.wait(duration + 30)
            except subprocess.TimeoutExpired:
                pass
            time.sleep(0.5)
            rc = {"master": _stop(master), "aerial": _stop(aerial)}
            stats = net.stats()
    res = analyse(out, cell, p, t_cut, t_restore)
    res["exit_codes"] = rc
    res["link_stats"] = stats
    res["checks"]["clean_exit"] = rc == {"master": 0, "aerial": 0}
    res["ok"] = all(res["checks"].values())
    (out / "result.json").write_text(json.dumps(res, indent=2, default=float))
    return res


# ---- the table and the command ------------------------------------------------------------------
def _cut_text(r: dict[str, Any]) -> str:
    if r["cut_s"] <= 0:
        return ""
    return f"{r['hold_after_last_rx_s'] * 1e3:.0f} / {r['reconnect_s']:.2f} / {r['left_hold_via'] or '-'}"


COLUMNS = (
    ("cell", lambda r: r["cell"]),
    ("d +- j [ms]", lambda r: f"{r['delay_ms']:g} +- {r['jitter_ms']:g}"),
    ("loss", lambda r: f"{r['loss']:.0%}"),
    ("RTT p50 model", lambda r: f"{r['model_rtt_p50_ms']:.1f}"),
    ("RTT p50 / p99 master", lambda r: f"{r['rtt_master_p50_ms']:.1f} / {r['rtt_master_p99_ms']:.1f}"),
    ("RTT p50 / p99 aerial", lambda r: f"{r['rtt_aerial_p50_ms']:.1f} / {r['rtt_aerial_p99_ms']:.1f}"),
    ("one-way p50 model", lambda r: f"{r['model_one_way_p50_ms']:.1f}"),
    ("up true / est", lambda r: f"{r['up_true_p50_ms']:.1f} / {r['up_est_p50_ms']:.1f}"),
    ("down true / est", lambda r: f"{r['down_true_p50_ms']:.1f} / {r['down_est_p50_ms']:.1f}"),
    ("est +- bound", lambda r: f"{r['one_way_bound_ms']:.1f}"),
    ("max T_i [N]", lambda r: f"{r['thrust_max_N']:.2f}"),
    ("max e_p free / tangential / lead / hold [cm]", lambda r: " / ".join(
        f"{r[k] * 100:.1f}" for k in ("e_p_max_free_m", "e_p_max_tangential_m", "contact_lead_max_m",
                                      "e_p_max_hold_m"))),
    ("max cmd gap [ms] / stall HOLDs / run", lambda r: f"{r['max_cmd_gap_ms']:.0f} / {r['spurious_holds']} / "
                                                       f"{r.get('attempt', 1)}"),
    ("max feedback master / aerial [N]", lambda r: f"{r['feedback_max_N']:.2f} / {r['w_filt_max_N']:.2f}"),
    ("cut: HOLD after last rx [ms] / link back [s] / left HOLD to", _cut_text),
    ("ok", lambda r: "yes" if r["ok"] else "NO"),
)


def markdown(results: list[dict[str, Any]]) -> str:
    heads = [h for h, _ in COLUMNS]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for r in results:
        lines.append("| " + " | ".join(fn(r) for _, fn in COLUMNS) + " |")
    failed = [f"{r['cell']}: " + ", ".join(k for k, v in r["checks"].items() if not v) for r in results if not r["ok"]]
    return "\n".join(lines + ([""] + ["failed " + f for f in failed] if failed else [])) + "\n"


def run_matrix(*, out: str | Path, cells: tuple[Cell, ...] = FULL, params: MatrixParams | None = None) -> int:
    out = Path(out)
    results = []
    for cell in cells:
        print(f"netem-matrix: {cell.name} ...", flush=True)
        try:
            r = run_cell(cell, out / cell.name, params)
        except Exception as exc:  # noqa: BLE001 - one broken cell is a row, not the end of the matrix
            r = {"cell": cell.name, "delay_ms": cell.delay_ms, "jitter_ms": cell.jitter_ms, "loss": cell.loss,
                 "cut_s": cell.cut_s, "ok": False, "checks": {"ran": False}, "error": str(exc)}
        print(f"netem-matrix: {cell.name} {'ok' if r['ok'] else 'FAILED'}", flush=True)
        results.append(r)
        (out / "matrix.json").write_text(json.dumps(results, indent=2, default=float))
    table = markdown([r for r in results if "error" not in r])
    errors = [f"{r['cell']}: error {r['error']}" for r in results if "error" in r]
    (out / "matrix.md").write_text(table + "\n".join(errors))
    print(table + "\n".join(errors))
    return 0 if all(r["ok"] for r in results) else 1


def register(subparsers: Any) -> None:
    ap = subparsers.add_parser("netem-matrix", help="station processes over an emulated delay/loss/cut matrix")
    ap.add_argument("--out", default=None, help="output folder (default teleop-out/netem-matrix-<time>)")
    ap.add_argument("--quick", action="store_true", help="the CI subset only: " + ", ".join(c.name for c in QUICK))
    ap.add_argument("--proto", default="udp", choices=("udp", "tcp"), help="zenoh endpoint for the station link")
    ap.add_argument("--cells", default=None, help="comma-separated cell names (see --quick for the format)")
    ap.set_defaults(func=_main)


def _main(args: Any) -> int:
    cells = QUICK if args.quick else FULL
    if args.cells:
        by_name = {c.name: c for c in FULL + QUICK}
        cells = tuple(by_name[n] for n in args.cells.split(","))
    out = args.out or f"teleop-out/netem-matrix-{time.strftime('%Y%m%d-%H%M%S')}"
    return run_matrix(out=out, cells=cells, params=dataclasses.replace(MatrixParams(), proto=args.proto))
