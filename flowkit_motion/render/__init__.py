"""Stick-figure rendering of motions: GIF / MP4 animations and PNG filmstrips (headless)."""

from flowkit_motion.render.files import load_for_render
from flowkit_motion.render.stick import (
    as_motion_list,
    project,
    render_animation,
    render_filmstrip,
    render_gif,
    render_mp4,
)

__all__ = [
    "load_for_render",
    "render_gif",
    "render_mp4",
    "render_animation",
    "render_filmstrip",
    "project",
    "as_motion_list",
]
