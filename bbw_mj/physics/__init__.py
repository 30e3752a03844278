"""Pure equations of the testbed: hydraulics, kinematics, filters, linearization,
the quasi-static plant.  No MuJoCo, no files, no printing.
"""
