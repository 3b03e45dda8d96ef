"""Leader-arm rigid-body model (paper eq. 7) from the URDF, evaluated with pinocchio.

M(q), C(q, dq), g(q) and J_ee(q) come straight from pinocchio's algorithms (crba,
computeCoriolisMatrix, computeGeneralizedGravity, getFrameJacobian in LOCAL_WORLD_ALIGNED);
nothing is re-derived by hand. The same model (with the same armature) is used by the simulated
arm in ``sim_backend.master_arm_sim``, so "model" and "plant" differ only by friction and noise.

Frames: the arm base frame is the *operator frame* O (x forward, y left, z up as the arm is
mounted). The end-effector frame is the URDF frame ``handle`` (B2 in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from teleop.config import doc

# the pinocchio algorithms of the 1 kHz path, bound once
_crba, _coriolis, _gravity = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
_frame_placement, _frame_jacobian, _frame_jacobian_at = (pin.updateFramePlacement, pin.getFrameJacobian,
                                                         pin.computeFrameJacobian)
DEFAULT_URDF = Path(__file__).with_name("models") / "factr_leader_7dof.urdf"
EE_FRAME = "handle"


@dataclass(frozen=True)
class ArmModelParams:
    """Which URDF, and what the URDF does not say (reflected rotor inertia, neutral posture)."""

    urdf: str = field(default="", metadata=doc("leader-arm URDF path; empty = the packaged FACTR 7-DoF model"))
    ee_frame: str = field(default=EE_FRAME, metadata=doc("end-effector (handle) frame name in the URDF"))
    armature: tuple[float, ...] = field(
        default=(2e-3, 2e-3, 1.5e-3, 1.5e-3, 1e-3, 1e-3, 1e-3),
        metadata=doc("reflected rotor inertia per joint (Dynamixel-class gearbox) [kg m^2]"),
    )
    q_neutral: tuple[float, ...] = field(
        default=(0.0, 0.7, 0.0, -1.8, 0.0, 1.1, 0.0),
        metadata=doc("neutral / comfortable posture: handle ~0.63 m up, upright, well away from limits [rad]"),
    )


def load_pin_model(params: ArmModelParams | None = None) -> pin.Model:
    """Pinocchio model of the leader arm with the configured armature."""
    params = params or ArmModelParams()
    model = pin.buildModelFromUrdf(str(params.urdf or DEFAULT_URDF))
    if len(params.armature) != model.nv or len(params.q_neutral) != model.nq:
        raise ValueError(f"armature/q_neutral must have {model.nv} entries")
    model.armature[:] = np.asarray(params.armature)
    return model


class ArmModel:
    """Dynamics/kinematics evaluator (refreshed by ``update`` / ``update_kinematics``).

    M, C, g, p_ee and R_ee are live read-only views into this model's pinocchio data (eigenpy maps the
    Eigen storage, which never moves), so refreshing them costs no copy: they always show the last
    pinocchio evaluation on ``self.data`` (``fk`` and ``gravity`` included). J is rebound to the fresh
    array pinocchio returns at each refresh: read ``model.J`` after the update, do not keep it across one.
    Copy anything that must survive the next evaluation."""

    def __init__(self, params: ArmModelParams | None = None, model: pin.Model | None = None) -> None:
        self.params = params or ArmModelParams()
        self.model = model if model is not None else load_pin_model(self.params)
        self.data = self.model.createData()
        self.nv = self.model.nv
        self.ee_id = self.model.getFrameId(self.params.ee_frame)
        if self.ee_id >= len(self.model.frames):
            raise ValueError(f"frame {self.params.ee_frame!r} not in the URDF")
        self.q_lower = self.model.lowerPositionLimit.copy()
        self.q_upper = self.model.upperPositionLimit.copy()
        self.tau_max = self.model.effortLimit.copy()
        self.q_neutral = np.asarray(self.params.q_neutral, dtype=float)
        n = self.nv
        d = self.data
        self.M = d.M  # inertia matrix M(q) (eq. 7); crba's binding symmetrises data.M
        self.C = d.C  # Coriolis matrix C(q, dq), Christoffel factorisation (eq. 7)
        self.g = d.g  # generalised gravity g(q) (eq. 7)
        self.J = np.zeros((6, n))  # J_ee(q), LOCAL_WORLD_ALIGNED: [v; omega] of the handle in O
        oMf = d.oMf[self.ee_id]
        self.p_ee = oMf.translation  # handle position in O [m]
        self.R_ee = oMf.rotation  # handle orientation, O <- B2
        for a in (self.M, self.C, self.g, self.p_ee, self.R_ee):
            a.flags.writeable = False  # views of pinocchio's data: never written through
        self._lwa = pin.LOCAL_WORLD_ALIGNED

    def update(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Refresh M, C, g, J and the handle pose at (q, dq).

        One kinematic pass per quantity pinocchio needs: crba (M), computeCoriolisMatrix (C, and on the
        way oMi and the joint Jacobians data.J, so the frame Jacobian needs no computeJointJacobians of
        its own), computeGeneralizedGravity (g)."""
        m, d, ee = self.model, self.data, self.ee_id
        _crba(m, d, q)
        _coriolis(m, d, q, dq)
        _gravity(m, d, q)
        _frame_placement(m, d, ee)
        self.J = _frame_jacobian(m, d, ee, self._lwa)

    def update_kinematics(self, q: np.ndarray) -> None:
        """Refresh only J and the handle pose at q (for IK)."""
        # one pass: forward kinematics of the handle's support, its placement oMf, and J in LOCAL_WORLD_ALIGNED
        self.J = _frame_jacobian_at(self.model, self.data, q, self.ee_id, self._lwa)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Handle pose (p [m], R) in O at q (copies; not for the 1 kHz path)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMf = self.data.oMf[self.ee_id]
        return oMf.translation.copy(), oMf.rotation.copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) (eq. 7), a view into pinocchio's data (= self.g)."""
        pin.computeGeneralizedGravity(self.model, self.data, q)
        return self.g
