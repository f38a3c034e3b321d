"""MeshCat replay of a run folder (optional extra ``viz``).

- :mod:`wholearm.viz.scene`: :class:`Replay`, the animation of one run folder: the arm,
  the obstacles, the master's target, the trails and an optional ghost run.
- :mod:`wholearm.viz.html`: the self-contained page that plays it offline.
- :mod:`wholearm.viz.server`: a MeshCat server bound to 127.0.0.1, and the loop that serves
  a scene until Ctrl-C.

MeshCat is imported inside the functions only: ``import wholearm.viz`` never needs it.
"""

from ..exceptions import ParameterError, WholearmError
from . import _common
from ._common import *  # noqa: F403  (the colours and view constants)
from .scene import Replay, load_replay
from .server import Server, run_viewer, serve

__all__ = [
    *_common.__all__, "ParameterError", "Replay", "Server", "WholearmError", "load_replay",
    "run_viewer", "serve",
]
