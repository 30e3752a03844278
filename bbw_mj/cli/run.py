"""The ``bbw-mj`` command line: the only module that parses arguments, opens files or prints."""

from __future__ import annotations

import sys
from pathlib import Path

from bbw_mj.cli.common import _period, _print_rows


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
    from bbw_mj.feel.profile import load_feel_profile
    from bbw_mj.params import presets
    from bbw_mj.params.scenarios import load_scenario
    from bbw_mj.params.sensors import SensorConfig
    from bbw_mj.params.testbed import load_testbed
    from bbw_mj.runs.spec import RunSpec

    if args.from_log:
        import dataclasses

        from bbw_mj.runs.spec import spec_from_log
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


def cmd_run(args) -> int:
    from bbw_mj.runs.execute import execute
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
    from bbw_mj.logs.mcap import read_log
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

    from bbw_mj.logs.mcap import read_log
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

    from bbw_mj.feel.profile import feel_profile_from_toml_table
    from bbw_mj.logs.mcap import read_log
    from bbw_mj.plots.review import review_plots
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
    from bbw_mj.runs.report import write_report
    print(f"wrote {write_report(args.log, args.out)}")
    return 0
