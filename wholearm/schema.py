"""One generic validator for typed, frozen configuration objects.

A configuration table is a frozen dataclass, a subclass of :class:`Section`, whose fields
say in their metadata how a value is checked (:func:`key`: a :class:`Spec`). One function,
:meth:`Section.from_table`, validates a TOML table against such a class: unknown keys,
types, sizes, ranges and choices, every error a :class:`~wholearm.exceptions.ScenarioError`
that names the exact key (``obstacle[1].radius``, ``controller.gradient_flow.gamma[2]``).
A class with rules across its keys adds them in its ``_base`` or ``_refine`` hook.

An avoidance method states its options as a subclass of :class:`Options` (with its
presets, if any). Library classes use :meth:`Options.resolve`, which raises a
:class:`~wholearm.exceptions.ParameterError` that names the option only; the scenario's
sections (:mod:`wholearm.config`) add the TOML path.

This module imports nothing of the package but its exceptions, so that the avoidance
methods can state their options with it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from .exceptions import ParameterError, ScenarioError

S = TypeVar("S", bound="Section")
O = TypeVar("O", bound="Options")  # noqa: E741

#: A gain or option given as one number or one number per joint, axis or link frame.
Gain = float | tuple[float, ...]
#: Rows [t, x, y] or [t, x, y, z] of a waypoint path.
Rows = tuple[tuple[float, ...], ...]

_REQUIRED: Any = dataclasses.MISSING


# -- how one value is checked -------------------------------------------------------------
@dataclass(frozen=True)
class Spec:
    """How the value of one key is checked and converted.

    ``kind``: ``"num"`` (a number), ``"int"``, ``"vec"`` (a list of numbers),
    ``"num_or_vec"``, ``"str"``, ``"bool"``, ``"rows"`` (waypoint rows) or ``"custom"``
    (``check(key, value)`` does it). ``per`` marks a list sized by the robot (``"joint"``,
    ``"axis"`` or ``"link"``), checked when the robot is known.
    """

    kind: str = "num"
    pos: bool = False
    nonneg: bool = False
    lo: float | None = None
    hi: float | None = None
    sizes: tuple[int, ...] | None = None
    nonempty: bool = False
    choices: Sequence[str] | Callable[[], Sequence[str]] | None = None
    per: str | None = None
    check: Callable[[str, Any], Any] | None = None
    #: ``(option, value)``: the key acts only when that option has that value (``">0"``:
    #: is positive); a documentation table may show ``-`` for it otherwise.
    when: tuple[str, str] | None = None

    def valid_choices(self) -> Sequence[str] | None:
        """The choices of a string key (computed on demand when given as a function)."""
        c = self.choices
        return c() if callable(c) else c


def key(kind: str = "num", default: Any = _REQUIRED, doc: str = "", **spec: Any) -> Any:
    """A dataclass field with its :class:`Spec` and a one-line meaning in its metadata."""
    meta = {"spec": Spec(kind, **spec), "doc": doc}
    return field(default=default, metadata=meta)


def finite(v: int | float) -> bool:
    """Whether a number is finite as a float (an integer beyond a float's range is not)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def count(what: str, value: Any, lo: int, hi: int | None = None, label: str = "") -> int:
    """``value`` as an integer in ``[lo, hi]``, or a ParameterError keyed ``what`` (its
    message names ``label``, default ``what``): a library constructor's count (grid
    samples, substeps, iterations). A float with an integral value (4.0) is taken; NaN, a
    fraction, a bool or an integer beyond ``hi`` is refused."""
    if isinstance(value, np.integer | np.floating):
        value = value.item()
    ok = not isinstance(value, bool) and isinstance(value, int | float) and finite(value) \
        and float(value).is_integer()
    v = int(value) if ok else None
    if v is None or v < lo or (hi is not None and v > hi):
        span = f"in [{lo}, {hi}]" if hi is not None else f"at least {lo}"
        raise ParameterError(f"{label or what} must be an integer {span}, got {value!r}",
                             parameter=what)
    return v


def _num(k: str, v: Any, s: Spec) -> float | int:
    if isinstance(v, list | tuple):
        raise ScenarioError(k, f"expected a number (one value, not a list), got {v!r}")
    if isinstance(v, np.integer | np.floating):
        v = v.item()  # a numpy scalar from the Python API (np.int64(3)) is its number
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError(k, f"expected a number, got {v!r}")
    if s.kind == "int" and not isinstance(v, int):
        raise ScenarioError(k, f"expected an integer, got {v!r}")
    if not finite(v):
        if isinstance(v, int):
            raise ScenarioError(k, f"must be finite, got an integer of {len(str(abs(v)))} "
                                "digits, beyond a float's range")
        raise ScenarioError(k, f"must be finite, got {v!r}")
    if s.pos and not v > 0:
        raise ScenarioError(k, f"must be positive, got {v!r}")
    if s.nonneg and v < 0:
        raise ScenarioError(k, f"must be non-negative, got {v!r}")
    if s.lo is not None and v < s.lo or s.hi is not None and v > s.hi:
        if s.lo is None:
            raise ScenarioError(k, f"must be at most {s.hi}, got {v!r}")
        raise ScenarioError(k, f"must lie in [{s.lo}, {s.hi}], got {v!r}")
    return int(v) if s.kind == "int" else float(v)


def _vec(k: str, v: Any, s: Spec) -> tuple[float, ...]:
    if not isinstance(v, list | tuple):
        raise ScenarioError(k, f"expected a list of numbers, got {v!r}")
    if s.sizes and len(v) not in s.sizes:
        want = " or ".join(str(n) for n in s.sizes)
        raise ScenarioError(k, f"expected {want} numbers, got {len(v)}")
    if s.nonempty and not v:
        raise ScenarioError(k, "expected a number or a non-empty list of numbers, got []")
    elem = dataclasses.replace(s, kind="num")
    return tuple(float(_num(f"{k}[{i}]", x, elem)) for i, x in enumerate(v))


def _rows(k: str, v: Any, s: Spec) -> Rows:
    if not isinstance(v, list | tuple) or not v:
        raise ScenarioError(k, "expected a non-empty list of rows [t, x, y]")
    row = Spec("vec", sizes=(3, 4))
    out = []
    for i, r in enumerate(v):
        out.append(_vec(f"{k}[{i}]", r, row))
        if len(out[i]) != len(out[0]):
            raise ScenarioError(f"{k}[{i}]", f"has {len(out[i])} numbers, row 0 has "
                                f"{len(out[0])}; every row is [t, x, y] or every row [t, x, y, z]")
    t = [r[0] for r in out]
    if any(b <= a for a, b in zip(t[:-1], t[1:], strict=False)) or t[0] < 0:
        raise ScenarioError(k, "row times must be non-negative and increasing")
    return tuple(out)


def check_value(k: str, v: Any, s: Spec) -> Any:
    """``v`` checked against ``s`` and converted (floats, tuples); errors name ``k``.

    A numpy array or scalar from the Python API counts as the list or number it holds."""
    if isinstance(v, np.ndarray | np.generic):
        v = v.tolist()
    if s.kind in ("num", "int"):
        return _num(k, v, s)
    if s.kind == "vec":
        return _vec(k, v, s)
    if s.kind == "num_or_vec":
        return _vec(k, v, s) if isinstance(v, list | tuple) else _num(k, v, s)
    if s.kind == "rows":
        return _rows(k, v, s)
    if s.kind == "bool":
        if not isinstance(v, bool):
            raise ScenarioError(k, f"expected true or false, got {v!r}")
        return v
    if s.kind == "str":
        if not isinstance(v, str):
            raise ScenarioError(k, f"expected a string, got {v!r}")
        choices = s.valid_choices()
        if choices is not None and v not in choices:
            raise ScenarioError(k, f"unknown value '{v}'; choices: {', '.join(choices)}")
        return v
    if s.kind == "custom" and s.check is not None:
        return s.check(k, v)
    raise TypeError(f"unknown kind of key: {s.kind!r}")


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def as_table(k: str, v: Any) -> dict[str, Any]:
    """``v``, which must be a table (a dict); the error names ``k``."""
    if not isinstance(v, dict):
        raise ScenarioError(k, f"expected a table, got {v!r}")
    return v


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


# -- a section: one table of the file ---------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Section:
    """A table of the scenario file; subclasses declare their keys with :func:`key`."""

    @classmethod
    def specs(cls) -> dict[str, Spec]:
        """The keys of this table and how each is checked, in order."""
        return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls) if "spec" in f.metadata}

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """The default of each key that has one."""
        return {f.name: f.default for f in dataclasses.fields(cls)
                if "spec" in f.metadata and f.default is not dataclasses.MISSING}

    @classmethod
    def from_table(cls: type[S], table: Any, where: str) -> S:
        """Validate the TOML table ``table`` found at ``where`` and fill the defaults."""
        t = as_table(where, table)
        specs = cls.specs()
        for k in t:
            if k not in specs:
                place = f"[{where}]" if where else cls._unnamed
                raise ScenarioError(_join(where, k), f"unknown key in {place}; valid keys: "
                                    f"{', '.join(sorted(specs))}")
        values = cls._base(t, where)
        for k, v in t.items():
            if k in values and k not in cls._refined:
                values[k] = check_value(_join(where, k), v, specs[k])
        cls._refine(values, t, where)
        for k, v in values.items():
            if v is _REQUIRED:
                raise ScenarioError(_join(where, k), "missing")
        return cls(**values)

    #: Keys that ``_refine`` checks itself.
    _refined: ClassVar[tuple[str, ...]] = ()
    #: How an error names the table when it has no key of its own.
    _unnamed: ClassVar[str] = "the top level"

    @classmethod
    def _base(cls, table: dict[str, Any], where: str) -> dict[str, Any]:
        """The values before the table's: the defaults, with every key present."""
        return {k: cls.defaults().get(k, _REQUIRED) for k in cls.specs()}

    @classmethod
    def _refine(cls, values: dict[str, Any], table: dict[str, Any], where: str) -> None:
        """Rules across keys; ``values`` holds the checked values and may be changed."""

    def to_dict(self) -> dict[str, Any]:
        """The resolved plain table: lists for tuples, keys left unset (None) omitted."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            out[f.name] = v.to_dict() if isinstance(v, Section) else _plain(v)
        return out


# -- the avoidance methods' option tables -----------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Options(Section):
    """The options of an avoidance method; a ``preset`` field selects one of ``presets``.

    ``presets`` maps a preset's name to the values it sets over the fields' defaults; the
    first preset is the default one. A method without presets declares no ``preset``.
    """

    presets: ClassVar[Mapping[str, Mapping[str, Any]]] = {}
    _unnamed: ClassVar[str] = "the options"

    @classmethod
    def _base(cls, table: dict[str, Any], where: str) -> dict[str, Any]:
        values = super()._base(table, where)
        if cls.presets:
            default = cls.defaults()["preset"]
            preset = table.get("preset", default)
            if not isinstance(preset, str) or preset not in cls.presets:
                raise ScenarioError(_join(where, "preset"), f"unknown preset '{preset}'; "
                                    f"choices: {', '.join(cls.presets)}")
            values.update(cls.presets[preset], preset=preset)
        return values

    @classmethod
    def from_table(cls: type[O], table: Any, where: str) -> O:
        """:meth:`Section.from_table`; an error about an option gets the note that
        :meth:`_error_note` gives for it (such as the unit the other options give it)."""
        try:
            return super().from_table(table, where)
        except ScenarioError as exc:
            name = (exc.key[len(where) + 1:] if where else exc.key).split("[")[0]
            note = cls._error_note(name, table) if isinstance(table, dict) else None
            if not note:
                raise
            msg = str(exc)[len(exc.key) + 2:] if exc.key else str(exc)
            raise ScenarioError(exc.key, f"{msg} ({note})") from None

    @classmethod
    def _error_note(cls, name: str, table: dict[str, Any]) -> str | None:
        """What an error about option ``name`` of ``table`` adds, or None."""
        return None

    @classmethod
    def per(cls, what: str) -> tuple[str, ...]:
        """The options given as a number or one value per ``what`` (joint, link)."""
        return tuple(k for k, s in cls.specs().items() if s.per == what)

    @classmethod
    def resolve(cls, options: Mapping[str, Any]) -> dict[str, Any]:
        """The options as a method's constructor takes them, checked and completed.

        Raises:
            ParameterError: the option at fault in ``parameter`` and in the message.
        """
        try:
            return cls.from_table(dict(options), "").to_dict()
        except ScenarioError as exc:
            raise ParameterError(str(exc), parameter=exc.key) from None


def option_key(default: Any = _REQUIRED, doc: str = "", *, per: str | None = None,
               **spec: Any) -> Any:
    """An avoidance option: a non-negative number, or one per joint or link (``per``)."""
    kind = "num_or_vec" if per else "num"
    return key(kind, default, doc, per=per, nonempty=bool(per), **{"nonneg": True, **spec})


def choice_key(choices: Sequence[str], default: Any = _REQUIRED, doc: str = "") -> Any:
    """An avoidance option that names one of ``choices``."""
    return key("str", default, doc, choices=tuple(choices))
