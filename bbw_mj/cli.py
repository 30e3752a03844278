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


class ProgressBar:
    """A tqdm progress bar as a loop sink (simulated seconds)."""

    def __init__(self):
        self.bar = None

    def start(self, info):
        from tqdm import tqdm
        self.period = info["control_period"]
        self.every = max(1, int(round(0.01 / self.period)))
        self.bar = tqdm(total=round(info["duration"], 6), unit="sim-s", desc="simulating",
                        bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")

    def sample(self, index, values, terms):
        if index % self.every == 0 and index:
            self.bar.update(self.every * self.period)

    def finish(self, status, message=""):
        if self.bar is not None:
            self.bar.close()


def _spec_from_args(args):
    from . import presets
    from .feel_profile import load_feel_profile
    from .params import load_testbed
    from .run import RunSpec
    from .scenarios import load_scenario
    from .sensors import SensorConfig

    if args.from_log:
        import dataclasses
        from .run import spec_from_log
        spec = spec_from_log(args.from_log)
        changes = {}
        if args.duration is not None:
            changes["duration"] = args.duration
        return dataclasses.replace(spec, **changes) if changes else spec
    testbed = load_testbed(args.testbed)
    controller_model = testbed
    sensors = SensorConfig(seed=args.seed)
    config: dict = {}
    if args.setting == "realistic":
        st = presets.realistic(testbed, seed=args.seed)
        testbed, controller_model, sensors = st.plant, st.controller_model, st.sensors
    if args.spool_hz is not None:
        testbed = testbed.replace(**{"valve.spool_dynamics": True,
                                     "valve.spool_frequency": args.spool_hz})
    if args.controller == "feedback-linearization" and not args.no_valve_compensation:
        from controllers.feedback_linearization import valve_compensation_options
        config = valve_compensation_options(testbed.valve)
    overrides = {k: v for k, v in (("pot_bits", args.pot_bits),
                                   ("pressure_noise", args.pressure_noise),
                                   ("force_noise", args.force_noise),
                                   ("delay_samples", args.delay)) if v is not None}
    if overrides:
        import dataclasses
        sensors = dataclasses.replace(sensors, **overrides)
    return RunSpec(testbed=testbed, feel=load_feel_profile(args.feel),
                   scenario=load_scenario(args.scenario), controller=args.controller,
                   controller_config=config, controller_model=controller_model, sensors=sensors,
                   control_period=_period(args.control_rate), physics_step=args.physics_step,
                   duration=args.duration)


def _period(rate_hz: float) -> float:
    import math
    from .errors import ParameterError
    if not (math.isfinite(rate_hz) and 10.0 <= rate_hz <= 1e6):
        raise ParameterError("--control-rate", rate_hz, "10 <= rate <= 1e6 Hz")
    return 1.0 / rate_hz


def cmd_run(args) -> int:
    from .run import execute
    spec = _spec_from_args(args)
    progress = ProgressBar() if sys.stderr.isatty() and not args.quiet else None
    out = execute(spec, args.out, progress=progress, plots=not args.no_plots,
                  argv=["bbw-mj", *args.argv])
    m = out.metrics
    rows = [
        ("scenario / controller", f"{spec.scenario.name} / {spec.controller}", ""),
        ("peak piston tracking error", f"{m['peak_piston_error_m'] * 1e3:.4f}", "mm"),
        ("RMS piston tracking error", f"{m['rms_piston_error_m'] * 1e3:.4f}", "mm"),
        ("peak pad-travel error vs feel", f"{m['peak_travel_error_m'] * 1e3:.3f}", "mm"),
        ("feel force residual RMS / peak",
         f"{m['feel_force_residual_rms_N']:.2f} / {m['feel_force_residual_peak_N']:.2f}", "N"),
        ("peak |U| / time saturated", f"{m['peak_valve_command']:.3f} / "
                                      f"{m['saturation_time_s'] * 1e3:.1f} ms", ""),
        ("p1 range / p2 range", f"{m['p1_min_Pa'] / 1e5:.1f}–{m['p1_max_Pa'] / 1e5:.1f} / "
                                f"{m['p2_min_Pa'] / 1e5:.1f}–{m['p2_max_Pa'] / 1e5:.1f}", "bar"),
        ("cavitation steps / MuJoCo warnings",
         f"{int(m['cavitation_steps'])} / {int(m['mujoco_warnings'])}", ""),
        ("log", str(out.log), ""),
        ("summary", str(out.summary), ""),
    ] + [(f"plot: {k}", str(v), "") for k, v in out.plots.items()]
    _print_rows(rows)
    return 0


def cmd_inspect(args) -> int:
    from .mcap_log import read_log
    log = read_log(args.log, stream=args.stream)
    print(f"log: {log.path}  status: {log.status}")
    for group, fields in log.topics.items():      # /sample's groups, /controller
        t = fields["time"]
        print(f"  {group:<14} {len(t):>8} samples  t = {t[0]:.4f} … {t[-1]:.4f} s  "
              f"fields: {', '.join(k for k in fields if k != 'time')}")
    for name, md in log.metadata.items():
        print(f"  metadata {name}: " + ", ".join(f"{k}={v}" for k, v in md.items()))
    print("  attachments: " + ", ".join(f"{k} ({len(v)} B)" for k, v in log.attachments.items()))
    for e in log.events:
        if e["kind"] != "start":
            print(f"  event t={e['time']:.4f} s {e['kind']}: {e['message']}")
    if args.params:
        print(log.params_toml)
    summary = Path(args.log).with_name("summary.json")
    if summary.exists():
        import json
        m = json.loads(summary.read_text()).get("metrics", {})
        for k, v in m.items():
            print(f"  metric {k} = {v:.6g}")
    return 0


#: Columns of ``bbw-mj export --csv``: (column, channel, unit).
EXPORT_COLUMNS = (
    ("time", "time", "s"), ("pedal_force", "pad_force_measured", "N"),
    ("driver_force", "driver_force", "N"), ("pedal_angle", "pedal_angle", "rad"),
    ("pedal_travel", "pedal_travel", "m"), ("pedal_travel_ref", "travel_ref", "m"),
    ("piston_position", "piston_position", "m"), ("piston_position_ref", "piston_position_ref", "m"),
    ("piston_velocity", "piston_velocity", "m/s"), ("piston_velocity_ref", "piston_velocity_ref", "m/s"),
    ("tracking_error", "tracking_error", "m"), ("p1", "p1", "Pa"), ("p2", "p2", "Pa"),
    ("valve_command", "valve_command", "1"), ("valve_opening", "valve_opening", "1"),
)


def cmd_export(args) -> int:
    import numpy as np
    from .mcap_log import read_log
    ch = read_log(args.log, stream=args.stream).channels()
    out = Path(args.csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    cols = [ch[c] for _, c, _ in EXPORT_COLUMNS]
    with out.open("w") as fh:
        fh.write("# bbw-mj export of " + str(args.log) + "; units: "
                 + ", ".join(f"{n} [{u}]" for n, _, u in EXPORT_COLUMNS) + "\n")
        fh.write(",".join(n for n, _, _ in EXPORT_COLUMNS) + "\n")
        np.savetxt(fh, np.column_stack(cols), delimiter=",", fmt="%.17g")
    print(f"wrote {out} ({len(cols[0])} rows)")
    return 0


def cmd_plot(args) -> int:
    import tomllib
    from .feel_profile import feel_profile_from_toml_table
    from .mcap_log import read_log
    from .plots import review_plots
    log = read_log(args.log, stream=args.stream)
    params = tomllib.loads(log.params_toml)
    profile = feel_profile_from_toml_table(params["feel"])
    out = Path(args.out) if args.out else Path(args.log).parent
    written = review_plots(log.channels(), profile, out,
                           title=f"{params['run']['controller']}")
    for k, v in written.items():
        print(f"  {k}: {v}")
    return 0


def cmd_report(args) -> int:
    from .report import write_report
    print(f"wrote {write_report(args.log, args.out)}")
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

    from .cli_geometry import register as register_geometry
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
