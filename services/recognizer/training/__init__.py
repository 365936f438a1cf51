"""The recognizer's offline lab: datasets, training, evaluation, ablation, robustness, calibration.

No module of the running service imports this package (tests/test_layering.py checks it); the
`teleop train/eval/...` subcommands load it lazily.
"""
