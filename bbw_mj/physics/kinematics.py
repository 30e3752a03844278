"""Exact planar kinematics of the lever / inclined-cylinder linkage (pure numpy).

Coordinates (x forward, z up), see :mod:`bbw_mj.params`:
E(φ) = r1·(sin φ, −cos φ) is the rod eye, C the fixed cylinder mount,
w = E − C, d = |w| the eye-to-eye length and the piston position
s_k(φ) = d(φ) − (l_c0 − s_k0).  With E'' = −E and E·E' = 0 the derivatives are

    d'   = w·E'/d                              = J(φ)   (ds_k/dφ, < 0)
    d''  = (r1² − w·E − d'²)/d                 = J'(φ)
    d''' = −d'·(1 + 3·d''/d)                   = J''(φ)

The effective mass is the generalized inertia of the one-DOF linkage in the
piston coordinate, from the kinetic energy T = ½·M_φ·φ̇² (docs/model.md):

    M_φ = I_pedal + m_piston·J² + (I_cyl + I_piston,cm + m_piston·d²)·θ'²,
    m(φ) = M_φ / J²,

θ being the cylinder's swing angle.  The paper's m(φ) = m_piston + I_pedal/J²
(eq. 2) is this without the swing term (a ≈0.4 % difference on the default rig).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bbw_mj.errors import ParameterError
from bbw_mj.params.testbed import Testbed

#: Inertia of the piston about its own centre of mass, kg·m² (the MJCF uses it too).
PISTON_INERTIA_CM = 1e-8


#: Largest accepted pedal ratio r2/|J| over the travel.  Beyond it the linkage is
#: close to a dead point: rod force and effective mass (∝ ratio²) grow without
#: bound, and the soft loop closure's error in the effective mass passes 1 %
#: (docs/model.md).  Production brake pedals have ratios of about 3 to 7.
MAX_PEDAL_RATIO = 12.0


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
        return np.array([self.l_c0 * np.cos(self.alpha),
                         -self.r1 - self.l_c0 * np.sin(self.alpha)])

    @property
    def closed_length(self) -> float:
        """Eye-to-eye length at s_k = 0 (rod fully in), m."""
        return self.l_c0 - self.s_k0

    def rod_eye(self, phi):
        """E(φ) = r1·(sin φ, −cos φ), (x, z) in m; phi may be an array."""
        phi = np.asarray(phi, dtype=float)
        return np.stack([self.r1 * np.sin(phi), -self.r1 * np.cos(phi)], axis=-1)

    def pad(self, phi):
        """Pad point r2·(sin φ, −cos φ), (x, z) in m."""
        phi = np.asarray(phi, dtype=float)
        return np.stack([self.r2 * np.sin(phi), -self.r2 * np.cos(phi)], axis=-1)

    def _terms(self, phi):
        """(d, d', d'', θ') at φ; plain floats for a scalar φ (the loop's fast path)."""
        if isinstance(phi, (float, int)):        # np.float64 is a float
            return self._terms_scalar(float(phi))
        phi = np.asarray(phi, dtype=float)
        sp, cp = np.sin(phi), np.cos(phi)
        cx, cz = self.mount
        ex, ez = self.r1 * sp, -self.r1 * cp        # E
        dex, dez = self.r1 * cp, self.r1 * sp       # E'
        wx, wz = ex - cx, ez - cz
        d = np.hypot(wx, wz)
        d1 = (wx * dex + wz * dez) / d
        d2 = (self.r1 ** 2 - (wx * ex + wz * ez) - d1 ** 2) / d
        theta1 = (wx * dez - wz * dex) / d ** 2     # swing rate dθ/dφ
        return d, d1, d2, theta1

    def _terms_scalar(self, phi: float):
        last_phi, last = self._last
        if phi == last_phi:
            return last
        terms = self._terms_math(phi)
        object.__setattr__(self, "_last", (phi, terms))
        return terms

    def _terms_math(self, phi: float):
        sp, cp = math.sin(phi), math.cos(phi)
        r1, a = self.r1, self.alpha
        cx, cz = self.l_c0 * math.cos(a), -r1 - self.l_c0 * math.sin(a)
        ex, ez = r1 * sp, -r1 * cp
        dex, dez = r1 * cp, r1 * sp
        wx, wz = ex - cx, ez - cz
        d = math.hypot(wx, wz)
        d1 = (wx * dex + wz * dez) / d
        d2 = (r1 * r1 - (wx * ex + wz * ez) - d1 * d1) / d
        theta1 = (wx * dez - wz * dex) / (d * d)
        return d, d1, d2, theta1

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
        d3 = -d1 * (1.0 + 3.0 * d2 / d)
        return d1, d2, d3

    def cylinder_swing_rate(self, phi):
        """dθ/dφ of the cylinder axis angle θ, rad/rad."""
        return self._terms(phi)[3]

    def pedal_ratio(self, phi):
        """Rod force per pad force, r2/|J| (≈4.1 at rest on the default rig)."""
        return self.r2 / np.abs(self.jacobian(phi))

    def piston_derivatives(self, phi, phi_d, phi_dd, phi_ddd):
        """Pedal angle and its first three derivatives → (s_k, ṡ_k, s̈_k, s⃛_k)."""
        d, J, J1, _ = self._terms(phi)
        J2 = -J * (1.0 + 3.0 * J1 / d)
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


def check_linkage(testbed, samples: int = 2001) -> None:
    """Reject geometries whose linkage cannot serve the travel range.

    Over φ in [0, φ_max]: the piston must stay strictly inside the stroke, and
    J = ds_k/dφ must stay negative and clear of a dead point.
    """
    kin = LeverKinematics.from_testbed(testbed)
    g, cyl = testbed.geometry, testbed.cylinder
    phi = np.linspace(0.0, g.phi_max, samples)
    d, J, _, _ = kin._terms(phi)
    s_k = d - kin.closed_length
    # A dead point: |J| small against the lever arm (rod force grows without bound).
    dead = g.r2 / MAX_PEDAL_RATIO
    if np.any(J >= -dead):
        i = int(np.argmax(J >= -dead))
        raise ParameterError(
            "geometry", f"ds_k/dφ = {J[i]:.4g} m/rad at travel {g.r2 * phi[i]:.4g} m",
            f"ds_k/dφ < −r2/{MAX_PEDAL_RATIO:g} = −{dead:.4g} m/rad over the travel range "
            f"(pedal ratio r2/|J| <= {MAX_PEDAL_RATIO:g})",
            "the linkage passes through (or near) a dead point, or pushing the pedal "
            "does not push the rod in (mount the cylinder in front of the pedal)")
    if np.any(s_k <= 0.0) or np.any(s_k >= cyl.stroke):
        i = int(np.argmax((s_k <= 0.0) | (s_k >= cyl.stroke)))
        end = "fully retracted end stop (s_k = 0)" if s_k[i] <= 0 else \
            f"fully extended end stop (s_k = L = {cyl.stroke:g} m)"
        raise ParameterError(
            "geometry", f"s_k = {s_k[i]:.4g} m at travel {g.r2 * phi[i]:.4g} m",
            f"0 < s_k(φ) < stroke over travel [0, {g.travel_max:g}] m",
            f"the rod eye cannot reach the cylinder within the stroke: the piston hits the {end}")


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
