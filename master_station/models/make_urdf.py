"""Generate factr_leader_7dof.urdf: a FACTR-style 7-DoF leader arm with Dynamixel-class links.

Run ``python master_station/models/make_urdf.py`` to regenerate; the URDF is committed.
Kinematics: z-y-z-y-z-y-z revolute chain (shoulder 3, elbow 1, wrist 3); links are aluminium
tubes with a Dynamixel servo at each joint; total moving mass about 1.5 kg.
What a URDF cannot carry lives in ``master_station.arm_model.ArmModelParams``: the reflected rotor
inertia (pinocchio ``model.armature``, which makes the 1 kHz joint loops well conditioned) and the
neutral posture q_neutral = (0, 0.7, 0, -1.8, 0, 1.1, 0) rad (handle upright, ~0.63 m above the base).
The ``dynamics`` damping/friction tags below are the nominal friction the observer models.
"""

from pathlib import Path

# (name, axis, offset of the joint from the parent joint [m], link mass [kg], link length along z [m],
#  effort limit [N m], velocity limit [rad/s], lower, upper [rad])
LINKS = [
    ("link1", "0 0 1", (0.0, 0.0, 0.10), 0.30, 0.06, 8.0, 4.0, -2.9, 2.9),
    ("link2", "0 1 0", (0.0, 0.0, 0.06), 0.28, 0.25, 8.0, 4.0, -1.8, 1.8),
    ("link3", "0 0 1", (0.0, 0.0, 0.25), 0.22, 0.05, 4.0, 4.0, -2.9, 2.9),
    ("link4", "0 1 0", (0.0, 0.0, 0.05), 0.22, 0.22, 4.0, 4.0, -2.6, 0.1),
    ("link5", "0 0 1", (0.0, 0.0, 0.22), 0.16, 0.05, 1.5, 6.0, -2.9, 2.9),
    ("link6", "0 1 0", (0.0, 0.0, 0.05), 0.14, 0.06, 1.5, 6.0, -1.9, 1.9),
    ("link7", "0 0 1", (0.0, 0.0, 0.06), 0.12, 0.04, 1.5, 6.0, -2.9, 2.9),
]
HANDLE_OFFSET = 0.06  # handle (end-effector) frame beyond joint 7 [m]
RADIUS = 0.025  # link tube + servo radius for the inertia estimate [m]


def inertial(mass: float, length: float) -> str:
    # solid cylinder along z, CoM at mid-length
    ixx = mass * (3 * RADIUS**2 + length**2) / 12.0
    izz = 0.5 * mass * RADIUS**2
    return (
        f'    <inertial><origin xyz="0 0 {length / 2:.4f}"/><mass value="{mass:.4f}"/>'
        f'<inertia ixx="{ixx:.6e}" ixy="0" ixz="0" iyy="{ixx:.6e}" iyz="0" izz="{izz:.6e}"/></inertial>\n'
    )


def build() -> str:
    out = ['<?xml version="1.0"?>\n<robot name="factr_leader_7dof">\n']
    out.append('  <link name="base_link">\n' + inertial(0.8, 0.08) + "  </link>\n")
    parent = "base_link"
    for i, (name, axis, off, mass, length, effort, vel, lo, hi) in enumerate(LINKS, start=1):
        out.append(f'  <link name="{name}">\n' + inertial(mass, length) + "  </link>\n")
        out.append(
            f'  <joint name="joint{i}" type="revolute">\n'
            f'    <parent link="{parent}"/><child link="{name}"/>\n'
            f'    <origin xyz="{off[0]} {off[1]} {off[2]}" rpy="0 0 0"/><axis xyz="{axis}"/>\n'
            f'    <limit lower="{lo}" upper="{hi}" effort="{effort}" velocity="{vel}"/>\n'
            f'    <dynamics damping="0.02" friction="0.01"/>\n'
            f"  </joint>\n"
        )
        parent = name
    out.append('  <link name="handle">\n' + inertial(0.05, 0.02) + "  </link>\n")
    out.append(
        '  <joint name="handle_joint" type="fixed">\n'
        f'    <parent link="{parent}"/><child link="handle"/>\n'
        f'    <origin xyz="0 0 {HANDLE_OFFSET}" rpy="0 0 0"/>\n  </joint>\n'
    )
    out.append("</robot>\n")
    return "".join(out)


if __name__ == "__main__":
    path = Path(__file__).with_name("factr_leader_7dof.urdf")
    path.write_text(build())
    print(f"wrote {path}")
