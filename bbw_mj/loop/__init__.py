"""The simulation loop and what it owns.

:mod:`~bbw_mj.loop.simulate` runs the closed loop; :mod:`~bbw_mj.loop.timing`
checks the control period against the physics step (the only place);
:mod:`~bbw_mj.loop.channels` is the table of recorded channels;
:mod:`~bbw_mj.loop.metrics` computes a run's figures of merit as a sink;
:mod:`~bbw_mj.loop.open_loop` runs the rig or the bench without a controller.
"""
