"""The session recorder (`teleop record`) and replay (`teleop replay`): MCAP files Foxglove opens."""
