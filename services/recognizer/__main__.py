"""python -m services.recognizer == teleop recognizer."""

import sys

from services.cli import main_exit

main_exit(["recognizer", *sys.argv[1:]])
