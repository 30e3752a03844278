"""The ``bbw-mj`` command line: the only module that parses arguments, opens files or prints."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import BbwError


def _add_testbed_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--testbed", default="reference", metavar="NAME_OR_FILE",
                   help="built-in testbed name (models/testbeds/NAME.toml) or a TOML file "
                        "(default: %(default)s)")


def _print_rows(rows) -> None:
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        print(f"  {name:<{width}}  {value} {unit}".rstrip())


def cmd_summary(args) -> int:
    from .model import build_model
    from .params import load_testbed, resolve_testbed_path
    from .summary import testbed_summary

    testbed = load_testbed(args.testbed)
    model = build_model(testbed)
    print(f"testbed file: {resolve_testbed_path(args.testbed)}")
    _print_rows(testbed_summary(testbed, model))
    return 0


def cmd_model(args) -> int:
    from .model import model_xml
    from .params import load_testbed

    testbed = load_testbed(args.testbed)
    xml = model_xml(testbed, scene=not args.rig_only)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(xml)
    print(f"wrote {out} (open it with: python -m mujoco.viewer --mjcf={out})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bbw-mj",
        description="Brake-by-wire pedal simulator: pedal feel, hydraulic testbed, control.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("summary", help="build a testbed and print its key figures")
    _add_testbed_arg(p)
    p.set_defaults(func=cmd_summary)

    p = sub.add_parser("model", help="write the compiled MJCF of a testbed (for MuJoCo's viewer)")
    _add_testbed_arg(p)
    p.add_argument("--out", required=True, metavar="FILE.xml", help="MJCF file to write")
    p.add_argument("--rig-only", action="store_true",
                   help="the rig without the viewer scene (light, camera, skybox)")
    p.set_defaults(func=cmd_model)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except BbwError as err:
        print(f"bbw-mj {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bbw-mj {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
