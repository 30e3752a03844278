"""Parameters as data: field declarations, TOML I/O, testbeds, scenarios, settings, sensors.

Data and validation only: every error names the file, the field and the allowed range.
"""
