"""Offscreen frames: a framebuffer with the attachments surface.frag writes, read back as arrays.

:func:`render_offscreen` draws one frame of a :class:`~viewer.renderer.Renderer` and returns a
:class:`RenderResult` (rows flipped to row 0 = top); :func:`frame_time_ms` times frames the same way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import moderngl
import numpy as np

from viewer.renderer import BACKGROUND

if TYPE_CHECKING:
    from viewer.camera import OrbitCamera
    from viewer.renderer import Renderer
    from viewer.settings import RenderSettings
    from viewer.techniques import Technique

SURFACE_ID, PROBE_ID = 1.0, 2.0  # out_stats.a of surface.frag and probe.frag


@dataclass(frozen=True)
class RenderResult:
    """One offscreen frame, row 0 = top.

    Attributes
    ----------
    color : (h, w, 3) float32
        Display-encoded (sRGB) colour in [0, 1]; background ``BACKGROUND``.
    coverage : (h, w) bool
        Pixels the surface covers.
    samples : (h, w) float32
        Depth-map reads made by the fragment shader for the pixel (0 off the surface).
    depth : (h, w) float32
        Depth-map value at the final uv (0 off the surface).
    probe : (h, w) bool or None
        Pixels where the probe object is in front (all False without a probe; None = not read).
    strength : (h, w) float32 or None
        Parallax strength after the LOD fade (1 = full parallax, 0 = normal mapping; 0 off the surface).
    """

    color: np.ndarray
    coverage: np.ndarray
    samples: np.ndarray
    depth: np.ndarray
    probe: np.ndarray | None = None
    strength: np.ndarray | None = None

    @property
    def surface(self) -> np.ndarray:
        """(h, w) bool: pixels the surface itself covers (the coverage less the probe's)."""
        return self.coverage if self.probe is None else self.coverage & ~self.probe

    @property
    def mean_samples(self) -> float:
        """Mean depth-map reads per pixel of the surface (0 when none is covered)."""
        surface = self.surface
        return float(self.samples[surface].mean()) if surface.any() else 0.0


class OffscreenTarget:
    """A framebuffer with the colour (RGBA8) and statistics (RGBA32F) attachments surface.frag writes.

    Parameters
    ----------
    ctx : moderngl.Context
    size : (int, int)
        Width, height in pixels.
    """

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int]) -> None:
        self.ctx = ctx
        self.size = (int(size[0]), int(size[1]))
        self.color = ctx.texture(self.size, 4, dtype="f1")
        self.stats = ctx.texture(self.size, 4, dtype="f4")
        self.depth = ctx.depth_renderbuffer(self.size)
        self.fbo = ctx.framebuffer(color_attachments=[self.color, self.stats], depth_attachment=self.depth)

    def clear(self) -> None:
        """Bind the framebuffer and clear it to ``BACKGROUND`` (alpha 0: no coverage) and depth 1."""
        self.fbo.use()
        self.fbo.clear(*BACKGROUND, 0.0, depth=1.0)

    def read(self) -> RenderResult:
        """RenderResult of what is in the target (rows flipped to row 0 = top)."""
        w, h = self.size
        rgba = np.frombuffer(self.fbo.read(components=4, attachment=0, dtype="f1"), np.uint8).reshape(h, w, 4)[::-1]
        stats = np.frombuffer(self.fbo.read(components=4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)[::-1]
        coverage = rgba[:, :, 3] > 127
        probe = coverage & (stats[:, :, 3] > 0.5 * (SURFACE_ID + PROBE_ID))
        return RenderResult(
            color=rgba[:, :, :3].astype(np.float32) / 255.0,
            coverage=coverage,
            samples=np.where(coverage, stats[:, :, 0], 0.0).astype(np.float32),
            depth=np.where(coverage, stats[:, :, 1], 0.0).astype(np.float32),
            probe=probe,
            strength=np.where(coverage & ~probe, stats[:, :, 2], 0.0).astype(np.float32),
        )

    def release(self) -> None:
        """Free the framebuffer and its attachments."""
        if self.ctx.fbo is self.fbo:
            # Creating the next framebuffer re-binds the current one: it must not be a deleted name.
            self.ctx.detect_framebuffer(0).use()
        for obj in (self.fbo, self.color, self.stats, self.depth):
            obj.release()


def render_offscreen(
    renderer: Renderer,
    technique: str | Technique,
    camera: OrbitCamera,
    size: tuple[int, int],
    settings: RenderSettings | None = None,
    target: OffscreenTarget | None = None,
) -> RenderResult:
    """Draw one frame offscreen and read it back.

    Parameters
    ----------
    renderer : Renderer
    technique : str
    camera : OrbitCamera
    size : (int, int)
        Width, height in pixels.
    settings : RenderSettings, optional
    target : OffscreenTarget, optional
        Reused when given (must have ``size``).

    Returns
    -------
    RenderResult
    """
    own = target is None
    target = target or OffscreenTarget(renderer.ctx, size)
    try:
        target.clear()
        target.fbo.viewport = (0, 0, *target.size)
        renderer.draw(technique, camera, target.size[0] / target.size[1], settings)
        return target.read()
    finally:
        if own:
            target.release()


def frame_time_ms(
    renderer: Renderer,
    technique: str | Technique,
    camera: OrbitCamera,
    size: tuple[int, int],
    settings: RenderSettings | None = None,
    frames: int = 5,
    target: OffscreenTarget | None = None,
) -> float:
    """Median wall time of one frame, ms: clear + draw + ``glFinish``, after one warm-up frame.

    On a software rasteriser (llvmpipe) this is CPU time; on a GPU, GPU time plus submission.
    """
    own = target is None
    target = target or OffscreenTarget(renderer.ctx, size)
    try:
        times = []
        for i in range(int(frames) + 1):
            start = time.perf_counter()
            target.clear()
            renderer.draw(technique, camera, target.size[0] / target.size[1], settings)
            renderer.ctx.finish()
            if i:  # the first frame includes compilation and uploads
                times.append((time.perf_counter() - start) * 1000.0)
        return float(np.median(times))
    finally:
        if own:
            target.release()
