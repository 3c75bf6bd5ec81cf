"""The pam-gym command line, and nothing else.

It sits above pam_gym (the plant, environments and harness), controllers and pam_experiment
(the experiments): each subcommand in pam_gym_cli.commands defines its options and calls one
library function; the shared option types are in pam_gym_cli.options.
"""
