"""The object node's detector: synthetic data, ultralytics training, and the two run-time backends."""
