"""python -m services.recorder == teleop record."""

import sys

from services.cli import main_exit

main_exit(["record", *sys.argv[1:]])
