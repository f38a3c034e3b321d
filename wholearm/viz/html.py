"""The HTML export: a self-contained page that plays MeshCat commands, offline.

The page inlines MeshCat's viewer and the scene's commands (msgpack, base64), so it needs
neither a server nor the network. It opens paused at a run time when its address ends with
``#t=SECONDS``.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..exceptions import WholearmError
from ._common import require_meshcat


def page(commands: Sequence[Any], *, title: str, start: float, speed: float,
         at: float | None = None, play: bool = True) -> str:
    """The page that plays ``commands`` (MeshCat command objects, the animation last).

    Args:
        commands: the scene's commands, as :meth:`wholearm.viz.Replay.commands` gives them.
        title: the page's title.
        start: the run time of the animation's first frame [s].
        speed: run seconds per second of playback.
        at: open paused at this run time [s] (the page's ``#t=SECONDS`` does the same).
        play: start playing when the page opens (ignored with ``at``).

    """
    import umsgpack

    mc = require_meshcat()
    js = (Path(str(mc.__file__)).parent / "viewer" / "dist" / "main.min.js").read_text("utf-8")
    cmds = [base64.b64encode(umsgpack.packb(c.lower())).decode("ascii") for c in commands]
    at_js = "null" if at is None else repr(float(at))
    return _PAGE.format(
        title=title,
        mainjs=js.replace("</script", "<\\/script"),
        commands=",\n".join(f'"{c}"' for c in cmds),
        start=repr(float(start)), speed=repr(float(speed)), at=at_js,
        play="true" if play else "false",
    )


def write(path: str | Path, text: str) -> Path:
    """Write a page to ``path`` (making its folder); returns the path.

    Raises:
        WholearmError: the path cannot be written.
    """
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise WholearmError(f"cannot write {p}: {exc.strerror}") from None
    return p


def iframe(document: str, height: int = 480) -> Any:
    """A page in an ``<iframe srcdoc>`` for a notebook (an ``IPython.display.HTML``)."""
    from html import escape

    from IPython.display import HTML

    doc = escape(document, quote=True)
    return HTML(f'<div style="width: 100%; height: {int(height)}px; resize: both; '
                f'overflow: hidden"><iframe srcdoc="{doc}" style="width: 100%; '
                'height: 100%; border: none"></iframe></div>')


_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style></head>
<body>
<div id="meshcat-pane"></div>
<script>
{mainjs}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var wholearmCommands = [
{commands}
];
function wholearmBytes(s) {{
  var b = atob(s), a = new Uint8Array(b.length);
  for (var i = 0; i < b.length; i++) a[i] = b.charCodeAt(i);
  return a;
}}
wholearmCommands.forEach(function (c) {{
  try {{ viewer.handle_command_bytearray(wholearmBytes(c)); }}
  catch (e) {{ console.error("wholearm replay: a scene command failed:", e); }}
}});
var wholearmReplay = {{start: {start}, speed: {speed}, at: {at}, play: {play}}};
function wholearmSeek(t) {{
  var clip = Math.max(0, (t - wholearmReplay.start) / wholearmReplay.speed);
  viewer.animator.pause();
  viewer.animator.seek(clip);
  viewer.animator.display_progress(clip);
}}
(function () {{
  var m = /[#&]t=([-+0-9.eE]+)/.exec(window.location.hash);
  if (m) wholearmSeek(parseFloat(m[1]));
  else if (wholearmReplay.at !== null) wholearmSeek(wholearmReplay.at);
  else if (!wholearmReplay.play) wholearmSeek(wholearmReplay.start);
}})();
</script>
</body>
</html>
"""
