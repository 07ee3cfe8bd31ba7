"""Key-point tracking over a clip."""
from .result import CaptureResult
from .keypoints import track_contours, track_keypoints

__all__ = ["CaptureResult", "track_contours", "track_keypoints"]
