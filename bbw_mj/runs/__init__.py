"""A run: its specification, its execution into a folder, provenance and the HTML report.
"""
