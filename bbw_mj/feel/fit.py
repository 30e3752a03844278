"""Fit a table-form pedal-feel profile (eq. 1 of the paper) to a measured CSV.

CSV: optional leading comment lines starting with '#', then a header naming
exactly the columns ``time_s`` (s), ``force_N`` (N) and ``travel_m`` (m), in any
order, then one row per sample (see ``docs/feel.md``).  Errors name the file,
the line and the column.

Method (docs/feel.md): resample to a uniform grid; Savitzky–Golay travel and
velocity; classify samples as apply (ṡ > v_th), release (ṡ < −v_th) or stick,
dropping half a smoothing window around every change of class; then fit the
knot values of one common spring force f (strictly increasing: f_0 >= 0 plus
positive increments), one Coulomb force F_c >= 0 and two damping tables d_a,
d_r > 0, all PCHIP-interpolated exactly as the profile will be, by bounded
nonlinear least squares (scipy.optimize.least_squares, 'trf') on
F = f(s) ± F_c(s) + d(s)·ṡ.  Only the thresholds G_a = f + F_c and G_r = f − F_c
are identifiable from force–travel data, so the split of the hysteresis is
taken symmetric (the same f and F_c in both sets).  Slow segments fix G_a and
G_r (d·ṡ is small there), fast ones fix d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.optimize import least_squares
from scipy.signal import savgol_coeffs, savgol_filter

from bbw_mj.errors import ParameterError
from bbw_mj.feel.profile import FeelProfile, TableFeelSet, write_feel_profile_toml
from bbw_mj.params.files import MAX_CSV_BYTES, read_input_text

__all__ = ["FitResult", "MeasuredFeel", "read_feel_csv", "fit_feel_profile",
           "write_feel_profile_toml", "CSV_COLUMNS", "MIN_ROWS"]

#: Required CSV columns (any order), SI units.
CSV_COLUMNS = ("time_s", "force_N", "travel_m")
#: Fewest data rows a fit accepts.
MIN_ROWS = 200
#: Sane travel range of a pedal measurement (m); noise may dip slightly below 0.
TRAVEL_RANGE_M = (-0.01, 0.5)
#: Sane force range of a pedal measurement (N).
FORCE_RANGE_N = (-1e4, 1e4)


@dataclass(frozen=True)
class MeasuredFeel:
    """A validated measurement: time (s), pad force (N), travel (m), uniform sampling."""

    time_s: np.ndarray
    force_N: np.ndarray
    travel_m: np.ndarray
    file: str | None = None

    @property
    def dt_s(self) -> float:
        """Sample period (s)."""
        return float(self.time_s[1] - self.time_s[0])


def _err(file: Path, line: int, column: str, value: object, allowed: str,
         reason: str) -> ParameterError:
    return ParameterError(f"line {line}, column {column}", value, allowed, reason, file)


def read_feel_csv(csv_path: str | Path, *, min_rows: int = MIN_ROWS) -> MeasuredFeel:
    """Read and validate a pedal measurement CSV; resample it to its median period.

    Raises ParameterError naming the file, line and column for: unreadable file,
    bad header, wrong field count, non-numeric or non-finite values, travel or
    force outside the sane ranges, non-increasing time, sampling gaps (> 1.5× the
    median period) and fewer than ``min_rows`` rows.
    """
    path = Path(csv_path)
    text = read_input_text(path, kind="CSV file", max_bytes=MAX_CSV_BYTES)
    lines = text.splitlines()
    i = 0
    while i < len(lines) and (lines[i].lstrip().startswith("#") or not lines[i].strip()):
        i += 1
    if i == len(lines):
        raise ParameterError("<header>", None, "a header " + ",".join(CSV_COLUMNS),
                             "no header row", path)
    header = [h.strip() for h in lines[i].split(",")]
    if sorted(header) != sorted(CSV_COLUMNS):
        missing = [c for c in CSV_COLUMNS if c not in header]
        extra = [h for h in header if h not in CSV_COLUMNS]
        what = (f"missing {missing}" if missing else "") + (" " if missing and extra else "") \
            + (f"unexpected {extra}" if extra else "")
        if not what:
            what = "duplicated column"
        raise _err(path, i + 1, "<header>", lines[i], "exactly the columns "
                   + ", ".join(CSV_COLUMNS), what)
    col = {name: header.index(name) for name in CSV_COLUMNS}
    rows: list[tuple[float, float, float]] = []
    line_no: list[int] = []
    for j in range(i + 1, len(lines)):
        raw = lines[j]
        if not raw.strip():
            continue
        parts = raw.split(",")
        if len(parts) != 3:
            raise _err(path, j + 1, "<row>", raw, "3 comma-separated numbers",
                       f"{len(parts)} fields")
        vals = []
        for name in CSV_COLUMNS:
            cell = parts[col[name]].strip()
            try:
                v = float(cell)
            except ValueError:
                raise _err(path, j + 1, name, cell, "a number", "not a number") from None
            if not math.isfinite(v):
                raise _err(path, j + 1, name, cell, "a finite number", "not finite")
            vals.append(v)
        t, f, s = vals
        if not TRAVEL_RANGE_M[0] <= s <= TRAVEL_RANGE_M[1]:
            raise _err(path, j + 1, "travel_m", s,
                       f"{TRAVEL_RANGE_M[0]:g} <= x <= {TRAVEL_RANGE_M[1]:g} m",
                       "travel outside the sane range (units must be m)")
        if not FORCE_RANGE_N[0] <= f <= FORCE_RANGE_N[1]:
            raise _err(path, j + 1, "force_N", f,
                       f"{FORCE_RANGE_N[0]:g} <= x <= {FORCE_RANGE_N[1]:g} N",
                       "force outside the sane range (units must be N)")
        if rows and not t > rows[-1][0]:
            raise _err(path, j + 1, "time_s", t, f"> {rows[-1][0]!r} s (previous row)",
                       "time must strictly increase")
        rows.append((t, f, s))
        line_no.append(j + 1)
    if len(rows) < min_rows:
        raise ParameterError("<rows>", len(rows), f">= {min_rows} data rows", "too few rows",
                             path)
    data = np.array(rows)
    t = data[:, 0]
    dts = np.diff(t)
    med = float(np.median(dts))
    k = int(np.argmax(dts))
    if dts[k] > 1.5 * med:
        raise _err(path, line_no[k + 1], "time_s", float(t[k + 1]),
                   f"<= {float(t[k] + 1.5 * med):.9g} s (1.5 × the median period {med:g} s)",
                   "sampling gap")
    n = int(math.floor((t[-1] - t[0]) / med + 1e-9)) + 1
    tu = t[0] + med * np.arange(n)
    return MeasuredFeel(time_s=tu, force_N=np.interp(tu, t, data[:, 1]),
                        travel_m=np.interp(tu, t, data[:, 2]), file=str(path))


@dataclass(frozen=True)
class FitResult:
    """A fitted table-form profile and its force residuals (N) per set."""

    profile: FeelProfile
    apply_rms_N: float
    apply_max_N: float
    release_rms_N: float
    release_max_N: float
    n_apply: int
    n_release: int
    n_stick: int
    travel_range_m: tuple[float, float]
    velocity_threshold_mps: float
    knots_m: tuple[float, ...]
    success: bool
    message: str

    def report(self) -> str:
        """Human-readable residual summary."""
        lo, hi = self.travel_range_m
        return (f"feel fit '{self.profile.name}': {len(self.knots_m)} knots over "
                f"[0, {self.profile.s_max * 1e3:.1f}] mm, visited {lo * 1e3:.1f}–{hi * 1e3:.1f} mm\n"
                f"  apply:   {self.n_apply} samples, residual RMS {self.apply_rms_N:.3f} N, "
                f"max {self.apply_max_N:.3f} N\n"
                f"  release: {self.n_release} samples, residual RMS {self.release_rms_N:.3f} N, "
                f"max {self.release_max_N:.3f} N\n"
                f"  stick/excluded: {self.n_stick} samples; |ṡ| threshold "
                f"{self.velocity_threshold_mps * 1e3:.3f} mm/s; optimizer: {self.message}")


def _odd_window(window_s: float, dt: float, polyorder: int) -> int:
    w = int(round(window_s / dt))
    w = max(w, polyorder + 2)
    return w if w % 2 == 1 else w + 1


def _erode(mask: np.ndarray, half: int) -> np.ndarray:
    """Samples whose whole ±half neighbourhood lies in ``mask``."""
    if half <= 0:
        return mask.copy()
    bad = np.convolve((~mask).astype(float), np.ones(2 * half + 1), mode="same") > 0.5
    out = mask & ~bad
    out[:half] = False
    out[-half:] = False
    return out


def fit_feel_profile(csv_path: str | Path, *, knots: int | Sequence[float] = 12,
                     name: str = "fitted", description: str | None = None,
                     s_max: float | None = None, window_s: float = 0.021,
                     polyorder: int = 3, velocity_threshold_mps: float | None = None,
                     min_rows: int = MIN_ROWS) -> FitResult:
    """Fit a table-form :class:`FeelProfile` (eq. 1) to a measured CSV.

    knots: number of uniform travel knots over [0, s_max], or their travel values
    (m, strictly increasing from 0 up to >= s_max).  s_max (m): full travel of the
    fitted profile, default the largest measured travel.  window_s (s) and
    polyorder: Savitzky–Golay smoothing of travel and velocity.
    velocity_threshold_mps: |ṡ| above which a sample is moving; default
    max(4·σ_ṡ, 0.1 mm/s) from a robust estimate of the travel noise.
    """
    data = read_feel_csv(csv_path, min_rows=min_rows)
    path = Path(csv_path)
    dt = data.dt_s
    w = _odd_window(window_s, dt, polyorder)
    if w >= data.time_s.size:
        raise ParameterError("window_s", window_s, f"< {data.time_s.size * dt:g} s (the record)",
                             "smoothing window longer than the data", path)
    s = savgol_filter(data.travel_m, w, polyorder)
    v = savgol_filter(data.travel_m, w, polyorder, deriv=1, delta=dt)
    F = data.force_N
    if velocity_threshold_mps is None:
        d2 = np.diff(data.travel_m, 2)
        sigma_s = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)
        gain = float(np.sqrt(np.sum(savgol_coeffs(w, polyorder, deriv=1, delta=dt) ** 2)))
        v_th = max(4.0 * sigma_s * gain, 1e-4)
    else:
        v_th = float(velocity_threshold_mps)
        if not v_th > 0.0:
            raise ParameterError("velocity_threshold_mps", v_th, "> 0 m/s")
    half = w // 2
    app = _erode(v > v_th, half)
    rel = _erode(v < -v_th, half)
    if app.sum() < 20 or rel.sum() < 20:
        raise ParameterError("<data>", f"{int(app.sum())} apply / {int(rel.sum())} release samples",
                             ">= 20 moving samples of each direction",
                             "the record needs both applying and releasing motion", path)
    s_hi = float(np.max(s))
    s_lo = float(max(np.min(s), 0.0))
    smax = s_hi if s_max is None else float(s_max)
    if isinstance(knots, (int, np.integer)):
        if knots < 3:
            raise ParameterError("knots", knots, ">= 3")
        kx = np.linspace(0.0, smax, int(knots))
    else:
        kx = np.asarray(knots, dtype=float)
        if kx.size < 3 or kx[0] != 0.0 or np.any(np.diff(kx) <= 0) or kx[-1] < smax:
            raise ParameterError("knots", list(kx), f"strictly increasing travel values "
                                 f"from 0 to >= s_max = {smax:g} m (at least 3)")
    m = kx.size

    sa, va, Fa = s[app], v[app], F[app]
    sr, vr, Fr = s[rel], v[rel], F[rel]

    # ---------------------------------------------- initial guess from binned data
    def binned_threshold(ss: np.ndarray, vv: np.ndarray, ff: np.ndarray, d0: float) -> np.ndarray:
        g = ff - d0 * vv
        out = np.interp(kx, *_bin_medians(ss, g, kx))
        return np.maximum.accumulate(out)

    d_init = 50.0
    ga0 = binned_threshold(sa, va, Fa, d_init)
    gr0 = binned_threshold(sr, vr, Fr, d_init)
    f0 = 0.5 * (ga0 + gr0)
    c0 = np.maximum(0.5 * (ga0 - gr0), 0.0)
    inc0 = np.maximum(np.diff(f0), 1e-3 * max(1.0, float(f0[-1] - f0[0])) / m)
    fscale = max(1.0, float(f0[-1]))
    x0 = np.concatenate([[max(f0[0], 0.0)], inc0, c0, np.full(m, d_init), np.full(m, d_init)])
    eps_inc = 1e-9 * fscale
    lb = np.concatenate([[0.0], np.full(m - 1, eps_inc), np.zeros(m), np.full(2 * m, 1e-6)])
    ub = np.full(x0.size, np.inf)
    x0 = np.clip(x0, lb + 1e-12, None)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        f = np.cumsum(x[:m])
        return f, x[m:2 * m], x[2 * m:3 * m], x[3 * m:]

    def residuals(x: np.ndarray) -> np.ndarray:
        f, c, da, dr = unpack(x)
        pf, pc = PchipInterpolator(kx, f), PchipInterpolator(kx, c)
        ra = pf(sa) + pc(sa) + PchipInterpolator(kx, da)(sa) * va - Fa
        rr = pf(sr) - pc(sr) + PchipInterpolator(kx, dr)(sr) * vr - Fr
        return np.concatenate([ra, rr])

    sol = least_squares(residuals, x0, bounds=(lb, ub), method="trf", x_scale="jac",
                        xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=200)
    f, c, da, dr = unpack(sol.x)
    res = residuals(sol.x)
    ra, rr = res[:sa.size], res[sa.size:]
    if description is None:
        src = data.file or str(csv_path)
        description = f"fitted to {Path(src).name}: {m} knots, visited {s_lo * 1e3:.1f}–" \
                      f"{s_hi * 1e3:.1f} mm"
    try:
        profile = FeelProfile(
            name=name, description=description, s_max=smax,
            apply=TableFeelSet(travel_m=kx, spring_force_N=f, damping_Ns_per_m=da,
                               coulomb_force_N=c),
            release=TableFeelSet(travel_m=kx, spring_force_N=f, damping_Ns_per_m=dr,
                                 coulomb_force_N=c))
    except ParameterError as err:
        raise ParameterError(err.field, err.value, err.allowed,
                             f"the fitted profile is invalid ({err.reason}); try fewer knots "
                             "or a longer smoothing window", path) from None
    n = data.time_s.size
    return FitResult(profile=profile,
                     apply_rms_N=float(np.sqrt(np.mean(ra ** 2))),
                     apply_max_N=float(np.max(np.abs(ra))),
                     release_rms_N=float(np.sqrt(np.mean(rr ** 2))),
                     release_max_N=float(np.max(np.abs(rr))),
                     n_apply=int(sa.size), n_release=int(sr.size),
                     n_stick=int(n - sa.size - sr.size),
                     travel_range_m=(s_lo, s_hi), velocity_threshold_mps=v_th,
                     knots_m=tuple(float(k) for k in kx), success=bool(sol.success),
                     message=str(sol.message))


def _bin_medians(s: np.ndarray, g: np.ndarray, kx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(bin centres, median g) over bins between knots; empty bins skipped."""
    edges = np.concatenate([[-np.inf], 0.5 * (kx[1:] + kx[:-1]), [np.inf]])
    xs, ys = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (s >= a) & (s < b)
        if sel.any():
            xs.append(float(np.median(s[sel])))
            ys.append(float(np.median(g[sel])))
    return np.array(xs), np.array(ys)
