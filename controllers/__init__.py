"""Controllers of the loop: measurements and a reference in, a valve command out.

The protocol is :class:`bbw_mj.controllers.base.Controller`; :mod:`bbw_mj.controllers.registry`
names every controller (``make_controller(spec, model_testbed, period, **options)``;
``register_controller`` adds one; file, module and plug-in specs are resolved there).
One module per controller: :mod:`.feedback_linearization` (eqs. 8–18),
:mod:`.adaptive_feedback_linearization` (the default: that law with online flow-gain
estimates; its margins in :mod:`.fl_margin`),
:mod:`.pid` (the baseline, tuned by :mod:`.pid_tuning`), :mod:`.open_loop`.
Controllers import only bbw_mj's base modules, params, physics and feel.
"""

from bbw_mj.controllers.registry import (CONTROLLERS, ENTRY_POINT_GROUP, FEEDBACK_CONTROLLERS,
                                         REGISTRY, ControllerSpecError, controller_entry,
                                         make_controller, register_controller)

__all__ = ["CONTROLLERS", "ENTRY_POINT_GROUP", "FEEDBACK_CONTROLLERS", "REGISTRY",
           "ControllerSpecError", "controller_entry", "make_controller", "register_controller"]
