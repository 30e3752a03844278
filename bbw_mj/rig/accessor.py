"""Build the MuJoCo testbed from parameters with MjSpec, and look names up.

The MJCF in models/ gives the structure; :func:`build_spec` overwrites every
number from a :class:`~bbw_mj.params.Testbed` (no XML templating), so a sweep
is a ``Testbed.replace`` away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco


@dataclass(frozen=True)
class RigIndex:
    """Addresses of the named parts of a compiled testbed (looked up once)."""

    pedal_qpos: int
    pedal_dof: int
    cylinder_qpos: int
    cylinder_dof: int
    piston_qpos: int
    piston_dof: int
    pad_body: int
    pad_site: int
    rod_eye_site: int
    rod_end_site: int
    rest_key: int
    sensor_pedal_angle: int
    sensor_piston_position: int
    sensor_piston_velocity: int
    sensor_pad_force: int

    @classmethod
    def of(cls, model: mujoco.MjModel) -> "RigIndex":
        def jnt(name):
            j = model.joint(name)
            return int(j.qposadr[0]), int(j.dofadr[0])

        def sens(name):
            return int(model.sensor(name).adr[0])

        pq, pd = jnt("pedal_hinge")
        cq, cd = jnt("cylinder_pivot")
        sq, sd = jnt("piston_slide")
        return cls(pq, pd, cq, cd, sq, sd,
                   model.body("pad").id, model.site("pedal_pad").id,
                   model.site("rod_eye").id, model.site("rod_end").id,
                   model.key("rest").id,
                   sens("pedal_angle"), sens("piston_position"),
                   sens("piston_velocity"), sens("pad_force"))


def apply_pad_force(model: mujoco.MjModel, data: mujoco.MjData, idx: RigIndex,
                    force_N: float) -> None:
    """Push the pad with ``force_N`` perpendicular to the lever (site x axis)."""
    data.xfrc_applied[idx.pad_body, :3] = force_N * data.site_xmat[idx.pad_site].reshape(3, 3)[:, 0]


_FRICTION_DOF = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)


def seal_friction_force(data: mujoco.MjData, dof: int) -> float:
    """Seal friction on the piston along +s_k in the last step, N (eq. 3 in the plant):
    joint damping (viscous a_f·ṡ) plus the frictionloss constraint force (Coulomb, sticking)."""
    force = float(data.qfrc_damper[dof])
    n = data.nefc
    if n:        # a handful of rows: plain Python beats numpy masks here
        types, ids = data.efc_type[:n].tolist(), data.efc_id[:n].tolist()
        forces = data.efc_force[:n].tolist()
        for ty, i, f in zip(types, ids, forces):
            if ty == _FRICTION_DOF and i == dof:
                force += f
    return force


def loop_gap(data: mujoco.MjData, idx: RigIndex) -> float:
    """Distance between rod eye and rod end, m (the loop-closure residual)."""
    xpos = data.site_xpos
    return math.dist(xpos[idx.rod_eye_site].tolist(), xpos[idx.rod_end_site].tolist())


def reset_to_rest(model: mujoco.MjModel, data: mujoco.MjData, idx: RigIndex) -> None:
    """Reset to the rest keyframe and recompute derived quantities."""
    mujoco.mj_resetDataKeyframe(model, data, idx.rest_key)
    mujoco.mj_forward(model, data)
