"""MediaPipe Pose (legacy solutions API, bundled full model) -> the seven upper-body nodes.

Runs in video mode (`static_image_mode=False`): after the first detection MediaPipe tracks the
person from frame to frame, which is both faster and steadier than detecting every frame. Only
`model_complexity=1` ships inside the wheel; the other two would be downloaded, so they are not
offered.

Each node is the landmark's normalised image (x, y) with its visibility as confidence. A landmark
becomes NaN when MediaPipe reports no person, when its visibility is below `visibility_floor`, or
(with `drop_outside`) when MediaPipe places it outside the image. About the floor: MediaPipe's
visibility is a learned guess of "in view and not occluded", and it is poorly calibrated: a
clearly visible wrist can score 0.3 while a hidden one still gets a plausible position. The floor
therefore only removes landmarks MediaPipe itself is doubtful about; 0 keeps everything it
reports, and the S-ST-GCN sees NaN (not detected) for the rest.
"""

from __future__ import annotations

import cv2
import numpy as np

# MediaPipe landmark index of each pose node, in NODE_NAMES order (docs/actions.md)
POSE_LANDMARKS: tuple[int, ...] = (11, 12, 14, 16, 18, 20, 22)


class PoseEstimator:
    """One MediaPipe Pose graph; call `process` from one thread at a time."""

    def __init__(
        self,
        visibility_floor: float = 0.05,
        drop_outside: bool = True,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
        static_image_mode: bool = False,
    ) -> None:
        import mediapipe as mp

        self.visibility_floor = visibility_floor
        self.drop_outside = drop_outside
        self._pose = mp.solutions.pose.Pose(
            static_image_mode=static_image_mode,
            model_complexity=1,
            smooth_landmarks=True,
            enable_segmentation=False,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )

    def process(self, image_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(nodes float32 [7, 2], confidence float32 [7]); all NaN when no person is found."""
        rgb = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2RGB)
        rgb.flags.writeable = False
        result = self._pose.process(rgb)
        nodes = np.full((len(POSE_LANDMARKS), 2), np.nan, np.float32)
        conf = np.full(len(POSE_LANDMARKS), np.nan, np.float32)
        if result.pose_landmarks is None:
            return nodes, conf
        lms = result.pose_landmarks.landmark
        for i, idx in enumerate(POSE_LANDMARKS):
            lm = lms[idx]
            conf[i] = lm.visibility
            if lm.visibility < self.visibility_floor:
                continue
            if self.drop_outside and not (0.0 <= lm.x <= 1.0 and 0.0 <= lm.y <= 1.0):
                continue
            nodes[i] = (lm.x, lm.y)
        return nodes, conf

    def close(self) -> None:
        self._pose.close()

    def __enter__(self) -> PoseEstimator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
