"""m7 from Python: the same Rust code the vehicle runs.

- :class:`Log`: an MCAP log of a run, its topics as NumPy structured arrays.
- :func:`sim`: a game in this process, its summary as a dict.
- :mod:`m7.traj`: the minimum-time planner (``m7 traj``) on arrays.
- :mod:`m7.camera`: the camera model (project, undistort) of every perception stage.
- :mod:`m7.ukf`: the target tracker stepped on detections.
- :mod:`m7.vision`: the plate detector on a frame.
- :mod:`m7.report` (``python -m m7.report run.mcap -o DIR``): figures of a run.
- :mod:`m7.campaign` (``python -m m7.campaign --seeds 1-100 --ray -o DIR``): many games.

Errors of the core are :class:`M7Error` (a ``RuntimeError``) with the CLI's message.
"""

from ._m7 import M7Error, __version__
from .log import Log
from .game import sim
from . import camera, schema, traj, ukf, vision

__all__ = ["Log", "M7Error", "sim", "camera", "schema", "traj", "ukf", "vision", "__version__"]
