"""The three services of the teleoperation system (operator side, recognizer, robot side) and the `teleop` CLI."""
