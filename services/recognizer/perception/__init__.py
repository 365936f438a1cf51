"""Perception: one camera frame in, the 8-node observation out (paper, Sections II.B and III.B).

MediaPipe Pose gives the seven upper-body landmarks (nodes 0-6) and an object detector (YOLO11
Nano, or a colour threshold) gives the sponge (node 7). `Perceiver` runs both concurrently on
one frame; `LatestFrameSlot` lets a service keep latency flat when perception is slower than the
camera; `teleop detector ...` builds, trains and evaluates the detector; `teleop extract` turns
recorded videos into keypoint sessions.
"""
