"""python -m services.operator_side == teleop operator."""

import sys

from services.cli import main

sys.exit(main(["operator", *sys.argv[1:]]))
