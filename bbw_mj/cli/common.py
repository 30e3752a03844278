"""Arguments, output rows and checks shared by the command families of ``bbw-mj``."""

from __future__ import annotations

import argparse
import math
import sys

from bbw_mj.errors import ParameterError


def add_testbed_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--testbed", default="reference", metavar="NAME_OR_FILE",
                   help="built-in testbed name (models/testbeds/NAME.toml) or a TOML file "
                        "(default: %(default)s)")


#: --controller's help: what a controller spec may be.
CONTROLLER_HELP = ("a built-in ({builtins}), an installed plug-in's name, FILE.py:CLASS or "
                   "MODULE:CLASS (docs/control.md, \"Your own controller in every command\")")


def add_controller_args(p: argparse.ArgumentParser, several: bool = False) -> None:
    """--controller (a controller spec: bbw_mj.controllers.registry), --controller-option
    and --setting (the presets); ``several``: --controller may be repeated."""
    from bbw_mj.params.presets import SETTINGS
    from bbw_mj.controllers.registry import DEFAULT_CONTROLLER, FEEDBACK_CONTROLLERS
    builtins = ", ".join(FEEDBACK_CONTROLLERS)
    option_help = ("an option of the controller (a field of its configuration, or a keyword "
                   "of a user's class); VALUE is read as a TOML value (1e-3, true, [1, 2], "
                   "\"text\"), else as text; repeat for several")
    if several:
        p.set_defaults(controller_items=())
        p.add_argument("--controller", action=_InOrder, dest="controller_items",
                       metavar="SPEC", help=CONTROLLER_HELP.format(builtins=builtins)
                       + f"; repeat to compare controllers (default: {DEFAULT_CONTROLLER})")
        p.add_argument("--controller-option", action=_InOrder, dest="controller_items",
                       metavar="KEY=VALUE", help=option_help + "; each applies to the "
                       "--controller before it (before any: to the first)")
    else:
        p.add_argument("--controller", default=DEFAULT_CONTROLLER, metavar="SPEC",
                       help=CONTROLLER_HELP.format(builtins=builtins)
                            + " (default: %(default)s)")
        p.add_argument("--controller-option", action="append", default=[], metavar="KEY=VALUE",
                       help=option_help)
    p.add_argument("--setting", choices=SETTINGS, default="ideal",
                   help="realistic: 12-bit potentiometer, 0.1 %% FS pressure noise, 150 Hz "
                        "spool, ±10 %% model error (docs/control.md)")


def print_rows(rows) -> None:
    """Print (name, value, unit) rows as an aligned table."""
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        print(f"  {name:<{width}}  {value} {unit}".rstrip())


def control_period(rate_hz: float) -> float:
    """The control period, s, of ``--control-rate`` (10 Hz … 1 MHz)."""
    if not (math.isfinite(rate_hz) and 10.0 <= rate_hz <= 1e6):
        raise ParameterError("--control-rate", rate_hz, "10 <= rate <= 1e6 Hz")
    return 1.0 / rate_hz


def show_progress(args) -> bool:
    """A progress bar only on an interactive terminal and without --quiet."""
    return sys.stderr.isatty() and not args.quiet


def add_out_args(p: argparse.ArgumentParser, default: str | None, help: str) -> None:
    """--out DIR and --overwrite (bbw_mj.runs.outdir: a folder holding another output is
    refused unless --overwrite, which removes that output's files first)."""
    p.add_argument("--out", default=default, metavar="DIR", help=help)
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier output in --out (only the files bbw-mj wrote "
                        "there are removed)")


def announce_compile(command: str, controller: str) -> None:
    """One line on stderr before a command's first compiled run of ``controller`` (a
    controller spec) when its sample loop is not in the on-disk cache yet (the first run
    after an install or an upgrade), so that the wait is explained.  A user's controller
    is named by its class's ``name`` (what the loop marks); one that is no
    :class:`~bbw_mj.controllers.base.CompiledController` runs in the Python loop: no line."""
    from bbw_mj.jit import cache_dir, is_compiled
    from bbw_mj.controllers.registry import controller_entry
    entry = controller_entry(controller)
    if not entry.builtin:
        from bbw_mj.controllers.base import CompiledController
        factory = getattr(entry.build, "factory", None)
        if not (isinstance(factory, type) and issubclass(factory, CompiledController)):
            return
        controller = factory.name
    if is_compiled(controller):
        return
    where = cache_dir()
    place = (f"cached in {where}" if where is not None else
             "no cache folder can be written, so every process compiles again; set NUMBA_CACHE_DIR")
    print(f"bbw-mj {command}: compiling the sample loop once (about 20 s on 2 cores; {place})",
          file=sys.stderr, flush=True)


class _InOrder(argparse.Action):
    """--controller and --controller-option of a command that takes several controllers:
    (flag, value) in the order given."""

    def __call__(self, parser, namespace, values, option_string=None):
        items = list(getattr(namespace, self.dest, None) or ())   # never the default's list
        setattr(namespace, self.dest, [*items, (option_string, values)])


def controllers_and_options(args) -> tuple[list[str], list[dict]]:
    """The specs of repeated --controller flags (default: the default controller) and the
    options of each: the --controller-option flags after it (those before the first
    --controller belong to the first)."""
    from bbw_mj.controllers.registry import DEFAULT_CONTROLLER
    specs: list[str] = []
    items: list[list[str]] = []
    first: list[str] = []
    for flag, value in args.controller_items:
        if flag == "--controller":
            specs.append(value)
            items.append([])
        else:
            (items[-1] if items else first).append(value)
    if not specs:
        specs, items = [DEFAULT_CONTROLLER], [[]]
    items[0] = first + items[0]
    return specs, [controller_options(i) for i in items]


def controller_options(items) -> dict:
    """--controller-option KEY=VALUE items as a dict; VALUE as a TOML value, else text."""
    import tomllib
    out = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ParameterError("--controller-option", item, "KEY=VALUE, KEY a Python name")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[key] = value
    return out
