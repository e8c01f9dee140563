"""Labels drawn on frames (Pillow) and the video files written: MP4 (imageio-ffmpeg) or GIF (Pillow).

Both libraries are the `video` extra (`pip install 'dcur-ros[video]'`), imported only when a
video is written, so `dcur` starts without them and says in one line what to install.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from dcur_ros.errors import DcurError

FORMATS = {".mp4": "mp4", ".gif": "gif"}
EXTRA = "pip install 'dcur-ros[video]' (imageio, imageio-ffmpeg, pillow)"
MP4_QUALITY = 8
"""imageio-ffmpeg's quality, 0 to 10 (libx264's constant rate factor, about 51 - 5 * quality)."""


def video_format(out: Path) -> str:
    """mp4 or gif, from the file name; a one-line DcurError for anything else."""
    fmt = FORMATS.get(Path(out).suffix.lower())
    if fmt is None:
        raise DcurError(f"--out {out}: write a .mp4 or a .gif file")
    return fmt


def _pillow() -> Any:
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ModuleNotFoundError:
        raise DcurError(f"drawing labels needs Pillow: {EXTRA}") from None
    return Image, ImageDraw, ImageFont


@cache
def _font(size: int) -> Any:
    _, _, ImageFont = _pillow()
    return ImageFont.load_default(size=size)


def label_frame(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """`frame` with `lines` written at its top left, white on a dark band."""
    Image, ImageDraw, _ = _pillow()
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image, "RGBA")
    font = _font(max(10, frame.shape[0] // 18))
    x = y = 4
    boxes = [draw.textbbox((x, 0), line, font=font) for line in lines]
    line_height = max(box[3] - box[1] for box in boxes) + 3
    width = max(box[2] for box in boxes) + 4
    draw.rectangle((0, 0, width, y + line_height * len(lines) + 2), fill=(0, 0, 0, 150))
    for line in lines:
        draw.text((x, y), line, font=font, fill=(255, 255, 255, 255))
        y += line_height
    return np.asarray(image)


class FrameWriter(Protocol):
    def append(self, frame: np.ndarray) -> None: ...


class _Mp4Writer:
    def __init__(self, out: Path, fps: float) -> None:
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401  (imageio's FFMPEG plugin needs its bundled binary)
        except ModuleNotFoundError as exc:
            raise DcurError(f"writing MP4 needs {exc.name}: {EXTRA}") from None
        # macro_block_size=1: the frames keep their size (check_request asks for even sizes).
        self.writer = imageio.get_writer(str(out), format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                         pixelformat="yuv420p", quality=MP4_QUALITY, macro_block_size=1)

    def append(self, frame: np.ndarray) -> None:
        self.writer.append_data(frame)

    def close(self) -> None:
        self.writer.close()


class _GifWriter:
    """Frames quantized to a palette of their own as they come (a byte a pixel), written at the end.

    Pillow merges a frame identical to the one before into it (the delay adds up), so a GIF may
    hold fewer frames than were appended, never a different motion.
    """

    def __init__(self, out: Path, fps: float) -> None:
        self.Image = _pillow()[0]
        self.out = out
        self.delay_ms = max(20, round(100 / fps) * 10)
        self.frames: list[Any] = []

    def append(self, frame: np.ndarray) -> None:
        self.frames.append(self.Image.fromarray(frame).quantize(colors=256))

    def close(self) -> None:
        if self.frames:
            first, *rest = self.frames
            first.save(self.out, save_all=True, append_images=rest, duration=self.delay_ms, loop=0)


@contextmanager
def open_writer(out: Path, fmt: str, fps: float) -> Iterator[FrameWriter]:
    """A writer of `fmt` frames to `out`, closed (and written) when the block ends without error."""
    writer = _Mp4Writer(out, fps) if fmt == "mp4" else _GifWriter(out, fps)
    try:
        yield writer
    except BaseException:
        if isinstance(writer, _Mp4Writer):
            writer.close()
        Path(out).unlink(missing_ok=True)
        raise
    writer.close()
