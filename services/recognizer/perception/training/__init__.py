"""Perception's offline lab: the detector's synthetic dataset, training and evaluation, and
keypoint extraction from videos. The running perception stage never imports it
(tests/test_layering.py checks it).
"""
