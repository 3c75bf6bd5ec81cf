"""The ``pam-gym`` command line and the benchmark orchestration.

This package sits above both ``pam_gym`` (the plant, environments and harness)
and ``controllers``: it is the only place that imports the two together to run
jobs (``pam-gym bench``, ``tune``, ``compare``, ...). Each subcommand is a thin
shell over a Python function.
"""
