"""MediaPipe Pose on a real photograph (skimage's astronaut): the seven nodes, where anatomy puts them."""

from __future__ import annotations

import numpy as np

from services.recognizer.perception.photo_stream import PhotoFrame, astronaut_bgr
from services.recognizer.perception.pose import POSE_LANDMARKS, PoseEstimator


def run(pose: PoseEstimator, image: np.ndarray, frames: int = 3) -> tuple[np.ndarray, np.ndarray]:
    for _ in range(frames):  # video mode: the first frame detects, the next ones track
        nodes, conf = pose.process(image)
    return nodes, conf


def test_seven_landmarks_on_a_real_photo(photo: PhotoFrame) -> None:
    with PoseEstimator() as pose:
        nodes, conf = run(pose, photo.image)
    assert nodes.shape == (7, 2) and nodes.dtype == np.float32
    assert np.isfinite(nodes).all(), f"missing landmarks: {nodes}"
    assert ((nodes >= 0) & (nodes <= 1)).all()
    left_shoulder, right_shoulder, right_elbow = nodes[0], nodes[1], nodes[2]
    # she faces the camera: her left shoulder is on the image's right
    assert left_shoulder[0] > right_shoulder[0] + 0.1
    assert right_elbow[1] > right_shoulder[1]  # elbow below the shoulder (y grows downwards)
    assert right_elbow[1] > left_shoulder[1]
    # fingers and wrist cluster together, below the elbow
    assert (nodes[3:, 1] > right_elbow[1]).all()
    assert np.linalg.norm(nodes[4:] - nodes[3], axis=1).max() < 0.15
    assert ((conf >= 0) & (conf <= 1)).all()
    assert conf[0] > 0.9 and conf[1] > 0.9


def test_raw_photo_shoulders_match_known_positions() -> None:
    """Measured when the environment was set up: on the bare 512x512 photo, shoulder 11 at x~0.60 and 12 at x~0.22."""
    with PoseEstimator(visibility_floor=0.0, drop_outside=False) as pose:
        nodes, _ = run(pose, astronaut_bgr())
    assert abs(nodes[0, 0] - 0.60) < 0.03 and abs(nodes[1, 0] - 0.22) < 0.03


def test_visibility_floor_and_frame_edge_turn_landmarks_into_nan() -> None:
    """The bare photo's hand lies below its edge: MediaPipe extrapolates it with low visibility."""
    image = astronaut_bgr()
    with PoseEstimator(visibility_floor=0.0, drop_outside=False) as pose:
        raw, conf = run(pose, image)
    with PoseEstimator(visibility_floor=0.0, drop_outside=True) as pose:
        inside, _ = run(pose, image)
    outside = (raw < 0).any(1) | (raw > 1).any(1)
    assert outside.any()  # the fingers are placed below the photo
    assert np.isnan(inside[outside]).all() and np.isfinite(inside[~outside]).all()
    floor = float(np.sort(conf)[3])  # above the visibility of the four least visible nodes
    with PoseEstimator(visibility_floor=floor + 1e-3, drop_outside=False) as pose:
        floored, conf2 = run(pose, image)
    dropped = conf2 < floor + 1e-3
    assert dropped.any() and np.isnan(floored[dropped]).all() and np.isfinite(floored[~dropped]).all()


def test_no_person_gives_all_nan() -> None:
    with PoseEstimator() as pose:
        nodes, conf = run(pose, np.full((480, 640, 3), 90, np.uint8), frames=2)
    assert np.isnan(nodes).all() and np.isnan(conf).all()


def test_landmark_indices_are_the_papers() -> None:
    assert POSE_LANDMARKS == (11, 12, 14, 16, 18, 20, 22)
