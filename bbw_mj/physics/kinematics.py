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

The equations on top of the linkage terms are written once as module-level
functions of plain numbers (:func:`piston_motion`, :func:`generalized_mass`,
:func:`paper_mass`, :func:`mass_slopes`): the methods call them with floats or
arrays, and their compiled twins serve the scalar functions of compiled code,
``kin_*(params, …)`` on :meth:`LeverKinematics.params_array` (layout ``KIN_*``).
Powers take their exponent as an argument: compiled code passes it from the
params array (:data:`KIN_TWO`, :data:`KIN_THREE`), so numba calls the C
library's pow as CPython's ``x ** 2`` does; a literal 2.0 would be folded into
x·x, which differs from pow(x, 2) in about 0.1 % of inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bbw_mj import linkage
from bbw_mj.jit import jit
from bbw_mj.params.testbed import Testbed

#: Inertia of the piston about its own centre of mass, kg·m² (the MJCF uses it too).
PISTON_INERTIA_CM = 1e-8

# ---------------------------------------------------------------- the equations


def piston_motion(d, J, J1, J2, closed, phi_d, phi_dd, phi_ddd, two=2, three=3):
    """(s_k, ṡ_k, s̈_k, s⃛_k) from the terms at φ (d, J = d′, J′ = d″, J″ = d‴) and φ's rates."""
    s = d - closed
    v = J * phi_d
    a = J * phi_dd + J1 * phi_d ** two
    j = J * phi_ddd + 3.0 * J1 * phi_d * phi_dd + J2 * phi_d ** three
    return s, v, a, j


def generalized_mass(d, J, th1, I_pedal, m_piston, I_swing, two=2):
    """m(φ) = M_φ/J², M_φ = I_pedal + m_piston·J² + (I_swing + m_piston·d²)·θ'², kg."""
    M_phi = (I_pedal + m_piston * J ** two
             + (I_swing + m_piston * d ** two) * th1 ** two)
    return M_phi / J ** two


def paper_mass(J, I_pedal, m_piston, two=2):
    """The paper's m(φ) = m_piston + I_pedal/J², kg."""
    return m_piston + I_pedal / J ** two


def mass_slopes(m0, mp, mm, J, J1, h, two=2):
    """(m, dm/ds_k, d²m/ds_k²) from m at φ and φ ± h (central differences in φ)."""
    m_phi = (mp - mm) / (2 * h)
    m_phiphi = (mp - 2 * m0 + mm) / h ** two
    m_s = m_phi / J
    m_ss = (m_phiphi - m_s * J1) / J ** two
    return m0, m_s, m_ss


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
        object.__setattr__(self, "_params", kinematics_params(self))

    @property
    def params_array(self) -> np.ndarray:
        """The read-only params array of the compiled ``kin_*`` functions (layout ``KIN_*``)."""
        return self._params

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
        terms = linkage.terms_scalar(phi, self.r1, cx, cz)
        object.__setattr__(self, "_last", (phi, terms))
        return terms

    def _terms_math(self, phi: float):
        cx, cz = self._mount_math
        return linkage.terms_scalar(phi, self.r1, cx, cz)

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
        return piston_motion(d, J, J1, J2, self.closed_length, phi_d, phi_dd, phi_ddd)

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
        return generalized_mass(d, J, th1, self.I_pedal, self.m_piston, self.I_swing)

    def effective_mass_paper(self, phi):
        """The paper's m(φ) = m_piston + I_pedal / J², kg (swing neglected)."""
        return paper_mass(self.jacobian(phi), self.I_pedal, self.m_piston)

    def effective_mass_derivatives(self, phi, h=1e-5):
        """(m, dm/ds_k, d²m/ds_k²) in kg, kg/m, kg/m² by central differences in φ."""
        if isinstance(phi, (float, int)) and isinstance(h, (float, int)):   # compiled
            return kin_effective_mass_derivatives(self._params, float(phi), float(h))
        if isinstance(phi, (float, int)):      # the neighbours bypass the one-φ cache
            m0 = self.effective_mass(phi)
            mp = self._mass_of_terms(self._terms_math(phi + h))
            mm = self._mass_of_terms(self._terms_math(phi - h))
        else:
            phi = np.asarray(phi, dtype=float)
            m0 = self.effective_mass(phi)
            mp, mm = self.effective_mass(phi + h), self.effective_mass(phi - h)
        J, J1, _ = self.jacobian_derivatives(phi)
        return mass_slopes(m0, mp, mm, J, J1, h)

    def transferred_force(self, pad_force, phi):
        """F_k = F_p·r2/J, N, along s_k (negative for a push: it retracts the rod)."""
        return np.asarray(pad_force) * self.r2 / self.jacobian(phi)


# ------------------------------------------------------------ compiled scalar path
#
# params (read-only): [KIN_R1] r1, [KIN_R2] r2, [KIN_CX], [KIN_CZ] the mount C,
# [KIN_CLOSED] the closed length, [KIN_I_PEDAL], [KIN_M_PISTON], [KIN_I_SWING],
# [KIN_TWO] 2.0 and [KIN_THREE] 3.0 (the exponents, read at run time: see the
# module doc).  All lengths m, angles rad, masses kg, inertias kg·m².
KIN_R1, KIN_R2, KIN_CX, KIN_CZ, KIN_CLOSED, KIN_I_PEDAL, KIN_M_PISTON, KIN_I_SWING, \
    KIN_TWO, KIN_THREE = range(10)


def kinematics_params(kin: LeverKinematics) -> np.ndarray:
    """The read-only params array of the ``kin_*`` functions for ``kin`` (layout ``KIN_*``)."""
    cx, cz = kin._mount_math
    p = np.array([kin.r1, kin.r2, cx, cz, kin.closed_length, kin.I_pedal, kin.m_piston,
                  kin.I_swing, 2.0, 3.0], dtype=float)
    p.flags.writeable = False
    return p


_piston_motion = jit(piston_motion)
_generalized_mass = jit(generalized_mass)
_paper_mass = jit(paper_mass)
_mass_slopes = jit(mass_slopes)


@jit
def kin_terms(params, phi):
    """(d, d', d'', θ') at pedal angle φ (rad): :func:`bbw_mj.linkage.terms_scalar`."""
    return linkage.terms_scalar(phi, params[KIN_R1], params[KIN_CX], params[KIN_CZ])


@jit
def kin_piston_position(params, phi):
    """s_k(φ), m."""
    return kin_terms(params, phi)[0] - params[KIN_CLOSED]


@jit
def kin_jacobian(params, phi):
    """J(φ) = ds_k/dφ, m/rad."""
    return kin_terms(params, phi)[1]


@jit
def kin_jacobian_derivatives(params, phi):
    """(J, dJ/dφ, d²J/dφ²) in m/rad, m/rad², m/rad³."""
    d, d1, d2, _ = kin_terms(params, phi)
    return d1, d2, linkage.third_derivative_scalar(d, d1, d2)


@jit
def kin_piston_derivatives(params, phi, phi_d, phi_dd, phi_ddd):
    """(s_k, ṡ_k, s̈_k, s⃛_k) from φ and its first three time derivatives."""
    d, J, J1, _ = kin_terms(params, phi)
    J2 = linkage.third_derivative_scalar(d, J, J1)
    return _piston_motion(d, J, J1, J2, params[KIN_CLOSED], phi_d, phi_dd, phi_ddd,
                          params[KIN_TWO], params[KIN_THREE])


@jit
def kin_effective_mass(params, phi):
    """Exact generalized mass m(φ) at the piston, kg (swing included)."""
    d, J, _, th1 = kin_terms(params, phi)
    return _generalized_mass(d, J, th1, params[KIN_I_PEDAL], params[KIN_M_PISTON],
                             params[KIN_I_SWING], params[KIN_TWO])


@jit
def kin_effective_mass_paper(params, phi):
    """The paper's m(φ) = m_piston + I_pedal / J², kg."""
    return _paper_mass(kin_terms(params, phi)[1], params[KIN_I_PEDAL], params[KIN_M_PISTON],
                       params[KIN_TWO])


@jit
def kin_effective_mass_derivatives(params, phi, h):
    """(m, dm/ds_k, d²m/ds_k²) by central differences of step h in φ (as the method)."""
    m0 = kin_effective_mass(params, phi)
    mp = kin_effective_mass(params, phi + h)
    mm = kin_effective_mass(params, phi - h)
    J, J1, _ = kin_jacobian_derivatives(params, phi)
    return _mass_slopes(m0, mp, mm, J, J1, h, params[KIN_TWO])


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
