"""What the scene, the page and the server share: colours, view constants, the MeshCat import."""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType

from ..exceptions import WholearmError

__all__ = [
    "ARM_RGBA", "BACKGROUND", "BASE_RGBA", "FIT_ASPECT", "FOV_DEG", "GHOST_DEPTH",
    "GHOST_RGBA", "GRID_RGBA", "MASTER_RGBA", "MAX_FRAMES", "MEASURED_RGBA", "OBSTACLE_RGBA",
    "ROOT", "TIP_TRAIL_RGBA", "TRAIL_PIECES",
]

#: Colours (RGBA in [0, 1]). A screenshot test looks for ARM_RGBA and OBSTACLE_RGBA.
ARM_RGBA = (0.10, 0.30, 0.90, 1.0)
BASE_RGBA = (0.25, 0.25, 0.28, 1.0)
GHOST_RGBA = (0.55, 0.55, 0.58, 0.35)
OBSTACLE_RGBA = (0.90, 0.05, 0.05, 1.0)
MEASURED_RGBA = (1.00, 0.80, 0.00, 1.0)
MASTER_RGBA = (0.00, 0.60, 0.20, 1.0)
TIP_TRAIL_RGBA = (1.00, 0.50, 0.00, 1.0)
GRID_RGBA = (0.80, 0.81, 0.84, 1.0)
BACKGROUND = ((1.0, 1.0, 1.0), (0.90, 0.91, 0.93))  # top, bottom

#: Scene root under MeshCat's ``/meshcat``.
ROOT = "wholearm"
#: Vertical field of view of the camera [deg] and the window aspect the view is fitted to.
FOV_DEG = 30.0
FIT_ASPECT = 4.0 / 3.0
#: The ghost is drawn this far behind the task plane [m] so the live arm stays in front.
GHOST_DEPTH = 0.03
#: Upper bound on animation frames (use a lower fps or a higher speed beyond it).
MAX_FRAMES = 100_000
#: Trails are split in at most this many pieces, each shown once its end time is reached.
TRAIL_PIECES = 200

INSTALL = 'the viewer needs meshcat: pip install "wholearm[viz]"'


def require_meshcat() -> ModuleType:
    """Import MeshCat, or raise WholearmError naming the extra to install."""
    try:
        import meshcat
        import meshcat.animation
        import meshcat.commands
        import meshcat.geometry
    except ImportError:
        raise WholearmError(INSTALL) from None
    return meshcat


def hex_color(rgba: Sequence[float]) -> int:
    """``0xRRGGBB`` of an RGB(A) colour in [0, 1]."""
    r, g, b = (int(round(255 * float(c))) for c in rgba[:3])
    return (r << 16) + (g << 8) + b
