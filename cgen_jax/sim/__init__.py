"""Simulated scenes in MuJoCo MJX, the top-down renderer, the scripted demonstrator, datasets."""

import contextlib
import io
import sys

# mujoco.mjx prints "Failed to import warp: ..." on import when its optional Warp backend is
# absent (it is not used here); keep that notice off stdout and pass on anything else.
with contextlib.redirect_stdout(io.StringIO()) as _out:
    from mujoco import mjx  # noqa: F401
sys.stdout.write("".join(line for line in _out.getvalue().splitlines(True)
                         if "import warp" not in line and "import mujoco_warp" not in line))

from cgen_jax.sim import demos, husky, render  # noqa: E402

__all__ = ["demos", "husky", "render"]
