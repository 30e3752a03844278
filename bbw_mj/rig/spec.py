"""Build the rig (models/testbed.xml) and the cylinder bench (models/cylinder_bench.xml)
from a :class:`~bbw_mj.params.testbed.Testbed` with MjSpec.

The MJCF gives the structure; :func:`build_spec` and :func:`build_bench_spec`
overwrite every geometric, inertial and friction number from the parameters
(no XML templating), so a variant is a ``Testbed.replace`` away.  The
constraint softness (solref/solimp of the loop closure, the end stops and the
dry friction) is not a parameter: it stays as the MJCF default class
``stiff`` sets it (:func:`constraint_softness` reads it back).
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco

from bbw_mj.params.testbed import Testbed, models_dir
from bbw_mj.physics.hydraulics import rest_pressures
from bbw_mj.physics.kinematics import PISTON_INERTIA_CM, LeverKinematics

#: The MJCF default class holding the constraint softness of the steel parts.
STIFF_CLASS = "stiff"
#: The actuators whose activations hold the spool's position and rate (spool dynamics
#: only), appended after ``chamber_1``, ``chamber_2`` (models/testbed.xml).
SPOOL_ACTUATORS = ("spool_position", "spool_velocity")


def rig_xml_path() -> Path:
    """The testbed MJCF (structure and reference defaults)."""
    return models_dir() / "testbed.xml"


def scene_xml_path() -> Path:
    """The viewer scene that includes the testbed."""
    return models_dir() / "scene.xml"


def _quat_about_y(angle: float) -> list[float]:
    return [math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0]


def build_spec(testbed: Testbed, *, scene: bool = False,
               timestep: float | None = None) -> mujoco.MjSpec:
    """An MjSpec of the rig with every geometric and inertial value from ``testbed``."""
    path = scene_xml_path() if scene else rig_xml_path()
    spec = mujoco.MjSpec.from_file(str(path))
    g, i, c = testbed.geometry, testbed.inertia, testbed.cylinder
    kin = LeverKinematics.from_testbed(testbed)
    spec.modelname = f"bbw_testbed_{testbed.name}"
    if timestep is not None:
        spec.option.timestep = timestep

    pedal = spec.body("pedal")
    pedal.mass = 0.5
    lever_I = i.I_pedal - i.pad_mass * g.r2 ** 2
    pedal.inertia = [lever_I] * 3
    pedal.ipos = [0.0, 0.0, 0.0]
    spec.site("rod_eye").pos = [0.0, 0.0, -g.r1]
    spec.geom("lever").fromto = [0.0, 0.0, 0.02, 0.0, 0.0, -g.r2]
    pad = spec.body("pad")
    pad.pos = [0.0, 0.0, -g.r2]
    # A massless pad is allowed: MuJoCo needs a positive mass, so keep a trace.
    pad.mass = max(i.pad_mass, 1e-9)
    pad.inertia = [1e-9] * 3

    cx, cz = kin.mount
    cyl = spec.body("cylinder")
    cyl.pos = [cx, 0.0, cz]
    cyl.quat = _quat_about_y(math.pi + g.alpha)
    cyl.mass = i.cylinder_mass
    cyl.inertia = [i.cylinder_inertia] * 3
    spec.geom("barrel").fromto = [-0.01, 0.0, 0.0, kin.closed_length, 0.0, 0.0]
    spec.geom("barrel").size = [c.bore / 2 + 0.005, 0, 0]

    piston = spec.body("piston")
    piston.pos = [kin.closed_length, 0.0, 0.0]
    piston.mass = i.m_piston
    piston.inertia = [PISTON_INERTIA_CM] * 3
    spec.geom("rod").fromto = [-kin.closed_length, 0.0, 0.0, 0.0, 0.0, 0.0]
    spec.geom("rod").size = [c.rod / 2, 0, 0]
    configure_cylinder(spec, testbed)

    spec.key("rest").qpos = [0.0, 0.0, g.s_k0]
    spec.key("rest").act = rest_activation(testbed)
    return spec


def rest_activation(testbed: Testbed) -> list[float]:
    """Activation vector at rest: [p1, p2] (+ spool [0, 0]), Pa."""
    p1, p2 = rest_pressures(testbed.cylinder, testbed.fluid)
    return [p1, p2] + ([0.0, 0.0] if testbed.valve.spool_dynamics else [])


def configure_cylinder(spec: mujoco.MjSpec, testbed: Testbed) -> None:
    """Stroke, seal friction and the ``cylinder`` actuator from parameters.

    Shared by the pedal rig and the isolated cylinder bench; the end stops' and
    the dry friction's softness come from the joint's MJCF class.
    """
    c, fr = testbed.cylinder, testbed.friction
    slide = spec.joint("piston_slide")
    slide.range = [0.0, c.stroke]
    if not c.end_stops:
        slide.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    # Eq. (3) in the plant: viscous part as joint damping, Coulomb part as
    # MuJoCo's frictionloss constraint (real sticking below b_f); the smooth seal's
    # b_f·tanh(ṡ/ε) is part of the hydraulic force (physics.hydraulics.hydraulic_step).
    slide.damping = [fr.viscous, 0.0, 0.0]
    slide.frictionloss = fr.coulomb if fr.model == "sticking" else 0.0
    if testbed.valve.spool_dynamics:
        # The spool's position and rate as activations after p1, p2 (chamber_1, chamber_2).
        for name in SPOOL_ACTUATORS:
            act = spec.add_actuator()
            act.name, act.target = name, "piston_slide"
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.dyntype = mujoco.mjtDyn.mjDYN_INTEGRATOR
            act.gainprm = [0.0] * len(act.gainprm)
            act.ctrllimited = act.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE


def bench_xml_path() -> Path:
    """The isolated cylinder bench (cylinder + valve driving a damped mass)."""
    return models_dir() / "cylinder_bench.xml"


def build_bench_spec(testbed: Testbed, *, load_mass: float = 5.0,
                     load_damping: float = 0.0, timestep: float | None = None,
                     s_k0: float | None = None) -> mujoco.MjSpec:
    """The cylinder bench with the testbed's cylinder, valve and fluid.

    ``load_mass`` (kg) is added to the piston's m_piston; ``load_damping``
    (N·s/m) is a viscous load on the slide on top of the seal's a_f.
    """
    spec = mujoco.MjSpec.from_file(str(bench_xml_path()))
    if timestep is not None:
        spec.option.timestep = timestep
    configure_cylinder(spec, testbed)
    spec.body("piston").mass = testbed.inertia.m_piston + load_mass
    slide = spec.joint("piston_slide")
    slide.damping = [testbed.friction.viscous + load_damping, 0.0, 0.0]
    s0 = testbed.geometry.s_k0 if s_k0 is None else s_k0
    spec.key("rest").qpos = [s0]
    spec.key("rest").act = rest_activation(testbed)
    return spec


def constraint_softness(spec: mujoco.MjSpec) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(solref, solimp) of the steel parts as the spec's MJCF class ``stiff`` sets them.

    solref = (time constant s, damping ratio); solimp = (dmin, dmax, width m,
    midpoint, power).  Read from the end stops (rig and bench); the rig's loop
    closure and the dry friction carry the same values.
    """
    joint = spec.find_default(STIFF_CLASS).joint
    return tuple(map(float, joint.solref_limit)), tuple(map(float, joint.solimp_limit))


def build_model(testbed: Testbed, **kwargs) -> mujoco.MjModel:
    """Compile the testbed (see :func:`build_spec`)."""
    return build_spec(testbed, **kwargs).compile()


def model_xml(testbed: Testbed, *, scene: bool = True, **kwargs) -> str:
    """The testbed as a self-contained MJCF string (for MuJoCo's viewer)."""
    spec = build_spec(testbed, scene=scene, **kwargs)
    spec.compile()
    return spec.to_xml()
