"""Controllers of the loop (protocol: :mod:`controllers.base`).

``make_controller(name, model_testbed, period, **options)`` builds one by name;
the classes are imported on first use.
"""

from __future__ import annotations

#: Names accepted by :func:`make_controller`.
CONTROLLERS = ("feedback-linearization", "pid", "open-loop")


def make_controller(name: str, model_testbed, period: float, **options):
    """A controller by ``name`` for control period ``period`` (s) and its own testbed model.

    Options: 'feedback-linearization' → fields of FeedbackLinearizationConfig;
    'pid' → fields of PidConfig, or ``gains=PidGains(...)``; 'open-loop' →
    ``program=`` (its model_testbed is ignored: it holds no model).
    """
    if name == "feedback-linearization":
        from controllers.feedback_linearization import (
            FeedbackLinearizationConfig,
            FeedbackLinearizingController,
        )
        return FeedbackLinearizingController(model_testbed, period,
                                             FeedbackLinearizationConfig(**options))
    if name == "pid":
        from controllers.pid import PidController
        from controllers.pid_tuning import PidConfig
        gains = options.pop("gains", None)
        return PidController(model_testbed, period, PidConfig(**options), gains=gains)
    if name == "open-loop":
        from controllers.open_loop import OpenLoopValve
        return OpenLoopValve(period, **options)
    from bbw_mj.errors import ParameterError
    raise ParameterError("controller", name, "one of " + ", ".join(CONTROLLERS),
                         "unknown controller")
