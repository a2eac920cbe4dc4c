"""The one place that creates OpenGL contexts: standalone (headless, EGL first) and windowed.

Every renderer in ``viewer`` takes a ``moderngl.Context`` made here, so the install hint for a
machine without a usable OpenGL lives in one message.
"""

from __future__ import annotations

from typing import Any

import moderngl

from pipeline.errors import UserError

GL_REQUIRE = 330
INSTALL_HINT = (
    "install an OpenGL 3.3 driver with EGL: on Debian/Ubuntu "
    "`apt-get install libegl1 libgl1-mesa-dri libegl-mesa0` (Mesa llvmpipe works without a GPU)"
)


def standalone_context(require: int = GL_REQUIRE) -> moderngl.Context:
    """A headless OpenGL context: EGL first (no display needed), then the platform default.

    Parameters
    ----------
    require : int
        Minimum GL version code (330 = OpenGL 3.3 core).

    Returns
    -------
    moderngl.Context

    Raises
    ------
    UserError
        When neither backend gives a context, naming what to install.
    """
    failures = []
    for backend in ("egl", None):
        try:
            if backend is None:
                return moderngl.create_standalone_context(require=require)
            return moderngl.create_standalone_context(backend=backend, require=require)
        except Exception as exc:  # glcontext raises plain Exception subclasses per backend
            failures.append(f"{backend or 'default'}: {exc}".strip())
    raise UserError(
        f"cannot create an OpenGL {require // 100}.{require % 100 // 10} context "
        f"({'; '.join(failures)}); {INSTALL_HINT}"
    )


def window_config_instance(
    config_cls: type, window: str = "pyglet", size: tuple[int, int] | None = None, backend: str | None = None
) -> Any:
    """Open a moderngl-window ``WindowConfig`` (its window and context) without entering the loop.

    Parameters
    ----------
    config_cls : type
        A ``moderngl_window.WindowConfig`` subclass.
    window : str
        moderngl-window backend: 'pyglet', 'glfw', ... or 'headless' (offscreen; then EGL).
    size : (int, int), optional
        Window size in pixels.
    backend : str, optional
        Context backend for the headless window ('egl' by default there).

    Returns
    -------
    moderngl_window.WindowConfig
    """
    import moderngl_window

    args = ["--window", window]
    if size is not None:
        args += ["--size", f"{int(size[0])}x{int(size[1])}"]
    if window == "headless":
        args += ["--backend", backend or "egl"]
    try:
        return moderngl_window.create_window_config_instance(config_cls, args=args)
    except UserError:
        raise
    except ImportError as exc:
        raise UserError(f"the {window!r} window backend is not installed ({exc}): pip install {window}") from exc
    except Exception as exc:  # window toolkits raise their own types (pyglet: NoSuchDisplayException)
        if window == "headless":
            raise UserError(f"cannot create a headless window ({exc}); {INSTALL_HINT}") from exc
        raise UserError(
            f"cannot open a {window} window ({type(exc).__name__}: {exc}); a window needs a "
            "display (and an OpenGL 3.3 driver); without one use `parallax render` or "
            "`parallax compare`"
        ) from exc


def gl_error(ctx: moderngl.Context) -> str:
    """The pending GL error of ``ctx`` as a string ('GL_NO_ERROR' when none); reading clears it."""
    return ctx.error
