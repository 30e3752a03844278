"""Every figure (headless matplotlib), through the helpers of :mod:`.figure`.

A leaf: imports only the base modules, params, physics, feel and logs.
"""
