"""``python -m pam_gym``: the pam-gym command line, as the ``pam-gym`` script runs it.

The one file of pam_gym that reaches the command line above it (pam_gym_cli): Python runs it
for ``-m`` and never imports it with the package, so ``import pam_gym`` does not load the CLI.
"""

import sys

from pam_gym_cli.main import main

sys.exit(main())
