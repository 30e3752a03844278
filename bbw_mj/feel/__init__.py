"""The pedal feel: profiles (eq. 1 parameters), the online solver, fitting to a
measured record, and the reference generator (filtered derivatives, mapping to the piston).
"""
