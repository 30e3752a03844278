"""``bbw-mj summary``, ``bbw-mj model`` and ``bbw-mj warmup``: a testbed's key figures, its
compiled MJCF, and the sample loops compiled ahead of the first run."""

from __future__ import annotations

from pathlib import Path

from bbw_mj.cli.common import add_testbed_arg, print_rows


def register(sub) -> None:
    p = sub.add_parser("summary", help="build a testbed and print its key figures")
    add_testbed_arg(p)
    p.set_defaults(func=cmd_summary)

    p = sub.add_parser("model", help="write the compiled MJCF of a testbed (for MuJoCo's viewer)")
    add_testbed_arg(p)
    p.add_argument("--out", required=True, metavar="FILE.xml", help="MJCF file to write")
    p.add_argument("--rig-only", action="store_true",
                   help="the rig without the viewer scene (light, camera, skybox)")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser("controllers", help="list the controllers: built-ins, registered, "
                                           "installed plug-ins")
    p.set_defaults(func=cmd_controllers)
    p = sub.add_parser("warmup", help="compile the sample loops into the on-disk cache once "
                                      "(for images and CI; the first run does it otherwise)")
    p.set_defaults(func=cmd_warmup)



def cmd_summary(args) -> int:
    from bbw_mj.params.testbed import load_testbed, resolve_testbed_path
    from bbw_mj.rig.spec import build_model
    from bbw_mj.rig.summary import testbed_summary

    testbed = load_testbed(args.testbed)
    model = build_model(testbed)
    print(f"testbed file: {resolve_testbed_path(args.testbed)}")
    print_rows(testbed_summary(testbed, model))
    return 0


def cmd_model(args) -> int:
    from bbw_mj.params.testbed import load_testbed
    from bbw_mj.rig.spec import model_xml

    testbed = load_testbed(args.testbed)
    xml = model_xml(testbed, scene=not args.rig_only)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(xml)
    print(f"wrote {out} (open it with: python -m mujoco.viewer --mjcf={out})")
    return 0


def cmd_warmup(args) -> int:
    import sys

    from bbw_mj.jit import cache_dir, is_compiled
    from bbw_mj.runs.warmup import warm_up
    where = cache_dir()
    if where is None:
        print("bbw-mj warmup: warning: no cache folder can be written (the package's, "
              "NUMBA_CACHE_DIR, ~/.cache/numba): every process compiles again",
              file=sys.stderr)
    from bbw_mj.controllers.registry import FEEDBACK_CONTROLLERS
    done = all(is_compiled(name) for name in (*FEEDBACK_CONTROLLERS, "open-loop"))
    state = "loading from" if done else "compiling into"
    print(f"{state} {where}", flush=True)
    warm_up(lambda what, s: print(f"  {what:<46} {s:6.1f} s", flush=True))
    return 0


def cmd_controllers(args) -> int:
    """One line per controller (name, where it comes from, summary); a plug-in that does
    not load is listed with its error, and the command still succeeds."""
    from bbw_mj.controllers.registry import ENTRY_POINT_GROUP, available_controllers
    rows = available_controllers()
    width = max(len(r[0]) for r in rows)
    for name, source, summary in rows:
        print(f"  {name:<{width}}  {source:<8}  {summary}")
    print(f"also: --controller path/to/file.py:Class or pkg.module:Class; plug-ins: entry points "
          f"of the group {ENTRY_POINT_GROUP}")
    return 0
