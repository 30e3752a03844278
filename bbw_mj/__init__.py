"""bbw-mj: a MuJoCo simulator of a hydraulic brake-by-wire pedal simulator.

Implements "Nonlinear Control Design for Implementation of Specific Pedal
Feeling in Brake-By-Wire Car Design Concepts": the pedal-feel trajectory
generator (eq. 1), the testbed model (eqs. 2–7) and the feedback-linearizing
tracking controller (eqs. 8–18).  See README.md and docs/.

The names below are the public API (``from bbw_mj import RunSpec``); each is
imported from its home module on first use, so ``import bbw_mj`` stays cheap.
Nothing inside the package imports this module.
"""

from importlib import import_module

from bbw_mj.version import __version__

#: Public name → the module that defines it.
_HOMES = {
    # errors
    "BbwError": "bbw_mj.errors", "ParameterError": "bbw_mj.errors",
    "SimulationDiverged": "bbw_mj.errors",
    # parameters
    "Testbed": "bbw_mj.params.testbed", "load_testbed": "bbw_mj.params.testbed",
    "Scenario": "bbw_mj.params.scenarios", "load_scenario": "bbw_mj.params.scenarios",
    "SensorConfig": "bbw_mj.params.sensors", "setting": "bbw_mj.params.presets",
    "SETTINGS": "bbw_mj.params.presets",
    # pedal feel
    "FeelProfile": "bbw_mj.feel.profile", "load_feel_profile": "bbw_mj.feel.profile",
    "PedalFeel": "bbw_mj.feel.solver", "fit_feel_profile": "bbw_mj.feel.fit",
    # controllers
    "make_controller": "bbw_mj.controllers.registry", "CONTROLLERS": "bbw_mj.controllers.registry",
    "register_controller": "bbw_mj.controllers.registry",
    # the rig and the loop
    "build_model": "bbw_mj.rig.spec", "simulate": "bbw_mj.loop.simulate",
    "SimResult": "bbw_mj.loop.simulate", "CHANNELS": "bbw_mj.loop.channels",
    # runs and logs
    "RunSpec": "bbw_mj.runs.spec", "spec_from_log": "bbw_mj.runs.spec",
    "execute": "bbw_mj.runs.execute", "read_log": "bbw_mj.logs.mcap",
    "LogData": "bbw_mj.logs.mcap", "write_report": "bbw_mj.runs.report",
    # studies
    "compare_testbeds": "bbw_mj.studies.compare", "load_sweep": "bbw_mj.studies.sweep.definition",
    "run_sweep": "bbw_mj.studies.sweep.runner", "optimize": "bbw_mj.studies.optimize",
    "make_executor": "bbw_mj.studies.executors",
}

__all__ = ["__version__", *_HOMES]


def __getattr__(name: str):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'bbw_mj' has no attribute {name!r}")
    value = getattr(import_module(home), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
