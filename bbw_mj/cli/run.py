"""``bbw-mj run``: one scenario on one testbed; an MCAP log, ``summary.json`` and plots."""

from __future__ import annotations

import sys

from bbw_mj.cli.common import (
    add_controller_args,
    add_out_args,
    add_testbed_arg,
    announce_compile,
    control_period,
    controller_options,
    print_rows,
    show_progress,
)
from bbw_mj.logs.scene3d import DEFAULT_RATE
from bbw_mj.progress import ProgressBar


#: --out when none is given: replaced by each run (a named --out is never replaced silently).
DEFAULT_OUT = "runs/latest"
#: --live's address and port when --host / --port are not given (Foxglove's default port).
LIVE_HOST, LIVE_PORT = "127.0.0.1", 8765


def register(sub) -> None:
    p = sub.add_parser("run", help="run a scenario; write an MCAP log, summary.json and plots")
    add_testbed_arg(p)
    p.add_argument("--scenario", default="fast-apply", metavar="NAME_OR_FILE",
                   help="built-in (fast-apply, slow-apply, panic-stop, ramp, sine) or a "
                        ".csv force trace / .toml scenario (default: %(default)s)")
    p.add_argument("--feel", default="conventional", metavar="NAME_OR_FILE",
                   help="pedal-feel profile: built-in name or TOML file (default: %(default)s)")
    add_controller_args(p)
    add_out_args(p, None, f"output folder (default: {DEFAULT_OUT}, which each run without "
                          "--out replaces)")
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
    p.add_argument("--scene-rate", type=float, default=DEFAULT_RATE, metavar="HZ",
                   help="rate of the log's 3D channels for Foxglove (/tf, /scene/*), Hz of "
                        "simulated time; 0 = none (default: %(default)g)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar and no metrics table: only warnings, errors and what "
                        "--live / --realtime report")
    p.add_argument("--strict", action="store_true",
                   help="refuse (exit 2) a run whose physics step or control rate does not "
                        "resolve the testbed's hydraulic mode (docs/numerics.md)")
    p.add_argument("--live", action="store_true",
                   help="serve the run to Foxglove over its WebSocket protocol as it is "
                        "logged: the log's channels, schemas and messages (docs/live.md)")
    p.add_argument("--host", default=None, metavar="ADDR",
                   help=f"--live: address to bind (default: {LIVE_HOST}, this machine only)")
    p.add_argument("--port", type=int, default=None, metavar="N",
                   help=f"--live: TCP port, 0: the OS picks one (default: {LIVE_PORT})")
    p.add_argument("--realtime", action="store_true",
                   help="pace simulated time to the wall clock (chunks of 500 samples: 0.05 s at "
                        "10 kHz); prints "
                        "the pacing jitter")
    p.set_defaults(func=cmd_run)



class LoopProgress:
    """A loop sink that shows simulated seconds on a :class:`~bbw_mj.progress.ProgressBar`."""

    def __init__(self):
        self.bar = None

    def start(self, info):
        self.period = info["control_period"]
        self.every = max(1, int(round(0.01 / self.period)))
        self.bar = ProgressBar(round(info["duration"], 6), unit="sim-s", desc="simulating",
                               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s "
                                          "[{elapsed}<{remaining}]")

    def sample(self, index, values, terms):
        if index % self.every == 0 and index:
            self.bar.advance(self.every * self.period)

    def finish(self, status, message=""):
        if self.bar is not None:
            self.bar.close()


def _spec_from_args(args):
    import dataclasses

    from bbw_mj.feel.profile import check_travel, load_feel_profile
    from bbw_mj.params.scenarios import load_scenario
    from bbw_mj.params.testbed import load_testbed, resolve_testbed_path
    from bbw_mj.runs.spec import RunSpec, spec_from_log

    if args.from_log:
        from bbw_mj.logs.mcap import read_log
        from bbw_mj.params.toml import parse_toml
        from bbw_mj.runs.provenance import version_mismatch
        from bbw_mj.runs.spec import controller_mismatch
        if args.controller_option:
            from bbw_mj.errors import ParameterError
            raise ParameterError("--controller-option", args.controller_option[0],
                                 "no options with --from (the log's are used)")
        log = read_log(args.from_log, stream=str(args.from_log).endswith(".partial"))
        where = f"{log.path}:params.toml"
        changed = controller_mismatch(parse_toml(log.attachment_text("params.toml"), where),
                                      str(args.from_log))
        if changed and changed.endswith("is missing"):
            from bbw_mj.errors import BbwError
            raise BbwError(f"{changed}: the run cannot be repeated (restore the file, or run "
                           "the controller as it is now with --controller)")
        spec = spec_from_log(log)
        for warning in (version_mismatch(log.metadata.get("run"), str(args.from_log)), changed):
            if warning:
                print(f"bbw-mj run: warning: {warning}", file=sys.stderr)
        if args.duration is not None:
            spec = dataclasses.replace(spec, duration=args.duration)
        return spec
    spool = ({"valve.spool_dynamics": True, "valve.spool_frequency": args.spool_hz}
             if args.spool_hz is not None else None)
    testbed, feel = load_testbed(args.testbed), load_feel_profile(args.feel)
    check_travel(feel, testbed, resolve_testbed_path(args.testbed))   # before any run
    spec = RunSpec.for_setting(
        testbed, feel, load_scenario(args.scenario),
        controller=args.controller, setting=args.setting, seed=args.seed, plant_changes=spool,
        plant_options=not args.no_valve_compensation,
        controller_options=controller_options(args.controller_option),
        control_period=control_period(args.control_rate), physics_step=args.physics_step,
        duration=args.duration)
    overrides = {k: v for k, v in (("pot_bits", args.pot_bits),
                                   ("pressure_noise", args.pressure_noise),
                                   ("force_noise", args.force_noise),
                                   ("delay_samples", args.delay)) if v is not None}
    if overrides:
        spec = dataclasses.replace(spec, sensors=dataclasses.replace(spec.sensors, **overrides))
    return spec


def cmd_run(args) -> int:
    """Exit code 0 ok, 2 diverged/error, 130/143/129 on SIGINT/SIGTERM/SIGHUP."""
    from bbw_mj.runs.outdir import preflight
    overwrite = args.overwrite or args.out is None
    # a busy or occupied --out fails before the slow imports and the spec
    folder = preflight(DEFAULT_OUT if args.out is None else args.out, "run", overwrite=overwrite)
    live = _start_live(args)            # a port in use fails here, the folder untouched
    from bbw_mj.runs.endings import exit_code, signal_of, signals_as_interrupts
    with signals_as_interrupts():
        try:
            return _cmd_run(args, folder, overwrite, live)
        except KeyboardInterrupt as err:
            import signal
            signum = signal_of(err)
            from bbw_mj.runs.outdir import read_summary
            recorded = (read_summary(folder)[0] or {}).get("status") == "interrupted"
            where = f"; {folder / 'summary.json'} records it" if recorded else ""
            print(f"bbw-mj run: interrupted by {signal.Signals(signum).name}{where}",
                  file=sys.stderr)
            return exit_code("interrupted", signum)
        finally:
            if live is not None:
                live.close()


def _start_live(args):
    """The --live server (None without --live), its address printed."""
    if not args.live:
        for flag, value in (("--host", args.host), ("--port", args.port)):
            if value is not None:
                from bbw_mj.errors import ParameterError
                raise ParameterError(flag, value, "only with --live")
        return None
    from bbw_mj.logs.live import LiveServer
    if args.host is not None and not args.host.strip():
        from bbw_mj.errors import ParameterError
        raise ParameterError("--host", args.host, "an address or host name (default "
                             f"{LIVE_HOST}; 0.0.0.0 for every interface)", "empty")
    live = LiveServer(LIVE_HOST if args.host is None else args.host,
                      LIVE_PORT if args.port is None else args.port)
    print(f"live: {live.url} (open it in Foxglove: Open connection → Foxglove WebSocket)",
          flush=True)
    return live


def _cmd_run(args, folder, overwrite, live=None) -> int:
    import json

    from bbw_mj.params.scenarios import BUILTIN
    from bbw_mj.runs.execute import execute
    from bbw_mj.runs.validity import check_run, refuse_untrusted
    spec = _spec_from_args(args)
    problems = check_run(spec, None if args.from_log or args.scenario in BUILTIN else args.scenario)
    if args.strict:
        refuse_untrusted(problems)
    for p in problems:
        print(f"bbw-mj run: warning: {p.message}; suggested: {p.suggestion}",
              file=sys.stderr)
    progress = LoopProgress() if show_progress(args) else None
    announce_compile("run", spec.controller)
    from bbw_mj.runs.live import Pacer
    pacer = Pacer() if args.realtime else None
    out = execute(spec, folder, progress=progress, plots=not args.no_plots,
                  argv=["bbw-mj", *args.argv], overwrite=overwrite, problems=problems,
                  live=live, pacer=pacer, scene_rate=args.scene_rate)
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
    if pacer is not None:
        rows.append(("realtime pacing", pacer.report(), ""))
    if not args.quiet:
        print_rows(rows)
    elif pacer is not None:              # asked for with --realtime
        print_rows(rows[-1:])
    for w in json.loads(out.summary.read_text())["warnings"][len(problems):]:
        print(f"bbw-mj run: warning: {w['message']}", file=sys.stderr)
    return 0


