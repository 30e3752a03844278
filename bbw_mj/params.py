"""Testbed parameters: frozen SI dataclasses loaded from TOML (models/testbeds/).

Sign convention and default values: ``shared/reference-testbed.md`` and
``docs/model.md``.  x points forward (the driver's push), z up (MJCF); the pedal
hangs from hinge O at the origin, φ > 0 pushes the pad forward, pad travel
s = r2·φ.  Rod eye E(φ) = r1·(sin φ, −cos φ); cylinder mount
C = E(0) + l_c0·(cos α, −sin α).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

from .errors import ParameterError
from .tomlio import check_fields, from_toml_table, load_toml, option, quantity


def models_dir() -> Path:
    """The models/ folder (MJCF, testbeds, feels); env BBW_MJ_MODELS overrides."""
    env = os.environ.get("BBW_MJ_MODELS")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "models"


@dataclass(frozen=True)
class Geometry:
    """Lever and cylinder linkage geometry (Fig. 2 and 6 of the paper)."""

    r1: float = quantity("m", "hinge O to rod eye E on the lever", gt=0.0, le=1.0)
    r2: float = quantity("m", "hinge O to pedal pad (where the driver pushes)", gt=0.0, le=2.0)
    alpha: float = quantity("rad", "cylinder axis below the horizontal at rest",
                            ge=-math.pi / 2, le=math.pi / 2)
    l_c0: float = quantity("m", "eye-to-eye length E–C of the cylinder at rest", gt=0.0, le=2.0)
    s_k0: float = quantity("m", "piston position at rest (0 = rod fully in)", ge=0.0, le=1.0)
    travel_max: float = quantity("m", "pad travel range the linkage must serve, s in [0, travel_max]",
                                 gt=0.0, le=1.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.r1 >= self.r2:
            raise ParameterError("r1", self.r1, f"0 < r1 < r2 = {self.r2:g} m",
                                 "the rod eye must sit between hinge and pad")
        if self.travel_max / self.r2 >= math.pi / 2:
            raise ParameterError("travel_max", self.travel_max,
                                 f"travel_max < r2·π/2 = {self.r2 * math.pi / 2:.4g} m",
                                 "the lever would swing past the horizontal")

    @property
    def phi_max(self) -> float:
        """Pedal angle at full travel, rad."""
        return self.travel_max / self.r2


@dataclass(frozen=True)
class Inertia:
    """Masses and inertias of the moving parts (gravity is neglected, paper §IV)."""

    I_pedal: float = quantity("kg·m²", "lever about its hinge, pad and force sensor included",
                              gt=0.0, le=10.0)
    m_piston: float = quantity("kg", "piston, rod and rod eye (point mass at the rod eye)",
                               gt=0.0, le=100.0)
    pad_mass: float = quantity("kg", "pad + strain gauge share of I_pedal, a point mass at r2 "
                               "(the gauge measures the force it transmits)", ge=0.0, le=5.0,
                               default=0.02)
    cylinder_mass: float = quantity("kg", "cylinder barrel (swings about its mount C)",
                                    gt=0.0, le=100.0, default=0.01)
    cylinder_inertia: float = quantity("kg·m²", "barrel about its mount pivot C (kept small)",
                                       gt=0.0, le=10.0, default=1e-6)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Cylinder:
    """Differential cylinder dimensions (eq. 6)."""

    bore: float = quantity("m", "piston (bore) diameter", gt=0.0, le=0.5)
    rod: float = quantity("m", "rod diameter", gt=0.0, le=0.5)
    stroke: float = quantity("m", "action range L of the piston, s_k in [0, L]", gt=0.0, le=1.0)
    dead_length: float = quantity("m", "dead length L0 of each chamber (dead volume = A·L0)",
                                  gt=0.0, le=1.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.rod >= self.bore:
            raise ParameterError("rod", self.rod, f"0 < rod < bore = {self.bore:g} m",
                                 "the annulus area A2 would be zero or negative")

    @property
    def A1(self) -> float:
        """Cap-side piston area, m² (chamber 1, carries the driver's force)."""
        return math.pi / 4 * self.bore ** 2

    @property
    def A2(self) -> float:
        """Rod-side annulus area, m² (chamber 2)."""
        return math.pi / 4 * (self.bore ** 2 - self.rod ** 2)


@dataclass(frozen=True)
class Testbed:
    """A complete testbed. Hydraulics are added in :mod:`bbw_mj.hydraulics`."""

    name: str = option("short name of this testbed, used in logs and plots")
    geometry: Geometry
    inertia: Inertia
    cylinder: Cylinder
    description: str = option("free text", default="")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.inertia.pad_mass * self.geometry.r2 ** 2 >= self.inertia.I_pedal:
            raise ParameterError(
                "inertia.pad_mass", self.inertia.pad_mass,
                f"pad_mass < I_pedal / r2² = {self.inertia.I_pedal / self.geometry.r2 ** 2:.4g} kg",
                "the pad alone would exceed the lever's inertia")
        g, c = self.geometry, self.cylinder
        if g.s_k0 > c.stroke:
            raise ParameterError("geometry.s_k0", g.s_k0, f"0 <= s_k0 <= stroke = {c.stroke:g} m",
                                 "the rest position lies outside the stroke")
        if g.l_c0 <= g.s_k0:
            raise ParameterError("geometry.l_c0", g.l_c0, f"l_c0 > s_k0 = {g.s_k0:g} m",
                                 "the cylinder body length l_c0 − s_k0 must be positive")
        # Linkage checks over the whole travel range (import here: kinematics
        # depends on this module's types).
        from .kinematics import check_linkage
        check_linkage(self)

    def replace(self, **changes: float) -> "Testbed":
        """A copy with dotted fields changed, e.g. ``replace(**{"geometry.r1": 0.08})``."""
        return replace_fields(self, changes)


def replace_fields(obj, changes: dict):
    """``dataclasses.replace`` for dotted field paths into nested dataclasses."""
    direct, nested = {}, {}
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        if not any(f.name == head for f in dataclasses.fields(obj)):
            raise ParameterError(key, value, "a field of " + type(obj).__name__, "unknown field")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = value
    for head, sub in nested.items():
        direct[head] = replace_fields(getattr(obj, head), sub)
    return dataclasses.replace(obj, **direct)


def resolve_testbed_path(name_or_path: str | Path) -> Path:
    """A built-in testbed name (models/testbeds/NAME.toml) or a file path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or os.sep in str(name_or_path):
        return p
    builtin = models_dir() / "testbeds" / f"{name_or_path}.toml"
    if not builtin.exists():
        known = sorted(q.stem for q in (models_dir() / "testbeds").glob("*.toml"))
        raise ParameterError("testbed", str(name_or_path),
                             "a TOML path or one of: " + ", ".join(known), "unknown testbed")
    return builtin


def load_testbed(name_or_path: str | Path = "reference") -> Testbed:
    """Load and validate a testbed; errors name the file and the field."""
    return load_toml(Testbed, resolve_testbed_path(name_or_path))


def testbed_from_table(table: dict, file: str | None = None) -> Testbed:
    """Build a testbed from an already parsed TOML table (e.g. a log attachment)."""
    return from_toml_table(Testbed, table, file=file)
