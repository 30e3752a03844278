"""A testbed's key figures as (quantity, value, unit) rows: :func:`testbed_summary`
(geometry, cylinder, linkage over the travel; the compiled model's sizes and step if given)."""

from __future__ import annotations

import numpy as np

from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.kinematics import LeverKinematics


def testbed_summary(testbed: Testbed, model=None) -> list[tuple[str, str, str]]:
    """Rows describing the testbed (geometry, cylinder, linkage over the travel)."""
    g, c = testbed.geometry, testbed.cylinder
    kin = LeverKinematics.from_testbed(testbed)
    phi = np.linspace(0.0, g.phi_max, 501)
    s_k = kin.piston_position(phi)
    ratio = kin.pedal_ratio(phi)
    m = kin.effective_mass(phi)
    cx, cz = kin.mount
    rows = [
        ("testbed", testbed.name, ""),
        ("hinge→rod eye r1 / hinge→pad r2", f"{g.r1 * 1e3:.1f} / {g.r2 * 1e3:.1f}", "mm"),
        ("cylinder inclination α", f"{np.degrees(g.alpha):.2f}", "deg"),
        ("cylinder mount C (x, z)", f"({cx * 1e3:.1f}, {cz * 1e3:.1f})", "mm"),
        ("bore / rod", f"{c.bore * 1e3:.1f} / {c.rod * 1e3:.1f}", "mm"),
        ("areas A1 / A2", f"{c.A1 * 1e6:.1f} / {c.A2 * 1e6:.1f}", "mm²"),
        ("stroke L / dead length L0", f"{c.stroke * 1e3:.1f} / {c.dead_length * 1e3:.1f}", "mm"),
        ("pad travel range", f"0 … {g.travel_max * 1e3:.1f}", "mm"),
        ("piston s_k over the travel", f"{s_k[0] * 1e3:.2f} … {s_k[-1] * 1e3:.2f}", "mm"),
        ("pedal ratio r2/|J| at rest / full travel", f"{ratio[0]:.3f} / {ratio[-1]:.3f}", ""),
        ("effective piston mass m(φ) rest / full", f"{m[0]:.3f} / {m[-1]:.3f}", "kg"),
    ]
    if model is not None:
        rows += [
            ("MuJoCo model: nq / nv / na", f"{model.nq} / {model.nv} / {model.na}", ""),
            ("physics step", f"{model.opt.timestep * 1e6:.1f}", "µs"),
        ]
    return rows
