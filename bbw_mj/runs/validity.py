"""Can a run's numbers be trusted?  The pre-run guard and the run's ``warnings`` list.

:func:`check_run` is the guard before a run: the scenario within the bounds of
every kind at the run's control rate (a ParameterError otherwise), then the
hydraulic mode against the physics step and the control rate
(:func:`bbw_mj.physics.resolution.resolution_problems`).  :class:`RunGuard` is
a loop sink placed after the log's: at the start it writes the guard's warnings
into the log's ``/events``, during the run it keeps the MuJoCo warnings the loop
reports, and :meth:`RunGuard.warnings` is the ``warnings`` list of
``summary.json``: one entry (``kind``, ``message``, and ``count`` or
``suggestion``) per guard problem, per MuJoCo warning and for cavitation steps.
"""

from __future__ import annotations

from pathlib import Path

from bbw_mj.errors import ParameterError
from bbw_mj.params.scenarios import check_scenario
from bbw_mj.physics.resolution import Problem, resolution_problems


def physics_step_of(spec) -> float:
    """The run's physics step, s: the spec's, else the model's default."""
    if spec.physics_step is not None:
        return float(spec.physics_step)
    from bbw_mj.rig.spec import build_spec
    return float(build_spec(spec.testbed).option.timestep)


def check_run(spec, where: str | Path | None = None) -> list[Problem]:
    """The guard's problems of ``spec`` (a :class:`~bbw_mj.runs.spec.RunSpec`); raises
    ParameterError (naming ``where``, the scenario file) if the scenario is out of bounds."""
    check_scenario(spec.scenario, spec.control_period, where)
    _, problems = resolution_problems(spec.testbed, physics_step_of(spec), spec.control_period)
    return problems


def refuse_untrusted(problems: list[Problem]) -> None:
    """Raise a one-line ParameterError for ``--strict`` if the guard found a problem."""
    if problems:
        p = problems[0]
        more = "" if len(problems) == 1 else f"; also {problems[1].kind}"
        raise ParameterError(p.kind, p.value, p.allowed,
                             f"--strict: {p.message}{more}; suggested: "
                             + " ".join(q.suggestion for q in problems))


class RunGuard:
    """A loop sink (after the log's sink ``log``) that records what makes a run suspect."""

    def __init__(self, spec, log=None, problems: list[Problem] | None = None):
        self.problems = check_run(spec) if problems is None else problems
        self.log = log
        self.mujoco: list[tuple[float, str]] = []

    def start(self, info: dict) -> None:
        if self.log is not None:
            for p in self.problems:
                self.log.warning(0.0, f"{p.message}; suggested: {p.suggestion}")

    def sample(self, index: int, values: dict, terms: dict) -> None:
        pass

    def samples(self, start, rows, terms, terms_of) -> None:   # no per-sample work
        pass

    def warning(self, t: float, text: str) -> None:
        self.mujoco.append((t, text))

    def finish(self, status: str, message: str = "") -> None:
        pass

    def warnings(self, result=None) -> list[dict]:
        """The ``warnings`` list of ``summary.json`` (``result``: the SimResult, if any)."""
        out = [{"kind": p.kind, "message": p.message, "suggestion": p.suggestion}
               for p in self.problems]
        counts = dict(result.warnings) if result is not None else {}
        for t, text in self.mujoco:
            out.append({"kind": "mujoco", "message": text, "time": t})
        for name, n in counts.items():
            out.append({"kind": "mujoco", "message": f"{name} raised {n} times", "count": n})
        cavitation = result.cavitation_steps if result is not None else 0
        if cavitation:
            out.append({"kind": "cavitation", "count": int(cavitation),
                        "message": f"{cavitation} physics steps with a chamber pressure "
                                   "at the cavitation floor p_vapour"})
        return out
