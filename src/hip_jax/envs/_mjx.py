"""MuJoCo MJX, imported first and once, without the two lines it prints when NVIDIA Warp (an
optional MJX backend hip_jax does not use) is not installed: ``Failed to import warp: ...`` and
``Failed to import mujoco_warp: ...``. Anything else printed during the import is passed on."""

import contextlib
import io
import sys

_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from mujoco import mjx  # noqa: F401
sys.stdout.write("".join(line for line in _printed.getvalue().splitlines(keepends=True)
                         if not line.startswith(_NOISE)))
