import sys

from pam_gym_cli.main import main

sys.exit(main())
