"""python -m services.recognizer == teleop recognizer."""

import sys

from services.cli import main

sys.exit(main(["recognizer", *sys.argv[1:]]))
