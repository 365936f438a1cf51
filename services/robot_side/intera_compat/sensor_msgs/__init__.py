"""sensor_msgs messages (only inside `teleop intera-run`): services/robot_side/sdk/messages.py."""
