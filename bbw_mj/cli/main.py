"""The ``bbw-mj`` command line: the only module that parses arguments, opens files or prints."""

from __future__ import annotations

import argparse
import sys

from bbw_mj.cli.common import _add_testbed_arg
from bbw_mj.cli.run import cmd_export, cmd_inspect, cmd_plot, cmd_report, cmd_run
from bbw_mj.cli.testbed import cmd_model, cmd_summary
from bbw_mj.errors import BbwError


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

    p = sub.add_parser("run", help="run a scenario; write an MCAP log, summary.json and plots")
    _add_testbed_arg(p)
    p.add_argument("--scenario", default="fast-apply", metavar="NAME_OR_FILE",
                   help="built-in (fast-apply, slow-apply, panic-stop, ramp, sine) or a "
                        ".csv force trace / .toml scenario (default: %(default)s)")
    p.add_argument("--feel", default="conventional", metavar="NAME_OR_FILE",
                   help="pedal-feel profile: built-in name or TOML file (default: %(default)s)")
    p.add_argument("--controller", default="feedback-linearization",
                   choices=("feedback-linearization", "pid"), help="(default: %(default)s)")
    p.add_argument("--out", default="runs/latest", metavar="DIR", help="output folder")
    p.add_argument("--setting", choices=("ideal", "realistic"), default="ideal",
                   help="realistic: 12-bit potentiometer, 0.1 %% FS pressure noise, 150 Hz "
                        "spool, ±10 %% model error (docs/control.md)")
    p.add_argument("--control-rate", type=float, default=10000.0, metavar="HZ",
                   help="controller rate, Hz (default: %(default)g)")
    p.add_argument("--physics-step", type=float, default=None, metavar="S",
                   help="physics step, s (default: the model's, 1e-5)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated time, s (default: the scenario's)")
    p.add_argument("--seed", type=int, default=1, help="sensor-noise seed (default: %(default)s)")
    p.add_argument("--spool-hz", type=float, default=None, metavar="HZ",
                   help="add spool dynamics at this natural frequency to the plant")
    p.add_argument("--no-valve-compensation", action="store_true",
                   help="do not compensate a known valve lag in the controller")
    p.add_argument("--pot-bits", type=int, default=None, help="potentiometer resolution, bits")
    p.add_argument("--pressure-noise", type=float, default=None, metavar="FRACTION",
                   help="pressure-sensor noise, fraction of full scale")
    p.add_argument("--force-noise", type=float, default=None, metavar="N",
                   help="strain-gauge noise, N")
    p.add_argument("--delay", type=int, default=None, choices=(0, 1),
                   help="one-sample computation delay")
    p.add_argument("--from", dest="from_log", default=None, metavar="LOG",
                   help="rerun the case recorded in LOG (bit for bit)")
    p.add_argument("--no-plots", action="store_true", help="skip the review plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("inspect", help="print a log's channels, counts, time range, parameters")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--params", action="store_true", help="also print params.toml")
    p.add_argument("--stream", action="store_true", help="read a truncated (killed) log")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("export", help="write a log as one CSV at the control rate (SI units)")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--csv", required=True, metavar="FILE")
    p.add_argument("--stream", action="store_true", help="read a truncated (killed) log")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("plot", help="regenerate the review plots from a log alone")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--out", default=None, metavar="DIR", help="default: the log's folder")
    p.add_argument("--stream", action="store_true", help="read a truncated (killed) log")
    p.set_defaults(func=cmd_plot)

    from bbw_mj.cli.geometry import register as register_geometry
    register_geometry(sub)

    p = sub.add_parser("report", help="write one self-contained HTML review report of a log")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--out", default=None, metavar="FILE.html", help="default: report.html beside the log")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except (BbwError, OSError) as err:
        print(f"bbw-mj {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bbw-mj {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
