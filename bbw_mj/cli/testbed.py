"""The ``bbw-mj`` command line: the only module that parses arguments, opens files or prints."""

from __future__ import annotations

from pathlib import Path

from bbw_mj.cli.common import _print_rows


def cmd_summary(args) -> int:
    from bbw_mj.params.testbed import load_testbed, resolve_testbed_path
    from bbw_mj.rig.spec import build_model
    from bbw_mj.rig.summary import testbed_summary

    testbed = load_testbed(args.testbed)
    model = build_model(testbed)
    print(f"testbed file: {resolve_testbed_path(args.testbed)}")
    _print_rows(testbed_summary(testbed, model))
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
