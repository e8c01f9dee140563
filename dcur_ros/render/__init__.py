"""Videos of what was learned: trained policies' deterministic episodes, side by side.

- `dcur_ros.render.headless`: the OpenGL MuJoCo renders with (EGL, then OSMesa; never a window),
  chosen in child processes before mujoco is imported here.
- `dcur_ros.render.video`: the episodes (same start states for every policy), tiled and labelled
  (`render_video`).
- `dcur_ros.render.writers`: labels (Pillow) and the files: MP4 (imageio-ffmpeg) or GIF (Pillow).

Importing this package imports none of them, so `dcur --help` stays fast.
"""
