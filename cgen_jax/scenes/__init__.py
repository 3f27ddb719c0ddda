"""The robot scenes, one room each, on MuJoCo MJX and one top-down renderer.

- ``arm``: the PR2-style reaching scene (``sim``), its classical vision controller, which is
  also its demonstrator (``controller``), and the verification of a counterfactual image
  (``verify``: the image parsed back into a scene and executed in MJX).
- ``husky``: the Husky navigation scene (``sim``), its scripted demonstrator (``demos``), the
  learned MPC's closed loop (``controller``), the goals t_r (``goals``), the scene space a
  counterfactual deck is searched in and decoded from (``space``) and its verification by
  driving (``verify``).
- ``render``: the differentiable top-down renderer both scenes draw with; ``datasets``: both
  scenes' generated datasets (.npz); ``common``: matching objects between two scenes.

The generic modules (``nets``, ``losses``, ``train``, ``cgen``, ``search``, ``metrics``,
``robustness``) import no scene.
"""

import contextlib
import importlib
import io
import sys

# mujoco.mjx prints "Failed to import warp: ..." on import when its optional Warp backend is
# absent (it is not used here); keep that notice off stdout and pass on anything else.
with contextlib.redirect_stdout(io.StringIO()) as _out:
    from mujoco import mjx  # noqa: F401
sys.stdout.write("".join(line for line in _out.getvalue().splitlines(True)
                         if "import warp" not in line and "import mujoco_warp" not in line))

__all__ = ["arm", "husky", "render", "datasets", "common"]


def __getattr__(name):  # the modules load on first use: one of them does not pull in the rest
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
