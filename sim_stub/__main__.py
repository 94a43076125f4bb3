"""`python -m sim_stub [options]`: the same as `rovshield sim [options]`."""

import sys

from shield.cli import main

sys.exit(main(["sim", *sys.argv[1:]]))
