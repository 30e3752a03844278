"""Process start to the first control sample, cold (nothing compiled) and warm (cached).

Run: ``python benchmarks/bench_startup.py [--repeat 3]``.  Each measurement is a fresh
``python`` process running the reference fast-apply case in the loop's default
(compiled) path, timed from before the first ``import bbw_mj`` to the first sample
reaching a sink.  "cold" copies the package to a temporary folder first, so numba
finds no cache (a fresh clone or install); "warm" is the second process on it.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CODE = r"""
import time
t0 = time.perf_counter()
from bbw_mj import RunSpec, load_testbed, load_feel_profile, load_scenario
class First:
    t = None
    def start(self, info): pass
    def sample(self, k, values, terms):
        if First.t is None: First.t = time.perf_counter()
    def finish(self, status, message=""): pass
spec = RunSpec.for_setting(load_testbed("reference"), load_feel_profile("conventional"),
                           load_scenario("fast-apply"), duration=0.01)
r = spec.simulate(sinks=[First()], record=False)
print(First.t - t0, r.info["compiled"])
"""


def first_sample_s(tree: Path) -> tuple[float, bool]:
    out = subprocess.run([sys.executable, "-c", CODE], cwd=tree, capture_output=True, text=True,
                         check=True, env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})
    t, compiled = out.stdout.split()
    return float(t), compiled == "True"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    cold, warm = [], []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            tree = Path(tmp)
            for part in ("bbw_mj", "controllers", "models"):
                shutil.copytree(ROOT / part, tree / part,
                                ignore=shutil.ignore_patterns("__pycache__"))
            cold.append(first_sample_s(tree))
            warm.append(first_sample_s(tree))
    assert all(c for _, c in cold + warm)
    print(f"process start to first sample (compiled loop), best of {args.repeat}: "
          f"cold {min(t for t, _ in cold):.2f} s, warm {min(t for t, _ in warm):.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
