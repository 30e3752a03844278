"""The lever / inclined-cylinder linkage as physics: effective mass, forces, pedal ratio.

:class:`LeverKinematics` maps the pedal angle φ to the piston coordinate s_k and
back with the closed-form geometry of :mod:`bbw_mj.linkage` (rod eye E(φ),
mount C, eye-to-eye length d, J = d' = ds_k/dφ and its derivatives, the
cylinder's swing rate θ'): a plain float φ takes the ``math`` fast path (the
simulation loop; the last φ's terms are kept), an array the ``numpy`` path.

The effective mass is the generalized inertia of the one-DOF linkage in the
piston coordinate, from the kinetic energy T = ½·M_φ·φ̇² (docs/model.md):

    M_φ = I_pedal + m_piston·J² + (I_cyl + I_piston,cm + m_piston·d²)·θ'²,
    m(φ) = M_φ / J²,

θ being the cylinder's swing angle.  The paper's m(φ) = m_piston + I_pedal/J²
(eq. 2) is this without the swing term (a ≈0.4 % difference on the default rig).

:func:`linkage_figures` gives a testbed's pedal ratios, stroke use and mount
(keys :data:`FIGURE_KEYS`) for sweeps and comparisons.  Whether a geometry can
serve its travel at all is checked when the testbed is built
(:func:`bbw_mj.params.testbed.check_linkage`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bbw_mj import linkage
from bbw_mj.params.testbed import Testbed

#: Inertia of the piston about its own centre of mass, kg·m² (the MJCF uses it too).
PISTON_INERTIA_CM = 1e-8


@dataclass(frozen=True)
class LeverKinematics:
    """Analytic kinematics of one testbed; all angles rad, lengths m, masses kg."""

    r1: float
    r2: float
    alpha: float
    l_c0: float
    s_k0: float
    I_pedal: float
    m_piston: float
    I_swing: float  # barrel about C plus piston about its own centre, kg·m²

    def __post_init__(self):
        # The mount C for each math module (both round like the per-call forms).
        object.__setattr__(self, "_mount_math", linkage.mount(self.r1, self.alpha, self.l_c0))
        object.__setattr__(self, "_mount_np", linkage.mount(self.r1, self.alpha, self.l_c0, np))
        object.__setattr__(self, "_closed", linkage.closed_length(self.l_c0, self.s_k0))
        # The last scalar φ's terms: the loop asks for several quantities at one φ.
        object.__setattr__(self, "_last", (math.nan, None))

    @classmethod
    def from_testbed(cls, testbed) -> "LeverKinematics":
        g, i = testbed.geometry, testbed.inertia
        return cls(g.r1, g.r2, g.alpha, g.l_c0, g.s_k0, i.I_pedal, i.m_piston,
                   i.cylinder_inertia + PISTON_INERTIA_CM)

    # -- points -----------------------------------------------------------
    @property
    def mount(self) -> np.ndarray:
        """Cylinder mount C = E(0) + l_c0·(cos α, −sin α), (x, z) in m."""
        return np.array(self._mount_np)

    @property
    def closed_length(self) -> float:
        """Eye-to-eye length at s_k = 0 (rod fully in), m."""
        return self._closed

    def rod_eye(self, phi):
        """E(φ) = r1·(sin φ, −cos φ), (x, z) in m; phi may be an array."""
        return np.stack(linkage.lever_point(np.asarray(phi, dtype=float), self.r1, np), axis=-1)

    def pad(self, phi):
        """Pad point r2·(sin φ, −cos φ), (x, z) in m."""
        return np.stack(linkage.lever_point(np.asarray(phi, dtype=float), self.r2, np), axis=-1)

    def _terms(self, phi):
        """(d, d', d'', θ') at φ; plain floats for a scalar φ (the loop's fast path)."""
        if isinstance(phi, (float, int)):        # np.float64 is a float
            return self._terms_scalar(float(phi))
        cx, cz = self._mount_np
        return linkage.terms(np.asarray(phi, dtype=float), self.r1, cx, cz, np)

    def _terms_scalar(self, phi: float):
        last_phi, last = self._last
        if phi == last_phi:
            return last
        cx, cz = self._mount_math
        terms = linkage.terms(phi, self.r1, cx, cz, math)
        object.__setattr__(self, "_last", (phi, terms))
        return terms

    def _terms_math(self, phi: float):
        cx, cz = self._mount_math
        return linkage.terms(phi, self.r1, cx, cz, math)

    # -- piston coordinate --------------------------------------------------
    def eye_to_eye(self, phi):
        """|E(φ) − C|, m."""
        return self._terms(phi)[0]

    def piston_position(self, phi):
        """s_k(φ), m: eye-to-eye length minus the closed length."""
        return self._terms(phi)[0] - self.closed_length

    def jacobian(self, phi):
        """J(φ) = ds_k/dφ, m/rad (negative: pushing retracts the rod)."""
        return self._terms(phi)[1]

    def jacobian_derivatives(self, phi):
        """(J, dJ/dφ, d²J/dφ²) in m/rad, m/rad², m/rad³."""
        d, d1, d2, _ = self._terms(phi)
        return d1, d2, linkage.third_derivative(d, d1, d2)

    def cylinder_swing_rate(self, phi):
        """dθ/dφ of the cylinder axis angle θ, rad/rad."""
        return self._terms(phi)[3]

    def pedal_ratio(self, phi):
        """Rod force per pad force, r2/|J| (≈4.1 at rest on the default rig)."""
        return self.r2 / np.abs(self.jacobian(phi))

    def piston_derivatives(self, phi, phi_d, phi_dd, phi_ddd):
        """Pedal angle and its first three derivatives → (s_k, ṡ_k, s̈_k, s⃛_k)."""
        d, J, J1, _ = self._terms(phi)
        J2 = linkage.third_derivative(d, J, J1)
        s = d - self.closed_length
        v = J * phi_d
        a = J * phi_dd + J1 * phi_d ** 2
        j = J * phi_ddd + 3.0 * J1 * phi_d * phi_dd + J2 * phi_d ** 3
        return s, v, a, j

    def angle_from_piston(self, s_k, phi_guess=0.0, tol=1e-13):
        """Invert s_k(φ) near phi_guess by Newton's method, rad."""
        phi = np.array(phi_guess, dtype=float) + 0.0 * np.asarray(s_k, dtype=float)
        for _ in range(50):
            d, J, _, _ = self._terms(phi)
            step = (d - self.closed_length - s_k) / J
            phi = phi - step
            if np.all(np.abs(step) < tol):
                break
        return phi

    # -- dynamics in the piston coordinate -------------------------------
    def effective_mass(self, phi):
        """Exact generalized mass m(φ) seen at the piston, kg (swing included)."""
        return self._mass_of_terms(self._terms(phi))

    def _mass_of_terms(self, terms):
        d, J, _, th1 = terms
        M_phi = (self.I_pedal + self.m_piston * J ** 2
                 + (self.I_swing + self.m_piston * d ** 2) * th1 ** 2)
        return M_phi / J ** 2

    def effective_mass_paper(self, phi):
        """The paper's m(φ) = m_piston + I_pedal / J², kg (swing neglected)."""
        J = self.jacobian(phi)
        return self.m_piston + self.I_pedal / J ** 2

    def effective_mass_derivatives(self, phi, h=1e-5):
        """(m, dm/ds_k, d²m/ds_k²) in kg, kg/m, kg/m² by central differences in φ."""
        if isinstance(phi, (float, int)):      # the neighbours bypass the one-φ cache
            m0 = self.effective_mass(phi)
            mp = self._mass_of_terms(self._terms_math(phi + h))
            mm = self._mass_of_terms(self._terms_math(phi - h))
        else:
            phi = np.asarray(phi, dtype=float)
            m0 = self.effective_mass(phi)
            mp, mm = self.effective_mass(phi + h), self.effective_mass(phi - h)
        m_phi = (mp - mm) / (2 * h)
        m_phiphi = (mp - 2 * m0 + mm) / h ** 2
        J, J1, _ = self.jacobian_derivatives(phi)
        m_s = m_phi / J
        m_ss = (m_phiphi - m_s * J1) / J ** 2
        return m0, m_s, m_ss

    def transferred_force(self, pad_force, phi):
        """F_k = F_p·r2/J, N, along s_k (negative for a push: it retracts the rod)."""
        return np.asarray(pad_force) * self.r2 / self.jacobian(phi)


def linkage_figures(testbed: Testbed, samples: int = 501) -> dict[str, float]:
    """Kinematic figures of a testbed over its pad travel [0, travel_max] (SI)."""
    kin = LeverKinematics.from_testbed(testbed)
    g, c = testbed.geometry, testbed.cylinder
    phi = np.linspace(0.0, g.phi_max, samples)
    ratio = kin.pedal_ratio(phi)
    s_k = kin.piston_position(phi)
    cx, cz = kin.mount
    return {
        "pedal_ratio_rest": float(ratio[0]),
        "pedal_ratio_mid": float(kin.pedal_ratio(0.5 * g.phi_max)),
        "pedal_ratio_full": float(ratio[-1]),
        "pedal_ratio_min": float(ratio.min()), "pedal_ratio_max": float(ratio.max()),
        "stroke_used_m": float(s_k.max() - s_k.min()),
        "stroke_margin_m": float(min(s_k.min(), c.stroke - s_k.max())),
        "mount_x_m": float(cx), "mount_z_m": float(cz),
        "closed_length_m": float(kin.closed_length),
        "A1_m2": float(c.A1), "A2_m2": float(c.A2),
    }


FIGURE_KEYS = ("pedal_ratio_rest", "pedal_ratio_mid", "pedal_ratio_full", "pedal_ratio_min",
               "pedal_ratio_max", "stroke_used_m", "stroke_margin_m", "mount_x_m", "mount_z_m",
               "closed_length_m", "A1_m2", "A2_m2")
