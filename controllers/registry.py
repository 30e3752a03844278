"""The controllers by name: one registry that the loop, the command line and the studies read.

Every controller a command or :class:`bbw_mj.runs.spec.RunSpec` runs is named by a
*spec*, resolved here to a :class:`ControllerEntry` (:func:`controller_entry`):

* a built-in name (``feedback-linearization``, ``pid``, …: :data:`CONTROLLERS`);
* a name given to :func:`register_controller` in this process;
* ``path/to/file.py:Class`` — a class (or factory) of a Python file, imported from
  that file (a relative path is relative to the working directory);
* ``pkg.module:Class`` — a class (or factory) of an importable module;
* the name of an installed plug-in: an entry point of the group
  :data:`ENTRY_POINT_GROUP` (``bbw_mj.controllers``) whose value is
  ``pkg.module:Class``, read only when a name is none of the above.

Each entry says what the controller is and how to build it: ``build(model_testbed,
period, **options)``.  A user's class is built as ``Class(model_testbed, period,
**options)`` and must give an object of the protocol of
:mod:`bbw_mj.controllers.base` (a :class:`~bbw_mj.controllers.base.CompiledController`
subclass runs in the compiled loop, any other in the Python loop).  ``plant_options``
gives the options a controller needs for a plant it is known to run on (e.g. the
feedback-linearizing controller's compensation of a valve with spool dynamics),
``case_options`` those for a feel and a scenario (the state-feedback design's
operating points).  The built-in controller modules are imported on first use.

A spec that cannot be resolved raises :class:`ControllerSpecError` (a
:class:`~bbw_mj.errors.ParameterError`): one line naming the spec, the reason and
what is expected.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from bbw_mj.errors import ParameterError


def _no_options(plant) -> dict:
    return {}


@dataclass(frozen=True)
class ControllerEntry:
    """One controller of the registry."""

    name: str
    summary: str                                #: one line, for help texts
    build: Callable                             #: (model_testbed, period_s, **options) -> controller
    feedback: bool                              #: closes the loop (selectable for run/sweep/compare)
    plant_options: Callable[[object], dict] = _no_options   #: plant testbed -> default options
    #: () -> the dataclass of its options (None: free options, e.g. open-loop)
    config_class: Callable[[], type | None] = lambda: None
    #: (feel profile, scenario) -> default options for the case (e.g. tuning points)
    case_options: Callable[[object, object], dict] = lambda feel, scenario: {}
    #: options it takes besides its configuration's fields (e.g. ``gains``)
    extra_options: tuple[str, ...] = ()
    #: where it comes from: "built-in", "registered", "file", "module" or "plugin"
    source: str = "built-in"
    #: what it was resolved from and by (logged with a run; empty for a built-in):
    #: spec, target (module:attribute), file and sha256 (a file spec), entry_point and
    #: distribution (a plug-in)
    identity: dict = field(default_factory=dict, compare=False)

    @property
    def builtin(self) -> bool:
        return self.source == "built-in"


def _fl_config():
    from bbw_mj.controllers.feedback_linearization import FeedbackLinearizationConfig
    return FeedbackLinearizationConfig


def _afl_config():
    from bbw_mj.controllers.adaptive_feedback_linearization import AdaptiveFeedbackLinearizationConfig
    return AdaptiveFeedbackLinearizationConfig


def _pid_config():
    from bbw_mj.controllers.pid_tuning import PidConfig
    return PidConfig


def _state_feedback_config():
    from bbw_mj.controllers.state_feedback_tuning import StateFeedbackConfig
    return StateFeedbackConfig


def _feedback_linearization(model_testbed, period, **options):
    from bbw_mj.controllers.feedback_linearization import (FeedbackLinearizationConfig,
                                                    FeedbackLinearizingController)
    return FeedbackLinearizingController(model_testbed, period,
                                         FeedbackLinearizationConfig(**options))


def _adaptive_feedback_linearization(model_testbed, period, **options):
    from bbw_mj.controllers.adaptive_feedback_linearization import (
        AdaptiveFeedbackLinearizationConfig, AdaptiveFeedbackLinearizingController)
    return AdaptiveFeedbackLinearizingController(
        model_testbed, period, AdaptiveFeedbackLinearizationConfig(**options))


def _adaptive_feedback_linearization_plant_options(plant) -> dict:
    """Feedback linearization's lag compensation, and the spool for the flow-gain
    estimate's opening (the opening lags the command); none for the ideal valve."""
    return {**_feedback_linearization_plant_options(plant),
            **_state_feedback_plant_options(plant)}


def _feedback_linearization_plant_options(plant) -> dict:
    from bbw_mj.controllers.feedback_linearization import valve_compensation_options
    return valve_compensation_options(plant.valve)


def _state_feedback_plant_options(plant) -> dict:
    """The plant valve's spool, which the design includes and the law predicts
    (as feedback linearization gets its lag); no options for the ideal valve."""
    if not plant.valve.spool_dynamics:
        return {}
    return {"valve_spool_hz": plant.valve.spool_frequency,
            "valve_spool_damping": plant.valve.spool_damping}


def _state_feedback_case_options(feel, scenario) -> dict:
    """Margins kept at 5 points of the feel's apply threshold, rest to the scenario's
    peak pad force (docs/baseline.md)."""
    from bbw_mj.controllers.pid_tuning import apply_points
    return {"tuning_points": apply_points(feel, scenario.peak_force(), 5)}


def _pid(model_testbed, period, **options):
    from bbw_mj.controllers.pid import PidController
    from bbw_mj.controllers.pid_tuning import PidConfig
    gains = options.pop("gains", None)
    return PidController(model_testbed, period, PidConfig(**options), gains=gains)


def _state_feedback(model_testbed, period, **options):
    from bbw_mj.controllers.state_feedback import StateFeedbackController
    from bbw_mj.controllers.state_feedback_tuning import StateFeedbackConfig
    gains = options.pop("gains", None)
    return StateFeedbackController(model_testbed, period, StateFeedbackConfig(**options),
                                   gains=gains)


def _open_loop(model_testbed, period, **options):
    from bbw_mj.controllers.open_loop import OpenLoopValve
    return OpenLoopValve(period, **options)


#: The controller of every command and of RunSpec when none is named.
DEFAULT_CONTROLLER = "adaptive-feedback-linearization"

REGISTRY: dict[str, ControllerEntry] = {e.name: e for e in (
    ControllerEntry("adaptive-feedback-linearization",
                    "feedback linearization with an online valve flow-gain estimate and "
                    "margin poles (default)",
                    _adaptive_feedback_linearization, True,
                    _adaptive_feedback_linearization_plant_options, _afl_config),
    ControllerEntry("feedback-linearization",
                    "feedback linearization with pole placement, eqs. (8)-(18)",
                    _feedback_linearization, True, _feedback_linearization_plant_options,
                    _fl_config),
    ControllerEntry("pid", "PI(D) on the piston position with velocity feed-forward (baseline)",
                    _pid, True, config_class=_pid_config, extra_options=("gains",)),
    ControllerEntry("state-feedback", "linear state feedback on position, velocity and load "
                    "pressure, pole placement (baseline with the pressure sensors)",
                    _state_feedback, True, _state_feedback_plant_options,
                    _state_feedback_config, _state_feedback_case_options,
                    extra_options=("gains",)),
    ControllerEntry("open-loop", "plays a valve-command program (options: program=)",
                    _open_loop, False),
)}


#: The built-in names (:func:`make_controller` always accepts them).
CONTROLLERS = tuple(REGISTRY)
#: The built-in closed-loop controllers.
FEEDBACK_CONTROLLERS = tuple(name for name, e in REGISTRY.items() if e.feedback)
_BUILTINS = dict(REGISTRY)

#: The entry-point group of installed controller plug-ins: ``NAME = "pkg.module:Class"``.
ENTRY_POINT_GROUP = "bbw_mj.controllers"

#: What a controller spec may be (the "expected" part of an error).
SPEC_FORMS = ("a built-in name (" + ", ".join(CONTROLLERS) + "), a registered or installed "
              "plug-in name, path/to/file.py:Class or pkg.module:Class")
#: How a user's class or factory is called.
CONSTRUCTOR = ("Class(model_testbed, period, **options) giving a controller "
               "(bbw_mj.controllers.base)")

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_DOTTED = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
_PROTOCOL = ("name", "period", "model", "config", "reset", "update")


class ControllerSpecError(ParameterError):
    """A controller spec that does not resolve to a controller: names the spec, the
    reason and what is expected."""

    def __init__(self, spec, reason: str, expected: str = SPEC_FORMS, file=None):
        super().__init__("controller", spec, expected, reason, file)


# -- user classes ---------------------------------------------------------------------
class _UserBuild:
    """``build`` of a user's class or factory: its arguments checked against its
    signature, its result against the controller protocol."""

    def __init__(self, factory, spec: str):
        self.factory, self.spec = factory, spec
        self.label = getattr(factory, "__qualname__", repr(factory))

    def __call__(self, model_testbed, period, **options):
        try:
            signature = inspect.signature(self.factory)
        except (TypeError, ValueError):
            signature = None
        if signature is not None:
            try:
                signature.bind(model_testbed, period, **options)
            except TypeError as err:
                given = "".join(f", {k}=…" for k in options)
                raise ControllerSpecError(
                    self.spec, f"{self.label}(model_testbed, period{given}) does not fit "
                    f"{self.label}{signature}: {err}", CONSTRUCTOR) from None
        controller = self.factory(model_testbed, period, **options)
        missing = [a for a in _PROTOCOL if not hasattr(controller, a)]
        if missing:
            raise ControllerSpecError(
                self.spec, f"{self.label}(…) gave a {type(controller).__name__} without "
                + ", ".join(missing), "an object of the controller protocol "
                "(bbw_mj.controllers.base.Controller: name, period, model, config, reset, update)")
        return controller


def _summary(obj) -> str:
    text = getattr(obj, "summary", None)
    if isinstance(text, str):
        return text
    doc = inspect.getdoc(obj) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def _hook(obj, name: str, default):
    fn = getattr(obj, name, None)
    return fn if callable(fn) else default


def entry_for(obj, name: str, *, source: str = "registered", identity: dict | None = None,
              spec: str | None = None, **fields) -> ControllerEntry:
    """The registry entry of a user's class or factory ``obj`` (or a
    :class:`ControllerEntry`, renamed).  A class must have ``reset`` and ``update``;
    its optional attributes ``summary`` (else its docstring's first line), ``feedback``
    (default True), ``plant_options(plant)``, ``case_options(feel, scenario)`` and
    ``config_class`` fill the entry, and ``fields`` override them."""
    spec = spec or name
    identity = dict(identity or {})
    if isinstance(obj, ControllerEntry):
        import dataclasses
        return dataclasses.replace(obj, name=name, source=source, identity=identity, **fields)
    if not callable(obj):
        raise ControllerSpecError(spec, f"{obj!r} is not a class or a function", CONSTRUCTOR)
    if inspect.isclass(obj):
        missing = [m for m in ("reset", "update") if not callable(getattr(obj, m, None))]
        if missing:
            raise ControllerSpecError(
                spec, f"class {obj.__qualname__} is not a controller (no "
                + " or ".join(missing) + ")", "a class of the controller protocol "
                "(bbw_mj.controllers.base: Controller, or a CompiledController subclass)")
    config = getattr(obj, "config_class", None)
    values = dict(summary=_summary(obj), build=_UserBuild(obj, spec),
                  feedback=bool(getattr(obj, "feedback", True)),
                  plant_options=_hook(obj, "plant_options", _no_options),
                  case_options=_hook(obj, "case_options", lambda feel, scenario: {}),
                  config_class=(lambda: config) if inspect.isclass(config) else (lambda: None))
    values.update({k: v for k, v in fields.items() if v is not None})
    return ControllerEntry(name=name, source=source, identity=identity, **values)


def register_controller(name=None, factory=None, *, summary: str | None = None,
                        feedback: bool | None = None, plant_options=None, case_options=None,
                        replace: bool = False):
    """Add a controller to the registry under ``name``; returns ``factory``.

    ``factory``: a class (or function) called as ``factory(model_testbed, period,
    **options)`` that gives an object of the controller protocol; or a
    :class:`ControllerEntry`.  As a class decorator: ``@register_controller("my-pd")``,
    or ``@register_controller`` (the class's ``name`` attribute).  A name already
    registered (a built-in too) is refused unless ``replace``; a name holds no ``:``,
    ``/`` or spaces (those are file and module specs).
    """
    if factory is None and name is not None and not isinstance(name, str):
        name, factory = None, name                          # @register_controller
    if factory is None:
        def decorate(obj):
            register_controller(name, obj, summary=summary, feedback=feedback,
                                plant_options=plant_options, case_options=case_options,
                                replace=replace)
            return obj
        return decorate
    if name is None:
        name = (factory.name if isinstance(factory, ControllerEntry)
                else getattr(factory, "name", None))
    if not isinstance(name, str) or not _NAME.match(name):
        raise ControllerSpecError(name, "not a controller name", "letters, digits and . _ + - "
                                  "(no ':', '/' or spaces: those are file and module specs)")
    if name in REGISTRY and not replace:
        old = REGISTRY[name]
        raise ControllerSpecError(name, f"already registered ({old.source}"
                                  + (f": {old.identity['target']}" if old.identity.get("target")
                                     else "") + ")", "a new name, or replace=True")
    target = f"{getattr(factory, '__module__', '?')}:{getattr(factory, '__qualname__', '?')}"
    REGISTRY[name] = entry_for(factory, name, source="registered",
                               identity={"spec": name, "target": target}, summary=summary,
                               feedback=feedback, plant_options=plant_options,
                               case_options=case_options)
    return factory


def unregister_controller(name: str) -> None:
    """Remove a registered controller (a replaced built-in gets its own entry back)."""
    if name in _BUILTINS:
        REGISTRY[name] = _BUILTINS[name]
    elif REGISTRY.pop(name, None) is None:
        raise ControllerSpecError(name, "not registered", "a name given to register_controller")


# -- specs: files, modules, plug-ins --------------------------------------------------
_RESOLVED: dict[tuple, ControllerEntry] = {}
_PLUGINS: dict | None = None


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def is_file_spec(spec: str) -> bool:
    """Whether ``spec`` names a file (``path/to/file.py:Class``): a path ending in .py,
    holding a folder separator, or naming a file that exists."""
    path = spec.rpartition(":")[0]
    return path.endswith(".py") or "/" in path or "\\" in path or Path(path).is_file()


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _attribute(module, attr: str, spec: str, where: str):
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            found = sorted(k for k, v in vars(module).items()
                           if inspect.isclass(v) and callable(getattr(v, "update", None))
                           and callable(getattr(v, "reset", None))
                           and getattr(v, "__module__", None) == module.__name__)
            raise ControllerSpecError(
                spec, f"{where} has no '{attr}'"
                + (f" (its controller classes: {', '.join(found)})" if found else ""),
                f"{spec.rpartition(':')[0]}:NAME of a class or factory defined there")
        obj = getattr(obj, part)
    return obj


def _from_file(spec: str) -> ControllerEntry:
    raw, _, attr = spec.rpartition(":")
    expected = "path/to/file.py:Class, an existing Python file and a class defined in it"
    if not _DOTTED.match(attr):
        raise ControllerSpecError(spec, f"'{attr}' is not a class name", expected)
    path = Path(raw).expanduser()
    path = (path if path.is_absolute() else Path.cwd() / path).resolve()
    if not path.is_file():
        raise ControllerSpecError(spec, f"no file {path}" if not path.exists()
                                  else f"{path} is not a file", expected)
    if path.suffix != ".py":
        raise ControllerSpecError(spec, f"{path} is not a Python file (.py)", expected)
    sha = file_sha256(path)
    key = ("file", str(path), attr, sha)
    if key in _RESOLVED:
        return _RESOLVED[key]
    stem = re.sub(r"\W", "_", path.stem)
    modname = f"_bbw_mj_controller_{stem}_{hashlib.sha256(str(path).encode()).hexdigest()[:12]}"
    module = sys.modules.get(modname)
    if module is None or getattr(module, "_bbw_mj_sha256", None) != sha:
        import importlib.util
        loader_spec = importlib.util.spec_from_file_location(modname, path)
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[modname] = module    # numba finds a cached law's module by this name
        try:
            loader_spec.loader.exec_module(module)
        except Exception as err:   # noqa: BLE001 - one line naming the file
            del sys.modules[modname]
            raise ControllerSpecError(spec, f"importing {path} failed: {_first_line(err)}",
                                      "a Python file that imports cleanly") from None
        module._bbw_mj_sha256 = sha
    obj = _attribute(module, attr, spec, str(path))
    entry = entry_for(obj, spec, source="file", spec=spec, identity={
        "spec": spec, "canonical": f"{path}:{attr}", "target": f"{path}:{attr}",
        "file": str(path), "sha256": sha})
    _RESOLVED[key] = entry
    return entry


def _from_module(spec: str) -> ControllerEntry:
    modname, _, attr = spec.rpartition(":")
    expected = "pkg.module:Class of an importable module (installed or on PYTHONPATH)"
    if not _DOTTED.match(modname) or not _DOTTED.match(attr):
        raise ControllerSpecError(spec, "not a module:attribute spec", expected)
    key = ("module", spec)
    if key in _RESOLVED:
        return _RESOLVED[key]
    try:
        module = importlib.import_module(modname)
    except Exception as err:   # noqa: BLE001 - one line naming the module
        raise ControllerSpecError(spec, f"importing module {modname} failed: "
                                  f"{_first_line(err)}", expected) from None
    obj = _attribute(module, attr, spec, f"module {modname}")
    file = getattr(module, "__file__", None)
    identity = {"spec": spec, "target": spec}
    if file:
        identity.update(file=str(Path(file).resolve()), sha256=file_sha256(file))
    entry = entry_for(obj, spec, source="module", spec=spec, identity=identity)
    _RESOLVED[key] = entry
    return entry


def plugin_entry_points() -> dict:
    """The installed plug-ins: name → the entry points of :data:`ENTRY_POINT_GROUP` of
    that name (read once per process; nothing is imported)."""
    global _PLUGINS
    if _PLUGINS is None:
        from importlib.metadata import entry_points
        found: dict = {}
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            found.setdefault(ep.name, []).append(ep)
        _PLUGINS = found
    return _PLUGINS


def _distribution(ep) -> str:
    dist = getattr(ep, "dist", None)
    return f"{dist.name} {dist.version}" if dist is not None else "an unknown distribution"


def _from_plugin(spec: str) -> ControllerEntry | None:
    eps = plugin_entry_points().get(spec)
    if not eps:
        return None
    if len(eps) > 1:
        raise ControllerSpecError(spec, "two installed plug-ins have this name: " + "; ".join(
            f"{ep.value} of {_distribution(ep)}" for ep in eps),
            f"one entry point of that name in the group {ENTRY_POINT_GROUP}")
    ep = eps[0]
    key = ("plugin", spec, ep.value)
    if key in _RESOLVED:
        return _RESOLVED[key]
    where = f"plug-in '{spec}' (entry point {spec} = {ep.value} of {_distribution(ep)})"
    try:
        obj = ep.load()
    except Exception as err:   # noqa: BLE001 - one line naming the plug-in
        raise ControllerSpecError(spec, f"{where} failed to load: {_first_line(err)}",
                                  f"an entry point of {ENTRY_POINT_GROUP} that imports "
                                  "cleanly") from None
    try:
        entry = entry_for(obj, spec, source="plugin", spec=spec, identity={
            "spec": spec, "target": ep.value, "entry_point": f"{ENTRY_POINT_GROUP}:{spec}",
            "distribution": _distribution(ep)})
    except ControllerSpecError as err:
        raise ControllerSpecError(spec, f"{where}: {err.reason}", err.allowed) from None
    _RESOLVED[key] = entry
    return entry


def check_spec_form(spec) -> str:
    """``spec`` when it has the form of a controller spec (a name, ``PATH:Class`` or
    ``module:Class``; nothing is resolved or imported), else :class:`ControllerSpecError`."""
    if isinstance(spec, str) and _NAME.match(spec):
        return spec
    if isinstance(spec, str) and ":" in spec:
        where, _, attr = spec.rpartition(":")
        if where and _DOTTED.match(attr) and (is_file_spec(spec) or _DOTTED.match(where)):
            return spec
    raise ControllerSpecError(spec, "not a controller spec")


def controller_entry(spec: str) -> ControllerEntry:
    """The registry entry of a controller spec (:data:`SPEC_FORMS`): a registered name
    (built-ins first), a file or module spec, else an installed plug-in's name; any
    other raises :class:`ControllerSpecError`."""
    if not isinstance(spec, str) or not spec.strip():
        raise ControllerSpecError(spec, "not a controller spec")
    entry = REGISTRY.get(spec)
    if entry is not None:
        return entry
    if ":" in spec:
        return _from_file(spec) if is_file_spec(spec) else _from_module(spec)
    entry = _from_plugin(spec)
    if entry is None:
        known = [*REGISTRY, *(n for n in plugin_entry_points() if n not in REGISTRY)]
        raise ControllerSpecError(spec, "unknown controller", "one of " + ", ".join(known)
                                  + ", or path/to/file.py:Class or pkg.module:Class")
    return entry


def closed_loop_entry(spec: str) -> ControllerEntry:
    """:func:`controller_entry` of a controller that closes the loop (``run``,
    ``compare``, sweeps); an open-loop one raises :class:`ControllerSpecError`."""
    entry = controller_entry(spec)
    if not entry.feedback:
        raise ControllerSpecError(spec, "not a closed-loop controller (feedback = False)",
                                  "a closed-loop controller: "
                                  + ", ".join(FEEDBACK_CONTROLLERS) + " or a user's")
    return entry


def check_options(spec: str, options: dict, where: str = "--controller-option") -> dict:
    """``options`` of controller ``spec`` checked where its entry knows them: a
    configuration dataclass's fields by name, type and range, as a parameter file's
    (returned as that dataclass holds them, e.g. arrays as tuples); a user's class's
    keywords at build, against its constructor (returned as given)."""
    entry = controller_entry(spec)
    config_class = entry.config_class()
    if config_class is None or not options:
        return dict(options)
    from bbw_mj.params.toml import from_toml_table
    extra = {k: options[k] for k in entry.extra_options if k in options}
    rest = {k: v for k, v in options.items() if k not in extra}
    config = from_toml_table(config_class, _tomlable(rest), prefix=where)
    return {**{k: getattr(config, k) for k in rest}, **extra}


def _tomlable(value):
    from bbw_mj.params.toml import tomlable
    return tomlable(value)


def available_controllers() -> list[tuple[str, str, str]]:
    """(name, source, summary) of every registered controller and installed plug-in; a
    plug-in that does not load has its one-line error as its summary."""
    rows = [(e.name, e.source, e.summary) for e in REGISTRY.values()]
    for name, eps in plugin_entry_points().items():
        if name in REGISTRY:
            rows.append((name, "plugin", f"not used: the {REGISTRY[name].source} controller of "
                         f"that name comes first ({eps[0].value} of {_distribution(eps[0])})"))
            continue
        try:
            e = _from_plugin(name)
            rows.append((name, "plugin", e.summary))
        except ControllerSpecError as err:
            rows.append((name, "plugin", f"error: {err.reason}"))
    return rows


def make_controller(name: str, model_testbed, period: float, **options):
    """A controller by spec ``name`` (:data:`SPEC_FORMS`) for control period ``period``
    (s) and its own testbed model.

    Options: 'adaptive-feedback-linearization' → fields of
    AdaptiveFeedbackLinearizationConfig; 'feedback-linearization' → fields of
    FeedbackLinearizationConfig;
    'pid' → fields of PidConfig, or ``gains=PidGains(...)``; 'state-feedback' →
    fields of StateFeedbackConfig, or ``gains=StateFeedbackGains(...)``; 'open-loop' →
    ``program=`` (its model_testbed is ignored: it holds no model); a user's class →
    the keywords of its constructor.
    """
    return controller_entry(name).build(model_testbed, period, **options)
