"""The vehicle as MJCF (MuJoCo's model format): bodies, inertias, joints, actuators at sites.

The MJCF describes the same four bodies as :mod:`tiltrotor.model.dynamics`, with the physical
force model (``[forces] model = "physical"``): each thrust is a force along the rotor site's z
axis (the tilted rotor axis) at the rotor point, with the rotor's drag torque about the same
axis in the same actuator (site transmission, gear [0, 0, 1, 0, 0, -spin k_d]); each servo is a
motor on its tilt hinge. Nothing here imports MuJoCo.

Joint order and the permutation
-------------------------------
MuJoCo composes the joints of one body in declaration order, each about an axis of the frame
the previous ones left. R_B^I = Rz(psi) Ry(theta) Rx(phi) is therefore declared psi, theta, phi,
and R_C4^B = Ry(gamma_2) Rx(gamma_1) gamma_2, gamma_1. With the slides x, y, z first and the
thruster hinges alpha_R, alpha_L next, MuJoCo's coordinates are

    qpos = q[QPOS_FROM_Q],  QPOS_FROM_Q = [0, 1, 2, 5, 4, 3, 6, 7, 9, 8]

(and qvel = dq[QPOS_FROM_Q]); the permutation is its own inverse, so q = qpos[QPOS_FROM_Q].
The generalized forces of the disturbances: the force on the vehicle acts on the slides
(``qfrc_applied[0:3]``, as the model's B_d), the force on the load at its centre of mass
(``xfrc_applied`` of body ``load``). The rope joints' viscous friction is joint damping.

Actuator dynamics
-----------------
The actuators are the model's efforts: thrusts [N] and servo torques [N m]. A rotor lag
(``[actuators.rotor]``) is written only on request (``rotor_states``): each thrust actuator then
carries a MuJoCo activation, ``act`` = the thrust [N] and ``ctrl`` = its command, whose rate is
the lag of :mod:`tiltrotor.model.actuators` (``dyntype="user"``: MuJoCo's ``mjcb_act_dyn``, which
:class:`tiltrotor.sim.mujoco_plant.MujocoPlant` supplies). Position servos have no MJCF form:
MujocoPlant computes their torque at every evaluation.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .params import PlantParameters

__all__ = ["QPOS_FROM_Q", "ACTUATOR_NAMES", "mjcf_string", "write_mjcf"]

#: MuJoCo's qpos (and qvel) from our q (and dq): qpos = q[QPOS_FROM_Q], and back the same way.
QPOS_FROM_Q = np.array([0, 1, 2, 5, 4, 3, 6, 7, 9, 8])
#: Actuators in the order of our u = [f_R, f_L, tau_alpha_R, tau_alpha_L].
ACTUATOR_NAMES = ("f_R", "f_L", "tau_alpha_R", "tau_alpha_L")


def _v(values) -> str:
    """Numbers as MJCF text, each with the 17 significant digits that round-trip a double."""
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _inertia(I) -> str:
    """MJCF ``fullinertia``: xx yy zz xy xz yz [kg m^2]."""
    I = np.asarray(I, dtype=float)
    return _v([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def _quat_x(angle: float) -> str:
    """Quaternion (w, x, y, z) of a rotation about X by ``angle`` [rad]."""
    return _v([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])


def mjcf_string(params: PlantParameters, timestep: float = 1e-3, rotor_states: bool = False) -> str:
    """The MJCF text of the vehicle.

    Parameters
    ----------
    params : PlantParameters
        The vehicle. The MJCF always carries the physical force model with the vehicle's
        ``spin`` directions, whatever ``params.forces`` says: eq. (4) as printed is not the
        wrench of any force, so it has no MJCF form.
    timestep : float
        MuJoCo's integration step [s] (the RK4 integrator is selected).
    rotor_states : bool
        Give each thrust actuator an activation (the lagged thrust, ``dyntype="user"``; see
        "Actuator dynamics" above). MuJoCo without the rate callback holds ``act`` constant.
    """
    p = params
    spin = np.asarray(p.spin, dtype=float)
    arm = abs(float(p.d_C2[1]))  # visual sizes only
    prop = 0.45 * arm
    ends = {"right": -1.0, "left": 1.0}
    lines = [
        '<mujoco model="tiltrotor">',
        "  <!-- Written by tiltrotor export-mjcf from the plant parameters (SI units).",
        "       qpos = q[[0, 1, 2, 5, 4, 3, 6, 7, 9, 8]] (tiltrotor.model.mjcf.QPOS_FROM_Q). -->",
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep={quoteattr(repr(float(timestep)))} gravity="0 0 {-p.g_z!r}" '
        'integrator="RK4">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <visual>",
        '    <global offwidth="1280" offheight="720"/>',
        '    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/>',
        "  </visual>",
        "  <asset>",
        '    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.85 0.95" '
        'rgb2="1 1 1" width="64" height="64"/>',
        '    <texture name="grid" type="2d" builtin="checker" rgb1="0.8 0.8 0.78" '
        'rgb2="0.7 0.7 0.68" width="64" height="64"/>',
        '    <material name="grid" texture="grid" texrepeat="10 10"/>',
        "  </asset>",
        "  <default>",
        '    <geom contype="0" conaffinity="0" rgba="0.3 0.3 0.35 1"/>',
        "  </default>",
        "  <worldbody>",
        '    <light pos="0 0 4" dir="0 0 -1" directional="true"/>',
        '    <geom name="floor" type="plane" size="5 5 0.01" pos="0 0 -2" material="grid"/>',
        '    <body name="vehicle">',
        '      <joint name="x" type="slide" axis="1 0 0"/>',
        '      <joint name="y" type="slide" axis="0 1 0"/>',
        '      <joint name="z" type="slide" axis="0 0 1"/>',
        '      <joint name="psi" type="hinge" axis="0 0 1"/>',
        '      <joint name="theta" type="hinge" axis="0 1 0"/>',
        '      <joint name="phi" type="hinge" axis="1 0 0"/>',
        f'      <inertial pos="{_v(p.d_C1)}" mass="{p.m1!r}" fullinertia="{_inertia(p.I1)}"/>',
        f'      <geom name="frame" type="box" size="0.06 {arm!r} 0.015"/>',
        '      <site name="origin" size="0.01"/>',
    ]
    for side, d_c, m, I, sign in (
        ("right", p.d_C2, p.m2, p.I2, -1.0),
        ("left", p.d_C3, p.m3, p.I3, 1.0),
    ):
        suffix = "R" if side == "right" else "L"
        lines += [
            f'      <body name="thruster_{side}" pos="{_v(d_c)}" quat="{_quat_x(sign * p.beta)}">',
            f'        <joint name="alpha_{suffix}" type="hinge" axis="0 1 0"/>',
            f'        <inertial pos="0 0 0" mass="{m!r}" fullinertia="{_inertia(I)}"/>',
            '        <geom type="cylinder" size="0.02 0.03" rgba="0.2 0.2 0.2 1"/>',
            f'        <geom type="cylinder" size="{prop!r} 0.002" pos="0 0 0.035" '
            f'rgba="{0.8 if ends[side] < 0 else 0.2} 0.3 {0.8 if ends[side] > 0 else 0.2} 0.5"/>',
            f'        <site name="rotor_{side}" size="0.01"/>',
            "      </body>",
        ]
    lines += [
        '      <body name="load">',
        f'        <joint name="gamma_2" type="hinge" axis="0 1 0" '
        f'damping="{float(p.mu_gamma[1])!r}"/>',
        f'        <joint name="gamma_1" type="hinge" axis="1 0 0" '
        f'damping="{float(p.mu_gamma[0])!r}"/>',
        f'        <inertial pos="0 0 {-p.rope_length!r}" mass="{p.m4!r}" '
        f'fullinertia="{_inertia(p.I4)}"/>',
        f'        <geom name="rope" type="capsule" size="0.003" '
        f'fromto="0 0 0 0 0 {-p.rope_length!r}" rgba="0.5 0.4 0.3 1"/>',
        f'        <geom name="load" type="sphere" size="0.03" pos="0 0 {-p.rope_length!r}" '
        'rgba="0.8 0.5 0.1 1"/>',
        "      </body>",
        "    </body>",
        "  </worldbody>",
        "  <actuator>",
        "    <!-- thrust along the rotor axis with its drag torque -spin k_d about that axis -->",
    ]
    # a general actuator's default gain is 1 on act (with an activation) or on ctrl
    kind, dyn = ("general", ' dyntype="user"') if rotor_states else ("motor", "")
    for name, side, s in (("f_R", "right", spin[0]), ("f_L", "left", spin[1])):
        lines.append(
            f'    <{kind} name="{name}" site="rotor_{side}" gear="0 0 1 0 0 {_v(-s * p.k_d)}"{dyn}/>'
        )
    lines += [
        '    <motor name="tau_alpha_R" joint="alpha_R"/>',
        '    <motor name="tau_alpha_L" joint="alpha_L"/>',
        "  </actuator>",
        "</mujoco>",
        "",
    ]
    return "\n".join(lines)


def write_mjcf(params: PlantParameters, out: str | Path, timestep: float = 1e-3) -> Path:
    """Write :func:`mjcf_string` to ``out``; returns the path."""
    path = Path(out)
    path.write_text(mjcf_string(params, timestep))
    return path
