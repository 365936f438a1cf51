"""python -m services.robot_side == teleop robot."""

import sys

from services.cli import main_exit

main_exit(["robot", *sys.argv[1:]])
