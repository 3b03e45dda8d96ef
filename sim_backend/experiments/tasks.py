"""The three manipulation tasks (paper V.D, Fig. 8): cart pulling, plug pulling, push-and-slide.

Expected interaction direction (the "truth" the feedback is compared with, from the simulated world,
never used for control): for the pull tasks the hook force on the vehicle (it points from the tool tip
towards the pulled object); for push-and-slide the wall's outward normal (-x): the blocked vehicle
lags its desired pose, so the feedback pushes the operator back, away from the wall.

Direction claim: among the samples in interaction (|force| > ``F_MIN_N``) with feedback rendered,
the share with cosine > ``COS_MIN`` is at least ``FRACTION_MIN``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim_backend.experiments.figures import Row, panels
from sim_backend.experiments.signals import Run, cosine
from sim_backend.experiments.spec import Claim, ExperimentSpec

COS_MIN = 0.9
FRACTION_MIN = 0.9
F_MIN_N = 1.0  # interaction force that counts as "interacting" [N]
CART_MOVED_MIN_M = 0.2  # the cart must be pulled at least this far back along its rail [m]
SLIDE_MIN_M = 0.1  # the tool must slide at least this far along the wall while pressing on it [m]
WALL_NORMAL = np.array([-1.0, 0.0, 0.0])  # push_and_slide wall (plane x = 1.0) outward normal


def _direction(r: Run, ref: np.ndarray, interacting: np.ndarray, key: str) -> tuple[dict, Claim, str]:
    f = r.a["w_filt_world"][:, :3]
    rendered = np.linalg.norm(f, axis=1) > 0
    m = interacting & rendered
    cos = cosine(f, ref)
    frac = float(np.mean(cos[m] > COS_MIN)) if m.any() else float("nan")
    rec = {f"{key}_samples": int(interacting.sum()), f"{key}_rendered_fraction":
           float(m.sum() / max(1, interacting.sum())),
           f"{key}_cos_median": float(np.nanmedian(cos[m])) if m.any() else float("nan"),
           f"{key}_cos_fraction": frac,
           "feedback_force_max_N": float(np.max(np.linalg.norm(f, axis=1)))}
    return rec, Claim(f"{key}_feedback_direction", "", frac, ">=", FRACTION_MIN, "fraction"), key


def _thrust_ok(r: Run) -> dict:
    return {"thrust_margin_min_N": float(np.min(r.a["thrust_margin"])),
            "interaction_feasible_fraction": float(np.mean(r.a["feasible"]))}


# ---- cart ------------------------------------------------------------------------------------------
def cart_metrics(runs: dict[str, Run]) -> tuple[dict, list[Claim]]:
    r = runs["run"]
    hf = r.truth["world.hook_force_world"]
    inter = (r.truth["world.hooked"] == "cart") & (np.linalg.norm(hf, axis=1) > F_MIN_N)
    out, c, _ = _direction(r, hf, inter, "pull")
    cart = r.truth["world.cart_position"]
    hooked = r.truth["world.hooked"] == "cart"
    out |= {"hooked_at_s": float(r.t[np.argmax(hooked)]) if hooked.any() else float("nan"),
            "cart_moved_back_m": float(-np.nanmin(cart)), "cart_final_m": float(cart[-1]),
            "hook_force_max_N": float(np.max(np.linalg.norm(hf, axis=1)))} | _thrust_ok(r)
    claims = [Claim(c.id, f"feedback points towards the cart (cos > {COS_MIN}) while pulling it", c.measured,
                    c.op, c.threshold, c.unit),
              Claim("cart_moved", "task completes: the cart is pulled back along its rail",
                    out["cart_moved_back_m"], ">=", CART_MOVED_MIN_M, "m")]
    return out, claims


# ---- plug ------------------------------------------------------------------------------------------
def plug_metrics(runs: dict[str, Run]) -> tuple[dict, list[Claim]]:
    r = runs["run"]
    hf = r.truth["world.hook_force_world"]
    seated = (r.truth["world.plug_detached"] < 0.5) & (r.truth["world.hooked"] == "plug")
    inter = seated & (np.linalg.norm(hf, axis=1) > F_MIN_N)
    out, c, _ = _direction(r, hf, inter, "pull")
    det = r.truth["world.plug_detached"] > 0.5
    out |= {"plug_detached": bool(det.any()), "plug_detach_s": float(r.t[np.argmax(det)]) if det.any() else None,
            "plug_peak_force_N": float(np.max(r.truth["world.plug_peak_force"]))} | _thrust_ok(r)
    claims = [Claim(c.id, f"feedback points towards the plug (cos > {COS_MIN}) while pulling it", c.measured,
                    c.op, c.threshold, c.unit),
              Claim("plug_out", "task completes: the plug comes out of its socket (1 = detached)",
                    float(det.any()), ">=", 1.0, "")]
    return out, claims


# ---- push and slide ------------------------------------------------------------------------------------
def push_metrics(runs: dict[str, Run]) -> tuple[dict, list[Claim]]:
    r = runs["run"]
    fw = r.truth["world.surface.wall"]
    inter = np.linalg.norm(fw, axis=1) > F_MIN_N
    out, c, _ = _direction(r, np.broadcast_to(WALL_NORMAL, fw.shape), inter, "push")
    y = r.truth["p_world"][:, 1]
    slide = float(np.ptp(y[inter])) if inter.any() else 0.0
    out |= {"contact_time_s": float(inter.sum() * np.median(np.diff(r.t))), "slide_along_wall_m": slide,
            "wall_force_max_N": float(np.max(np.linalg.norm(fw, axis=1)))} | _thrust_ok(r)
    claims = [Claim(c.id, f"feedback points against the wall normal (cos > {COS_MIN}) while pressing on it",
                    c.measured, c.op, c.threshold, c.unit),
              Claim("slid_along_wall", "task completes: the tool slides along the wall while pressing on it",
                    slide, ">=", SLIDE_MIN_M, "m")]
    return out, claims


# ---- figures ---------------------------------------------------------------------------------------
def _style(row: Row) -> Row:
    row.styles = ("C0-", "C1-", "C2-", "C0--", "C1--", "C2--")
    return row


def cart_figures(runs: dict[str, Run], out: Path) -> list[Path]:
    r = runs["run"]
    return _fig(r, out, "cart_pull", "Cart pulling", "world.hook_force_world",
                Row("cart along rail [m]", [r.truth["world.cart_position"]], ("cart",)))


def plug_figures(runs: dict[str, Run], out: Path) -> list[Path]:
    r = runs["run"]
    return _fig(r, out, "plug_pull", "Plug pulling", "world.hook_force_world",
                Row("plug detached", [r.truth["world.plug_detached"]], ("detached",)))


def push_figures(runs: dict[str, Run], out: Path) -> list[Path]:
    r = runs["run"]
    return _fig(r, out, "push_and_slide", "Push-and-slide", "world.surface.wall",
                Row("tool y along wall [m]", [r.truth["p_world"][:, 1]], ("y",)))


def _fig(r: Run, out: Path, name: str, title: str, force_key: str, extra: Row) -> list[Path]:
    rows = [_style(Row("position [m] (dashed: desired)", [np.hstack([r.a["p_world"], r.a["p_d_world"]])],
                       ("x", "y", "z", "", "", ""))),
            Row("feedback force [N]", [r.a["w_filt_world"][:, :3]]),
            Row("interaction force on AM [N]", [r.truth[force_key]]),
            Row("master v_c [m/s]", [r.m["xi_c"][:, :3]]), extra]
    return [panels(out / f"{name}.png", [r.t], rows, title=f"{title}: wrench feedback (Fig. 8)")]


_NOTE = ("Feedback gains K1, K2 as in paper V.A (the x5 of V.C is applied in external_pull). "
         "Scripted operator hand (200 N/m grip) in position mode.")
SPECS = {
    "cart_pull": ExperimentSpec(
        name="cart_pull", title="hook the cart handle and pull the cart back", paper="V.D, Fig. 8a",
        world="cart_pull", operator="cart_pull", operator_short="cart_pull_short",
        metrics=cart_metrics, figures=cart_figures, notes=_NOTE),
    "plug_pull": ExperimentSpec(
        name="plug_pull", title="hook the plug and pull it out of the wall socket", paper="V.D, Fig. 8b",
        world="plug_pull", operator="plug_pull", metrics=plug_metrics, figures=plug_figures,
        notes=_NOTE),
    "push_and_slide": ExperimentSpec(
        name="push_and_slide", title="push the tool against the wall and slide along it", paper="V.D, Fig. 8c",
        world="push_and_slide", operator="push_and_slide", operator_short="push_and_slide_short",
        metrics=push_metrics, figures=push_figures, notes=_NOTE),
}
