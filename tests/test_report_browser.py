"""The interactive report (bbw-mj report, bbw-mj compare) in a real headless browser.

Debian's Chromium (/usr/bin/chromium, installed by .ci/run) driven by Playwright; never
a downloaded browser.  Skipped only where /usr/bin/chromium is absent outside CI.  The
screenshots land in the test's tmp dir; docs/report.md gives the command that copies
them to docs/img/.  The page data (frames, decimation, schematic geometry) is checked
without a browser too.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from bbw_mj.logs.mcap import read_log
from bbw_mj.params.testbed import load_testbed
from bbw_mj.physics.kinematics import LeverKinematics
from bbw_mj.plots.interactive import (
    MAX_FRAMES,
    MAX_POINTS,
    _script_json,
    frame_indices,
    minmax_indices,
    schematic_frames,
)
from bbw_mj.runs.report import write_report

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """A 0.3 s fast-apply run (3001 samples: more than MAX_FRAMES, so frames are decimated)."""
    from bbw_mj.cli.main import main
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "--duration", "0.3", "--quiet", "--out", str(out)]) == 0
    return out / "run.mcap"


def page_json(text: str) -> dict:
    m = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', text, re.S)
    assert m, "no embedded data"
    return json.loads(m.group(1))


# ----------------------------------------------------------------- without a browser
def test_decimation_keeps_ends_and_peaks():
    rng = np.random.default_rng(3)
    y = rng.normal(size=50_000)
    y[12_345] = 40.0                       # a one-sample spike
    z = np.cumsum(rng.normal(size=50_000))
    idx = minmax_indices([y, z], 2000)
    assert len(idx) <= 2000 and idx[0] == 0 and idx[-1] == 49_999
    assert np.all(np.diff(idx) > 0)
    for col in (y, z):
        assert col[idx].max() == col.max() and col[idx].min() == col.min()
    assert np.array_equal(minmax_indices([y[:100]], 2000), np.arange(100))
    f = frame_indices(50_000, 2000)
    assert len(f) == 2000 and f[0] == 0 and f[-1] == 49_999
    assert np.array_equal(frame_indices(7), np.arange(7))


@pytest.mark.parametrize("name", ("reference", "steep-cylinder"))
def test_schematic_frames_put_the_rod_end_on_the_rod_eye(name):
    """C + (closed length + s_k)·(cos θ, sin θ) is E(φ) within 1 µm (the JSON's rounding):
    what the page draws closes the linkage."""
    tb = load_testbed(name)
    kin = LeverKinematics.from_testbed(tb)
    phi = np.linspace(0.0, tb.geometry.phi_max, 7)
    fr = schematic_frames(tb, phi)
    th, sk = np.array(fr["theta"]), np.array(fr["s_k"]) / 1e3
    tip = kin.mount + (kin.closed_length + sk)[:, None] * np.stack([np.cos(th), np.sin(th)], 1)
    np.testing.assert_allclose(tip, kin.rod_eye(phi), rtol=0, atol=1e-6)
    np.testing.assert_allclose(fr["phi"], phi, rtol=1e-7)


def test_embedded_json_cannot_close_the_script():
    text = _script_json({"name": "</script><!-- & x"})
    assert "<" not in text and ">" not in text and json.loads(text)["name"] == "</script><!-- & x"


def test_report_page_data(run_log, tmp_path):
    out = write_report(run_log, tmp_path / "r.html")
    text = out.read_text(encoding="utf-8")
    for needle in ("<link", " src=", "@import", "url(", "https://"):
        assert needle not in text, needle
    data = page_json(text)
    ch = read_log(run_log).channels()
    t = np.asarray(ch["time"])
    assert len(t) == 3001 and len(data["time"]) == MAX_FRAMES
    idx = frame_indices(len(t))
    np.testing.assert_allclose(data["time"], t[idx], rtol=1e-6)
    np.testing.assert_allclose(data["testbeds"][0]["frames"]["phi"],
                               np.asarray(ch["pedal_angle"])[idx], rtol=1e-7, atol=1e-12)
    ids = {p["id"] for p in data["plots"]}
    assert ids == {"position", "error", "pressure", "valve", "force-travel"}
    for p in data["plots"]:
        assert re.search(r"\[.+\]", p["xlabel"]) and re.search(r"\[.+\]", p["ylabel"])
        for s in p["series"]:
            assert len(s["x"]) == len(s["y"]) <= MAX_POINTS
    err = next(p for p in data["plots"] if p["id"] == "error")["series"][0]
    assert max(err["y"]) == pytest.approx(np.max(ch["tracking_error"]) * 1e3, rel=1e-4)


# --------------------------------------------------------------------- in a browser
@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing in CI: .ci/run installs it with apt-get")
        pytest.skip(f"{CHROMIUM} absent (apt-get install chromium): no browser to test in")
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


class Page:
    """A report opened in a fresh page; records console messages, page errors, requests."""

    def __init__(self, browser, path: Path):
        self.page = browser.new_page(viewport={"width": 1400, "height": 1000})
        self.console, self.errors, self.requests = [], [], []
        self.page.on("console", lambda m: self.console.append(f"{m.type}: {m.text}"))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.url = path.resolve().as_uri()
        self.page.goto(self.url)
        self.page.wait_for_selector("body[data-ready=true]")

    def state(self, i: int = 0) -> dict:
        """What the page shows now: slider value, times, lever angle and its transform."""
        p = self.page
        transform = p.get_attribute(f"#lever-{i}", "transform")
        m = re.fullmatch(r"rotate\(([-0-9.e]+)\)", transform)
        assert m, transform
        return {"k": int(p.input_value("#time-slider")),
                "time": float(p.get_attribute("#time-readout", "data-time")),
                "text": p.text_content("#time-readout"),
                "cursor_time": float(p.get_attribute("#cursor-position", "data-time")),
                "cursor_x": float(p.get_attribute("#cursor-position", "x1")),
                "angle": float(p.get_attribute(f"#lever-{i}", "data-angle")),
                "rotate_deg": float(m.group(1))}

    def gap_px(self, i: int = 0) -> float:
        """Screen distance between the drawn rod end and the drawn rod eye on the lever."""
        def centre(sel):
            b = self.page.locator(sel).bounding_box()
            return np.array([b["x"] + b["width"] / 2, b["y"] + b["height"] / 2])
        return float(np.linalg.norm(centre(f"#rod-tip-{i}") - centre(f"#eye-{i}")))

    def assert_clean(self):
        errors = [c for c in self.console if c.startswith(("error", "warning"))]
        assert errors == [] and self.errors == [], (errors, self.errors)
        assert set(self.requests) == {self.url}, self.requests


def _check_at_log(s: dict, t: np.ndarray, phi: np.ndarray) -> None:
    """The shown frame is a logged sample and the lever is drawn at its pedal angle."""
    i = int(np.argmin(np.abs(t - s["time"])))
    assert abs(t[i] - s["time"]) < 1e-6
    assert s["angle"] == pytest.approx(phi[i], abs=1e-8)
    assert s["rotate_deg"] == pytest.approx(math.degrees(phi[i]), abs=1e-5)
    assert s["cursor_time"] == s["time"] and s["text"] == f"t = {s['time']:.4f} s"


def test_report_in_browser(browser, run_log, tmp_path):
    out = write_report(run_log, tmp_path / "report.html")
    ch = read_log(run_log).channels()
    t, phi = np.asarray(ch["time"]), np.asarray(ch["pedal_angle"])
    pg = Page(browser, out)
    p = pg.page
    first = pg.state()
    assert first["k"] == 0 and first["time"] == t[0]
    _check_at_log(first, t, phi)
    assert pg.gap_px() < 1.0
    p.locator("#time-slider").fill("1500")           # 0.225 s: the pedal is pushed in
    mid = pg.state()
    assert mid["k"] == 1500 and mid["time"] > first["time"]
    assert mid["cursor_x"] > first["cursor_x"]
    assert mid["angle"] - first["angle"] > 0.05        # rad: the lever turned
    _check_at_log(mid, t, phi)
    assert pg.gap_px() < 1.0                           # the rod still ends at the rod eye
    p.focus("#time-slider")                            # the keyboard moves it too
    p.keyboard.press("ArrowRight")
    right = pg.state()
    assert right["k"] == 1501 and right["time"] > mid["time"]
    _check_at_log(right, t, phi)
    p.keyboard.press("End")
    end = pg.state()
    assert end["k"] == MAX_FRAMES - 1 and end["time"] == pytest.approx(t[-1], abs=1e-9)
    _check_at_log(end, t, phi)
    p.keyboard.press("Home")
    assert pg.state()["k"] == 0
    p.click("#play")                                   # plays; the button says Pause
    p.wait_for_function("document.getElementById('time-slider').value > 100")
    assert p.get_attribute("#play", "aria-pressed") == "true"
    p.click("#play")
    k = pg.state()["k"]
    p.wait_for_timeout(300)
    assert pg.state()["k"] == k and p.get_attribute("#play", "aria-pressed") == "false"
    _check_at_log(pg.state(), t, phi)
    for sel in ("#plot-position", "#plot-error", "#plot-pressure", "#plot-valve",
                "#plot-force-travel"):
        assert p.locator(f"{sel} polyline").count() >= 1, sel
    assert p.locator("#metrics tr").count() > 10
    assert "[testbed.geometry]" in p.text_content("#params")
    p.locator("#time-slider").fill("1500")
    shot, schem = tmp_path / "report.png", tmp_path / "report-schematic.png"
    p.screenshot(path=str(shot), full_page=True)
    p.locator("#schematic-0").screenshot(path=str(schem))
    for f in (shot, schem):
        assert f.read_bytes()[:8] == PNG and f.stat().st_size > 10_000, f
    pg.assert_clean()
    p.close()


def test_compare_report_in_browser(browser, tmp_path, reference_testbed):
    from bbw_mj.feel.profile import load_feel_profile
    from bbw_mj.params.scenarios import load_scenario
    from bbw_mj.studies.compare import compare_testbeds
    tiny = reference_testbed.replace(**{"cylinder.bore": 0.004, "cylinder.rod": 0.002,
                                        "name": "tiny-bore"})      # diverges at 0.16 s
    tbs = [reference_testbed, load_testbed("short-rod-eye"), tiny]
    r = compare_testbeds(tbs, [load_scenario("fast-apply")], load_feel_profile(), tmp_path,
                         duration=0.2)
    assert [run.status for run in r.runs] == ["ok", "ok", "diverged"]
    path = r.files["report_fast-apply"]
    assert path == tmp_path / "report_fast-apply.html"
    pg = Page(browser, path)
    p = pg.page
    assert p.locator(".schematic").count() == 3
    p.locator("#time-slider").fill("1800")
    for i, run in enumerate(r.runs[:2]):
        s = pg.state(i)
        t, phi = run.channels["time"], run.channels["pedal_angle"]
        _check_at_log(s, t, phi)
        assert s["angle"] > 0.05 and pg.gap_px(i) < 1.0
    # the diverged run: no curves, its linkage drawn closed at rest, its diagnostic shown
    rest = pg.state(2)
    assert rest["angle"] == 0.0 and rest["rotate_deg"] == 0.0 and pg.gap_px(2) < 1.0
    assert "diverged" in p.text_content("#schematic-2") and "1000 bar" in p.text_content("header")
    # the two linkages differ (rod eye at 70 and 60 mm): same pad force, other angles
    assert pg.state(0)["angle"] != pg.state(1)["angle"]
    # one curve per testbed in the tracking-error plot, each labelled
    assert p.locator("#plot-error polyline").count() == 2
    assert "short-rod-eye" in p.text_content("#plot-error .legend")
    assert "pedal ratio at rest" in p.text_content("#compare-table")
    p.screenshot(path=str(tmp_path / "compare.png"), full_page=True)
    assert (tmp_path / "compare.png").read_bytes()[:8] == PNG
    pg.assert_clean()
    p.close()
