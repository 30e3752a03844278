"""The rig's sensors: :class:`Sensors` turns the true state into a
:class:`~bbw_mj.signals.Measurement` with the seeded errors of a
:class:`~bbw_mj.params.sensors.SensorConfig` (noise, quantization, clipping, delay).

The per-sample model is one compiled function, :func:`sensor_sample`, on a
read-only ``params`` array (:func:`sensor_params`), a ``state`` array (the
sample held for the delay, :func:`sensor_state`) and the addresses of a numpy
bit generator (:func:`bit_generator_pointers`); :class:`Sensors` calls it, and a
compiled driver calls the same function.  The noise is drawn from numpy's own
generator through its C interface (numba's port of ``Generator.normal``), so
the random stream is the one ``numpy.random.default_rng(seed).normal`` gives,
draw for draw, in the order: potentiometer, p1, p2, force.
"""

from __future__ import annotations

import ctypes

import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.random.distributions import random_normal

from bbw_mj.jit import jit
from bbw_mj.params.sensors import SensorConfig
from bbw_mj.signals import Measurement

# params slots (SI)
NOISY = 0          #: 1.0 unless the config is ideal (ideal: the readings pass through unclipped)
POT_NOISE = 1      #: rad, potentiometer noise sd (0: no draw)
PHI_QUANTUM = 2    #: rad, potentiometer step φ_max/(2^bits − 1) (0: not quantized)
PRESSURE_SD = 3    #: Pa, pressure noise sd (0: no draw)
FULL_SCALE = 4     #: Pa, pressure readings are clipped to [0, full scale]
FORCE_NOISE = 5    #: N, strain-gauge noise sd (0: no draw)
DELAY = 6          #: 1.0: the sample of the previous period is returned
N_PARAMS = 7

# state slots: the sample held for the one-period delay
HELD = 0           #: 1.0 once a sample is held
HELD_TIME = 1      #: s
HELD_PHI = 2       #: rad
HELD_P1 = 3        #: Pa
HELD_P2 = 4        #: Pa
HELD_FORCE = 5     #: N
N_STATE = 6

# bit-generator pointer slots (uint64, numpy's ``bit_generator.ctypes``)
BG_STATE = 0
BG_NEXT_UINT64 = 1
BG_NEXT_UINT32 = 2
BG_NEXT_DOUBLE = 3


def sensor_params(config: SensorConfig, phi_max: float) -> np.ndarray:
    """The ``params`` array of :func:`sensor_sample` for ``config`` (φ_max in rad)."""
    c = config
    p = np.zeros(N_PARAMS)
    p[NOISY] = 0.0 if c.ideal else 1.0
    p[POT_NOISE] = c.pot_noise
    p[PHI_QUANTUM] = phi_max / (2 ** c.pot_bits - 1) if c.pot_bits else 0.0
    p[PRESSURE_SD] = c.pressure_noise * c.pressure_full_scale
    p[FULL_SCALE] = c.pressure_full_scale
    p[FORCE_NOISE] = c.force_noise
    p[DELAY] = float(c.delay_samples)
    p.flags.writeable = False
    return p


def sensor_state() -> np.ndarray:
    """A fresh ``state`` array of :func:`sensor_sample` (nothing held)."""
    return np.zeros(N_STATE)


def bit_generator_pointers(generator: np.random.Generator) -> np.ndarray:
    """The addresses (state, next_uint64, next_uint32, next_double) of ``generator``'s
    bit generator as a uint64 array; the generator must outlive every use of them."""
    ct = generator.bit_generator.ctypes
    cast = ctypes.cast
    return np.array([ct.state_address,
                     cast(ct.next_uint64, ctypes.c_void_p).value,
                     cast(ct.next_uint32, ctypes.c_void_p).value,
                     cast(ct.next_double, ctypes.c_void_p).value], dtype=np.uint64)


@intrinsic
def _bit_generator(typingctx, state, next_uint64, next_uint32, next_double):
    """numba's bit-generator record from four uint64 addresses (no Python object)."""
    sig = types.NumPyRandomBitGeneratorType("bit_generator")(types.uint64, types.uint64,
                                                             types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        bg = cgutils.create_struct_proxy(signature.return_type)(context, builder)
        bg.parent = cgutils.get_null_value(bg.parent.type)
        bg.state_address = args[0]
        bg.state = args[0]
        bg.fnptr_next_uint64 = args[1]
        bg.fnptr_next_uint32 = args[2]
        bg.fnptr_next_double = args[3]
        bg.bit_generator = cgutils.get_null_value(bg.bit_generator.type)
        return bg._getvalue()
    return sig, codegen


@jit
def normal(rng, sd):
    """One draw of N(0, sd²) from the bit generator at ``rng`` (:func:`bit_generator_pointers`):
    the number ``Generator.normal(0.0, sd)`` gives, advancing the same state."""
    bg = _bit_generator(rng[BG_STATE], rng[BG_NEXT_UINT64], rng[BG_NEXT_UINT32],
                        rng[BG_NEXT_DOUBLE])
    return random_normal(bg, 0.0, sd)


@jit
def sensor_sample(params, state, rng, time, phi, p1, p2, force):
    """One sample of the sensors: (time, φ, p1, p2, F) read → the same, as measured.

    Noise (drawn in the order φ, p1, p2, F, only where its sd is nonzero), φ
    quantized to the nearest step (ties to even), pressures clipped to
    [0, full scale]; with the delay, the previous sample is returned (the first
    one at the first call).
    """
    if params[NOISY] != 0.0:
        sd = params[POT_NOISE]
        if sd != 0.0:
            phi += normal(rng, sd)
        q = params[PHI_QUANTUM]
        if q != 0.0:
            phi = (np.rint(phi / q) + 0.0) * q       # + 0.0: round(−0.4) is 0, not −0
        sd = params[PRESSURE_SD]
        if sd != 0.0:
            p1 += normal(rng, sd)
            p2 += normal(rng, sd)
        fs = params[FULL_SCALE]
        if 0.0 > p1:                                  # min(max(p, 0.0), fs), as Python's
            p1 = 0.0
        if fs < p1:
            p1 = fs
        if 0.0 > p2:
            p2 = 0.0
        if fs < p2:
            p2 = fs
        sd = params[FORCE_NOISE]
        if sd != 0.0:
            force += normal(rng, sd)
    if params[DELAY] != 0.0:
        held = state[HELD] != 0.0
        out = (state[HELD_TIME], state[HELD_PHI], state[HELD_P1], state[HELD_P2],
               state[HELD_FORCE])
        state[HELD] = 1.0
        state[HELD_TIME] = time
        state[HELD_PHI] = phi
        state[HELD_P1] = p1
        state[HELD_P2] = p2
        state[HELD_FORCE] = force
        if held:
            return out
    return time, phi, p1, p2, force


class Sensors:
    """Turns the true state into a :class:`Measurement` with the configured errors."""

    def __init__(self, config: SensorConfig, phi_max: float):
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        self.params = sensor_params(config, phi_max)
        self.state = sensor_state()
        self.rng_pointers = bit_generator_pointers(self.rng)
        self.phi_quantum = float(self.params[PHI_QUANTUM])
        self._ideal = config.ideal

    def sample(self, time: float, phi: float, p1: float, p2: float, force: float) -> Measurement:
        if self._ideal:                  # sensor_sample would pass the readings through
            return Measurement(time, phi, p1, p2, force)
        f = float
        return Measurement(*sensor_sample(self.params, self.state, self.rng_pointers,
                                          f(time), f(phi), f(p1), f(p2), f(force)))
