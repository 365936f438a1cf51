"""python -m services.operator_side == teleop operator."""

import sys

from services.cli import main_exit

main_exit(["operator", *sys.argv[1:]])
