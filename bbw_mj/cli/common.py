"""The ``bbw-mj`` command line: the only module that parses arguments, opens files or prints."""

from __future__ import annotations

import argparse


def _add_testbed_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--testbed", default="reference", metavar="NAME_OR_FILE",
                   help="built-in testbed name (models/testbeds/NAME.toml) or a TOML file "
                        "(default: %(default)s)")


def _print_rows(rows) -> None:
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        print(f"  {name:<{width}}  {value} {unit}".rstrip())


def _period(rate_hz: float) -> float:
    import math

    from bbw_mj.errors import ParameterError
    if not (math.isfinite(rate_hz) and 10.0 <= rate_hz <= 1e6):
        raise ParameterError("--control-rate", rate_hz, "10 <= rate <= 1e6 Hz")
    return 1.0 / rate_hz
