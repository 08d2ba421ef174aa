"""Rollout videos people can watch: H.264 mp4s (PyAV's bundled libx264; they play in browsers and
editors), each frame the panels of one control step side by side (the cameras, the polar flow) under
a caption bar, and the outcome held for a second at the end."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from dsdyn.io.artifacts import temp_sibling

FPS = 30  # DynBench's control rate: the video runs in real time
BAR = 22  # px of the caption bar above the panels


def _text(image: np.ndarray, text: str, at: tuple[int, int], size: float) -> None:
    """White text outlined in black (legible on any image)."""
    for colour, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(image, text, at, cv2.FONT_HERSHEY_SIMPLEX, size, colour, width, cv2.LINE_AA)


class H264File:
    """One H.264 (yuv420p) mp4, written under the stages' temporary name (`temp_sibling`: what a
    resume clears) and renamed into place by `close`; frames at pts = their index (1 / fps), the
    stream sized by the first. `options` are libx264's (crf, preset, g)."""

    def __init__(self, path: Path, fps: int, options: dict[str, str]):
        import av

        self.path, self.fps, self.options = Path(path), fps, options
        self.tmp = temp_sibling(self.path)
        self._container = av.open(str(self.tmp), mode="w", format="mp4")
        self.stream = None
        self.frames = 0

    def write(self, image: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame."""
        import av

        if self.stream is None:
            self.stream = self._container.add_stream("libx264", rate=self.fps)
            self.stream.height, self.stream.width = image.shape[:2]
            self.stream.pix_fmt = "yuv420p"
            self.stream.options = self.options
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts = self.frames
        for packet in self.stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> Path:
        """Flush the encoder, close the file and rename it into place."""
        if self.stream is not None:
            for packet in self.stream.encode():
                self._container.mux(packet)
        self._container.close()
        os.replace(self.tmp, self.path)
        return self.path

    def abandon(self) -> None:
        """Close and delete the partial file."""
        self._container.close()
        self.tmp.unlink(missing_ok=True)


class EpisodeVideo:
    """One episode's mp4, written to a temporary name and renamed by `finish` (a killed run leaves no
    file that looks complete). Panels are scaled up by `scale` (nearest neighbour: the pixels the
    policy saw); frames of different panel counts are padded to the first frame's width."""

    def __init__(self, path: Path, scale: int = 4, fps: int = FPS):
        self.path, self.scale, self.fps = Path(path), scale, fps
        self._file = H264File(self.path, fps, {"crf": "23", "preset": "veryfast"})
        self._last: tuple[dict[str, np.ndarray], str] | None = None

    def _frame(self, panels: dict[str, np.ndarray], caption: str, outcome: str = "") -> np.ndarray:
        tiles = []
        for name, panel in panels.items():
            tile = cv2.resize(panel, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_NEAREST)
            _text(tile, name, (4, tile.shape[0] - 6), 0.4)
            tiles.append(tile)
        height = max(t.shape[0] for t in tiles)
        body = np.concatenate([np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in tiles], axis=1)
        bar = np.full((BAR, body.shape[1], 3), 24, np.uint8)
        cv2.putText(bar, caption, (6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (235, 235, 235), 1, cv2.LINE_AA)
        if outcome:
            colour = (90, 220, 90) if outcome == "success" else (240, 90, 80)
            width = cv2.getTextSize(outcome, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0]
            at = (bar.shape[1] - width - 8, 15)
            cv2.putText(bar, outcome, at, cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
        frame = np.concatenate([bar, body])
        if self._file.stream is not None:  # the first frame's size throughout (a panel not there yet: padded)
            h, w = self._file.stream.height, self._file.stream.width
            frame = np.pad(frame, ((0, max(0, h - frame.shape[0])), (0, max(0, w - frame.shape[1])), (0, 0)))
            return np.ascontiguousarray(frame[:h, :w])
        return np.ascontiguousarray(frame[: frame.shape[0] // 2 * 2, : frame.shape[1] // 2 * 2])

    def add(self, panels: dict[str, np.ndarray], caption: str) -> None:
        """One control step: `panels` (H, W, 3) uint8 RGB by label, left to right, under `caption`."""
        self._file.write(self._frame(panels, caption))
        self._last = (panels, caption)

    def finish(self, outcome: str, hold_s: float = 1.0) -> Path:
        """The last step held `hold_s` with `outcome` in the bar; the file renamed into place."""
        if self._last is not None:
            last = self._frame(*self._last, outcome=outcome)
            for _ in range(max(1, round(hold_s * self.fps))):
                self._file.write(last)
        return self._file.close()

    def abandon(self) -> None:
        """Close and delete the partial file (an episode that failed)."""
        self._file.abandon()
