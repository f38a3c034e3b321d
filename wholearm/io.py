"""Run folders: scenario.toml, run.npz and metrics.json (and traceback.txt after a bug).

:func:`write_run` writes a folder (also for a run that stopped early); each file is written
to a temporary name, fsync'ed and renamed (the folder fsync'ed after), with Ctrl-C and
SIGTERM held until the three are in place, so a folder never holds a half-written file. :func:`read_run` reads one back and refuses a folder that
is not a run folder, or whose files are corrupt, with a :class:`RunFolderError`.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from .exceptions import (
    RunFolderError,  # noqa: F401  (re-exported: wholearm.io.RunFolderError)
    ScenarioError,
    Terminated,
)
from .schema import finite

if TYPE_CHECKING:
    from .robot import Robot
    from .sim import RunResult

#: The files of a run folder.
RUN_FILES = ("scenario.toml", "run.npz", "metrics.json")

#: Arrays every run.npz holds, one row per control instant.
REQUIRED_ARRAYS = ("t", "q", "x_master", "x_slave")

#: Arrays that hold finite values only, where a run.npz holds them (the loop stops before
#: it records a non-finite state; a measurement, ``obstacle_measured``, may be NaN).
FINITE_ARRAYS = ("q", "v", "x_master", "x_slave", "obstacle_true")


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not finite(obj):
        return None
    return obj


def to_json(obj: Any, indent: int | None = None) -> str:
    """Strict JSON text of ``obj``: a non-finite float becomes ``null``, NumPy values plain."""
    return json.dumps(_clean(obj), indent=indent, allow_nan=False)


@contextlib.contextmanager
def held_sigint(first_raises: bool = False, sigterm: bool = False) -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) inside the block; deliver a held one to the old handler after.

    With ``first_raises`` the first Ctrl-C raises :class:`KeyboardInterrupt` at once (a
    simulation loop catches it and keeps its samples) and only later ones are held; they are
    dropped at the end. With ``sigterm`` SIGTERM is treated the same way, raising
    :class:`~wholearm.exceptions.Terminated` (a KeyboardInterrupt); a held SIGTERM is
    delivered again after the block, so a process whose SIGTERM kills it still dies, once
    its files are in place. Outside the main thread the block runs unguarded.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    state = {"raised": False, "held": 0, "term": 0}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        if first_raises and not state["raised"]:
            state["raised"] = True
            raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt
        state["term" if signum == signal.SIGTERM else "held"] += 1

    old = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal) if sigterm else None
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if sigterm:
            signal.signal(signal.SIGTERM, old_term)
    if first_raises:
        return
    if state["term"]:
        if callable(old_term):
            old_term(signal.SIGTERM, None)
        elif old_term == signal.SIG_DFL:
            os.kill(os.getpid(), signal.SIGTERM)  # the default: die, now that files are whole
    if state["held"]:
        if callable(old):
            old(signal.SIGINT, None)
        elif old != signal.SIG_IGN:
            raise KeyboardInterrupt


def prepare_out(out: str | Path) -> Path:
    """Create the output folder ``out`` (and parents) and check that it can be written to.

    Raises:
        RunFolderError: an empty path (it would be the current folder), an existing file,
            or a folder that cannot be made or written to.
    """
    if isinstance(out, str) and not out:
        raise RunFolderError("the output folder is an empty path; name a folder")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"cannot write to {out}: it is an existing file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise RunFolderError(f"cannot write to {out}: {exc.strerror or exc}") from None
    return out


def _replace(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Write ``path`` atomically: a temporary file in its folder, written and fsync'ed,
    renamed into place, then the folder fsync'ed, so that after a crash (or a power cut)
    ``path`` is either the old file or the whole new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename == str(tmp):  # name the file asked for
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    _fsync_dir(path.parent)


def _fsync_dir(d: Path) -> None:
    """Make a rename in ``d`` durable (where the platform can open a folder)."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text(path: str | Path, text: str) -> Path:
    """Write a text file atomically (temporary file, fsync, rename); returns its path."""
    path = Path(path)
    _replace(path, _writer(text.encode("utf-8")))
    return path


def _writer(data: bytes) -> Callable[[BinaryIO], object]:
    return lambda f: f.write(data)


def write_run(out: str | Path, scenario: dict, result: RunResult) -> Path:
    """Write a run folder; returns its path. Works for a run that stopped early.

    Raises:
        RunFolderError: ``out`` is an existing file or cannot be written.
    """
    import tomli_w

    out = prepare_out(out)
    sc = _drop_none(_clean(scenario))
    arrays: dict[str, Any] = dict(result.arrays)
    for k, v in result.diagnostics.items():
        arrays[f"diag_{k}"] = v
    texts = {"scenario.toml": tomli_w.dumps(sc),
             "metrics.json": to_json(result.metrics, indent=2) + "\n"}
    trace = getattr(result, "traceback", None)
    if trace:  # a run stopped by an unforeseen error: where it came from, for a bug report
        texts["traceback.txt"] = trace
    try:
        with held_sigint(sigterm=True):
            _replace(out / "run.npz", lambda f: np.savez_compressed(f, **arrays))
            for name, text in texts.items():
                _replace(out / name, _writer(text.encode("utf-8")))
            if not trace:  # a folder written again must not keep an older run's traceback
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(out / "traceback.txt")
    except OSError as exc:
        raise RunFolderError(f"cannot write the run folder {out}: {exc.strerror or exc}") \
            from None
    return out


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    if isinstance(d, list):
        return [_drop_none(v) for v in d]
    return d


def is_run_folder(d: str | Path) -> bool:
    """Whether ``d`` holds the three files of a run folder."""
    return all((Path(d) / f).is_file() for f in RUN_FILES)


def run_folders(d: str | Path) -> list[Path]:
    """The run folders directly inside ``d`` (a reproduce-paper folder), sorted by name."""
    d = Path(d)
    if not d.is_dir():
        return []
    return sorted(p for p in d.iterdir() if p.is_dir() and is_run_folder(p))


def read_run(run_dir: str | Path) -> tuple[dict, dict[str, np.ndarray], dict]:
    """Read a run folder: (scenario, arrays, metrics).

    Raises:
        RunFolderError: not a run folder (the message lists the runs of a folder of runs),
            or a file that is corrupt or lacks what a run holds; arrays of another length
            than ``t``, a ``t`` that does not increase, a non-finite state
            (:data:`FINITE_ARRAYS`), an obstacle radius that is not positive. Whether the
            arrays fit the run's robot is :func:`check_arrays`'s concern.
    """
    import tomllib

    d = Path(run_dir)
    if not d.is_dir():
        raise RunFolderError(f"run folder not found: {d}")
    for f in RUN_FILES:
        if not (d / f).is_file():
            inside = run_folders(d)
            if inside:
                names = ", ".join(p.name for p in inside)
                raise RunFolderError(f"{d} is a folder of runs, not a run folder; "
                                     f"pass one of its runs: {names}")
            raise RunFolderError(f"{d} is not a run folder: {f} is missing")
    try:
        scenario = tomllib.loads((d / "scenario.toml").read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{d / 'scenario.toml'} is not valid TOML: {exc}") from None
    arrays = _read_arrays(d / "run.npz")
    try:
        metrics = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{d / 'metrics.json'} is not valid JSON: {exc}") from None
    if not isinstance(metrics, dict):
        raise RunFolderError(f"{d / 'metrics.json'} does not hold a JSON object")
    return scenario, arrays, metrics


def run_robot(run_dir: str | Path, scenario: dict[str, Any]) -> Robot:
    """The robot a run simulated, from its scenario (as :func:`read_run` returns it).

    Raises:
        ScenarioError: the scenario has no robot table, or one that is invalid or names an
            unknown robot; ``key`` is the key at fault and the message names the file.
    """
    from .scenario import robot_from_config

    where = Path(run_dir) / "scenario.toml"
    table = scenario.get("robot")
    try:
        if not isinstance(table, dict):
            raise ScenarioError("robot", "missing; a run's scenario names its robot")
        return robot_from_config(table)
    except ScenarioError as exc:
        err = ScenarioError("", f"{where}: {exc}")
        err.key = exc.key
        raise err from None


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    import zipfile

    if not zipfile.is_zipfile(path):
        raise RunFolderError(f"{path} is not a .npz archive (not a zip file)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # a corrupt archive raises many kinds (zip, zlib, format, EOF)
        raise RunFolderError(f"{path} is not a readable .npz archive: {exc}") from None
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise RunFolderError(f"{path} lacks the arrays {', '.join(missing)}")
    t = arrays["t"]
    if t.ndim != 1 or not len(t) or not np.issubdtype(t.dtype, np.number) \
            or not np.all(np.isfinite(t)):
        raise RunFolderError(f"{path}: 't' must be a non-empty, finite 1-D time array")
    for k in REQUIRED_ARRAYS[1:]:
        a = arrays[k]
        if a.ndim != 2 or len(a) != len(t) or not np.issubdtype(a.dtype, np.number):
            raise RunFolderError(f"{path}: '{k}' must be numbers with one row per sample "
                                 f"({len(t)}), got shape {a.shape}")
    back = np.flatnonzero(~(np.diff(t) > 0))
    if back.size:
        j = int(back[0]) + 1
        raise RunFolderError(f"{path}: 't' must increase from sample to sample, but t[{j}] = "
                             f"{t[j]:g} s follows t[{j - 1}] = {t[j - 1]:g} s")
    for k in FINITE_ARRAYS:  # a run stops before it records a non-finite state
        a = arrays.get(k)
        if a is None:
            continue
        if not np.issubdtype(a.dtype, np.number) or a.ndim == 0 or len(a) != len(t):
            raise RunFolderError(f"{path}: '{k}' must be numbers with one row per sample "
                                 f"({len(t)}), got shape {a.shape}")
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if bad.any():
            j = int(np.argmax(bad))
            raise RunFolderError(f"{path}: '{k}' is not finite (NaN or inf) in {int(bad.sum())} "
                                 f"of its {len(a)} rows, the first at t = {t[j]:g} s")
    rad = arrays.get("obstacle_radius")
    if rad is not None and (rad.ndim != 1 or not np.issubdtype(rad.dtype, np.number)
                            or not np.all(np.isfinite(rad)) or np.any(rad <= 0)):
        raise RunFolderError(f"{path}: 'obstacle_radius' must be positive, finite radii [m], "
                             f"one per obstacle, got {rad.tolist()}")
    return arrays


def check_arrays(run_dir: str | Path, a: dict[str, np.ndarray], robot: Robot) -> None:
    """Refuse a run's arrays (as :func:`read_run` gives them) that do not belong to
    ``robot`` (before matplotlib or Pinocchio fail on them).

    A run without obstacle arrays gets empty ones (no obstacle).

    Raises:
        RunFolderError: q's columns are not the robot's joints, x_master's or x_slave's not
            its task axes, or the obstacles' arrays do not fit each other.
    """
    npz = Path(run_dir) / "run.npz"
    if a["q"].shape[1] != robot.n:
        raise RunFolderError(f"{npz}: 'q' has {a['q'].shape[1]} columns but the robot "
                             f"'{robot.name}' has {robot.n} joints")
    for k in ("x_master", "x_slave"):
        if a[k].shape[1] != robot.m:
            raise RunFolderError(f"{npz}: '{k}' has {a[k].shape[1]} columns but the task "
                                 f"space has {robot.m} axes")
    n = len(a["t"])
    a.setdefault("obstacle_radius", np.zeros(0))
    a.setdefault("obstacle_true", np.zeros((n, a["obstacle_radius"].size, 3)))
    ob, rad = a["obstacle_true"], a["obstacle_radius"]
    if rad.ndim != 1 or ob.shape != (n, rad.size, 3):
        raise RunFolderError(f"{npz}: 'obstacle_true' {ob.shape} does not fit {n} samples of "
                             f"{rad.size} obstacles")
    seg = a.get("obstacle_segment")
    if seg is not None and (seg.shape != (rad.size, 3) or not np.all(np.isfinite(seg))):
        raise RunFolderError(f"{npz}: 'obstacle_segment' {seg.shape} is not {rad.size} "
                             f"finite half-axes")
