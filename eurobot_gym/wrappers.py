"""Wrappers for the mission env: a RecordVideo that keeps the motion inside each option."""

from __future__ import annotations

from gymnasium.wrappers import RecordVideo

__all__ = ["RecordOptionVideo"]


class RecordOptionVideo(RecordVideo):
    """Gymnasium's RecordVideo, fed with every frame the env rendered during an option.

    RecordVideo takes one frame per ``step``; one step of this env is a whole
    option (seconds of driving). This subclass appends the env's
    ``option_frames`` (10 Hz of sim time, with the belief overlays) before the
    frame of the decision itself, so a video shows the robot move. Use with
    ``render_mode="rgb_array"``; every RecordVideo argument applies.
    """

    def _capture_frame(self) -> None:
        if self.recording:
            for frame in getattr(self.env.unwrapped, "option_frames", []):
                self.recorded_frames.append(frame)
        super()._capture_frame()
