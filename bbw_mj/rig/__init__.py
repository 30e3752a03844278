"""Everything that touches MuJoCo.

:mod:`~bbw_mj.rig.spec` builds the rig and the cylinder bench from a testbed
with MjSpec; :mod:`~bbw_mj.rig.accessor` reads and writes the rig's named
quantities (:class:`~bbw_mj.rig.accessor.Rig`); :mod:`~bbw_mj.rig.plant` and
:mod:`~bbw_mj.rig.plant_native` are the hydraulic cylinder's step (Python, compiled),
which :mod:`~bbw_mj.rig.stepping` runs between ``mj_step1`` and ``mj_step2``;
:mod:`~bbw_mj.rig.layout` reads MuJoCo's published struct layout;
:mod:`~bbw_mj.rig.sensors` models the sensors; :mod:`~bbw_mj.rig.summary`
lists a testbed's key figures.
"""
