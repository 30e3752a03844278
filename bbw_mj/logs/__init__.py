"""Files out of a run: MCAP logs (writer and reader), tables (CSV, Parquet), atomic writes.

A leaf: imports only the base modules, params, physics and feel.
"""
