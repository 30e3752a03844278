"""bbw-mj: a MuJoCo simulator of a hydraulic brake-by-wire pedal simulator.

Implements "Nonlinear Control Design for Implementation of Specific Pedal
Feeling in Brake-By-Wire Car Design Concepts": the pedal-feel trajectory
generator (eq. 1), the testbed model (eqs. 2–7) and the feedback-linearizing
tracking controller (eqs. 8–18).  See README.md and docs/.
"""

__version__ = "0.1.0"
