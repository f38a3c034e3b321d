"""MeshCat replay of a run folder (optional extra ``viz``).

- :mod:`wholearm.viz.scene`: :class:`Replay`, the animation of one run folder: the arm,
  the obstacles, the master's target, the trails and an optional ghost run.
- :mod:`wholearm.viz.html`: the self-contained page that plays it offline.
- :mod:`wholearm.viz.server`: a MeshCat server bound to 127.0.0.1, and the loop that serves
  a scene until Ctrl-C.

MeshCat is imported inside the functions only: ``import wholearm.viz`` never needs it.
"""

from ..exceptions import ParameterError, WholearmError
from ._common import (
    ARM_RGBA,
    BACKGROUND,
    BASE_RGBA,
    FIT_ASPECT,
    FOV_DEG,
    GHOST_DEPTH,
    GHOST_RGBA,
    GRID_RGBA,
    MASTER_RGBA,
    MAX_FRAMES,
    MEASURED_RGBA,
    OBSTACLE_RGBA,
    ROOT,
    TIP_TRAIL_RGBA,
    TRAIL_PIECES,
)
from .scene import Replay, load_replay
from .server import Server, run_viewer, serve

__all__ = [
    "ARM_RGBA", "BACKGROUND", "BASE_RGBA", "FIT_ASPECT", "FOV_DEG", "GHOST_DEPTH",
    "GHOST_RGBA", "GRID_RGBA", "MASTER_RGBA", "MAX_FRAMES", "MEASURED_RGBA", "OBSTACLE_RGBA",
    "ROOT", "TIP_TRAIL_RGBA", "TRAIL_PIECES", "ParameterError", "Replay", "Server",
    "WholearmError", "load_replay", "run_viewer", "serve",
]
