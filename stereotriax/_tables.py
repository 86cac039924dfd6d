"""Declared tables of the configuration files, and the checks they imply.

A :class:`Table` lists its :class:`Key` s; each key states its TOML type, its range or
choices, its default and what it means, once. Reading a table (:meth:`Table.read`)
refuses unknown keys (naming the valid ones), missing required keys, and any value of
the wrong type or out of range, with a message naming the key with its table, the
value, what was expected and how to fix it; the documentation's reference of the keys
(:meth:`Table.markdown`) is written from the same declarations. The tables themselves
are declared in :mod:`stereotriax._schema`; ``check_keys`` is public in
:mod:`stereotriax.config`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import inspect
import math
import re
from dataclasses import dataclass

from stereotriax._validation import parse_datetime
from stereotriax.errors import ConfigurationError

#: A key that must be given (no default).
REQUIRED = "required"

KINDS = (
    "boolean",
    "integer",
    "number",
    "string",
    "path",
    "paths",
    "colour",
    "datetime",
    "list",
    "table",
    "tables",
)


def check_keys(table: dict, valid, where: str) -> None:
    """Refuse keys of a configuration table that are not in ``valid``.

    A misspelt key (``chekpoint``, ``clock_ofset``) must not be ignored silently: the
    message names the table, the unknown keys and every valid one.

    Parameters
    ----------
    table
        The parsed TOML table.
    valid
        The keys the table may hold.
    where
        How the message names the table, e.g. ``"[output]"`` or ``"faces[0].cameras[1]"``.
    """
    if not isinstance(table, dict):
        raise ConfigurationError(
            f"{where} = {_shown(table)}: expected a table (key = value lines under "
            f"[{where.strip('[]')}], or {{ key = value, ... }})"
        )
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise ConfigurationError(
            f"{where} has unknown key(s) {unknown}; valid keys are {sorted(valid)}"
        )


def _shown(value) -> str:
    """A value as the message shows it: as TOML writes it, and its TOML type."""
    return f"{_toml(value)} ({_toml_type(value)})"


_TOML_TYPES = (
    (bool, "a boolean"),  # before int: a bool is an int
    (int, "an integer"),
    (float, "a number"),
    (str, "a string"),
    (list, "a list"),
    (dict, "a table"),
    ((_dt.datetime, _dt.date, _dt.time), "a date-time"),
)


def _toml_type(value) -> str:
    return next((name for kind, name in _TOML_TYPES if isinstance(value, kind)), "a value")


@dataclass(frozen=True, kw_only=True)
class Key:
    """One key of a configuration table: its type, range, default and meaning.

    Parameters
    ----------
    name
        The key as written in the file.
    kind
        Its TOML type, one of :data:`KINDS`: ``"boolean"``; ``"integer"``; ``"number"``
        (an integer or a float, finite; read as float); ``"string"``; ``"path"`` (a
        non-empty string, relative to the configuration file); ``"paths"`` (a path or
        a list of them); ``"colour"`` (a colour name or ``[r, g, b]``); ``"datetime"``
        (a TOML date-time or an ISO 8601 string); ``"list"`` (of ``item`` values);
        ``"table"`` (checked by ``table``); ``"tables"`` (an array of tables, each
        checked by ``table``).
    doc
        What it means, for the messages and the reference in the docs.
    default
        The value when the key is absent; :data:`REQUIRED` for a key that must be
        given; None for an optional key without default (absent: not given). For a
        table whose keys are a class's options, leave it None: the class's own default
        applies and the docs show it.
    low, high, low_open, high_open
        The range of a number or integer (or of a list's items): ``low <= v <= high``,
        or strict on an open side.
    choices
        The values allowed (strings, or integers); for a ``"colour"``, the names it
        may be (besides ``[r, g, b]``).
    unit
        The unit of a number, for the messages and the docs.
    item
        For ``"list"``: the key every item must satisfy.
    length, min_length
        For ``"list"``: its exact length, or its shortest.
    table
        For ``"table"`` and ``"tables"``: the :class:`Table` of the sub-table.
    or_false
        ``false`` is accepted too, read as None (``report = false``: no report).
    """

    name: str
    kind: str
    doc: str
    default: object = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    unit: str = ""
    item: Key | None = None
    length: int | None = None
    min_length: int | None = None
    table: Table | None = None
    or_false: bool = False

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}; got {self.kind!r}")
        if self.kind == "list" and self.item is None:
            raise ValueError(f"key {self.name!r}: a list needs its item key")
        if self.kind in ("table", "tables") and self.table is None:
            raise ValueError(f"key {self.name!r}: a {self.kind} needs its Table")

    @property
    def required(self) -> bool:
        return isinstance(self.default, str) and self.default == REQUIRED

    # --- what is expected, in words ---------------------------------------------------

    def _range(self) -> str:
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            if not self.low_open and not self.high_open:
                return f" from {lo:g} to {hi:g}"
            left = ">" if self.low_open else ">="
            right = "<" if self.high_open else "<="
            return f" {left} {lo:g} and {right} {hi:g}"
        if lo is not None:
            return f" {'>' if self.low_open else '>='} {lo:g}"
        if hi is not None:
            return f" {'<' if self.high_open else '<='} {hi:g}"
        return ""

    def expected(self) -> str:
        """What the key accepts, in words (``"an integer >= 2"``)."""
        unit = f" ({self.unit})" if self.unit else ""
        if self.choices is not None and self.kind != "colour":
            text = "one of " + ", ".join(_toml(c) for c in self.choices)
            if self.kind == "list":
                text = f"a list of values, each {text}"
        elif self.kind == "boolean":
            text = "true or false"
        elif self.kind == "integer":
            text = f"an integer{self._range()}"
        elif self.kind == "number":
            text = f"a number{self._range()}{unit}"
            unit = ""
        elif self.kind == "string":
            text = "a non-empty string"
        elif self.kind == "path":
            text = "a path (a string, relative to the configuration file)"
        elif self.kind == "paths":
            text = "a path or a list of paths (files, folders or glob patterns)"
        elif self.kind == "colour":
            names = ", ".join(_toml(n) for n in self.choices or ())
            text = f"a colour name ({names}) or [r, g, b] (0-1 or 0-255)"
        elif self.kind == "datetime":
            text = 'a date-time (e.g. 2026-03-01T10:00:00 or "2026-03-01 10:00:00.250")'
        elif self.kind == "list":
            n = self.length
            count = f"{n} " if n is not None else ""
            least = f" (at least {self.min_length})" if self.min_length else ""
            text = f"a list of {count}values{least}, each {self.item.expected()}"
        elif self.kind == "table":
            text = "a table"
        else:
            text = "an array of tables"
        if self.or_false:
            text += ", or false"
        return text + (unit if self.kind != "list" else "")

    # --- checking one value -----------------------------------------------------------

    def read(self, value, where: str):
        """``value`` checked and converted, or a ConfigurationError naming ``where``."""
        if self.or_false and value is False:
            return None
        try:
            return self._read(value, where)
        except _Bad as bad:
            raise ConfigurationError(
                f"{where} = {_shown(value)}: expected {self.expected()}{bad.hint}"
            ) from None

    def _read(self, value, where: str):
        kind = self.kind
        if kind == "boolean":
            if not isinstance(value, bool):
                raise _Bad(_quoted_hint(value, ("true", "false")))
            return value
        if kind in ("integer", "number"):
            return self._read_number(value)
        if kind in ("string", "path"):
            if not isinstance(value, str) or not value.strip():
                raise _Bad()
            self._check_choice(value)
            return value
        if kind == "paths":
            items = [value] if isinstance(value, str) else value
            if not (isinstance(items, list) and items):
                raise _Bad()
            if not all(isinstance(v, str) and v.strip() for v in items):
                raise _Bad()
            return list(items)
        if kind == "colour":
            return _read_colour(value, self.choices)
        if kind == "datetime":
            return _read_datetime(value)
        if kind == "list":
            return self._read_list(value, where)
        if kind == "table":
            return self.table.read(value, where)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise _Bad(f"; write each as a [[{where.strip('[]')}]] table")
        return [self.table.read(v, f"{where}[{i}]") for i, v in enumerate(value)]

    def _check_choice(self, value) -> None:
        if self.choices is not None and value not in self.choices:
            close = [c for c in self.choices if str(c).lower() == str(value).lower()]
            raise _Bad(f" (did you mean {_toml(close[0])}?)" if close else "")

    def _read_number(self, value):
        integer = self.kind == "integer"
        ok = isinstance(value, int) if integer else isinstance(value, int | float)
        if isinstance(value, bool) or not ok:
            hint = ""
            if integer and isinstance(value, float) and value.is_integer():
                hint = f" (write {int(value)}, without a decimal point)"
            elif isinstance(value, str):
                hint = _number_hint(value)
            raise _Bad(hint)
        if not integer and not math.isfinite(value):
            raise _Bad()
        self._check_choice(value)
        lo, hi = self.low, self.high
        if lo is not None and (value <= lo if self.low_open else value < lo):
            raise _Bad()
        if hi is not None and (value >= hi if self.high_open else value > hi):
            raise _Bad()
        return int(value) if integer else float(value)

    def _read_list(self, value, where: str):
        if not isinstance(value, list):
            hint = ""
            if isinstance(value, str) and self.item.kind == "string":
                hint = f' (write ["{value}"])'
            raise _Bad(hint)
        if self.length is not None and len(value) != self.length:
            raise _Bad(f" (it has {len(value)})")
        if self.min_length is not None and len(value) < self.min_length:
            raise _Bad(f" (it has {len(value)})")
        if self.choices is not None:
            for v in value:
                self._check_choice(v)
            return list(value)
        out = []
        for i, v in enumerate(value):
            try:
                out.append(
                    None if self.item.or_false and v is False else self.item._read(v, where)
                )
            except _Bad:
                raise _Bad(f" (item {i + 1} is {_toml(v)})") from None
        return out

    # --- the reference in the docs ------------------------------------------------------

    def default_text(self, cls=None) -> str:
        """The default as the docs show it."""
        if self.required:
            return "required"
        default = self.default
        if default is None and cls is not None:
            default = _class_default(cls, self.name)
        if default is None or default is inspect.Parameter.empty:
            return ""
        return f"`{_toml(default)}`"


class _Bad(Exception):
    """A value that does not fit its key (internal: Key.read words the message)."""

    def __init__(self, hint: str = ""):
        super().__init__(hint)
        self.hint = hint


def _toml(value) -> str:
    """A value as TOML writes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    return repr(value) if isinstance(value, float) else str(value)


def _quoted_hint(value, words) -> str:
    if isinstance(value, str) and value.strip().lower() in words:
        return f" (write {value.strip().lower()}, without quotes: a quoted word is a string)"
    return ""


def _number_hint(value: str) -> str:
    try:
        float(value)
    except ValueError:
        return ""
    return f" (write {value.strip()}, without quotes: a quoted number is a string)"


def _read_colour(value, names):
    if isinstance(value, str):
        if names is not None and value not in names:
            raise _Bad()
        return value
    if not (isinstance(value, list) and len(value) == 3):
        raise _Bad()
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
        raise _Bad()
    if not all(math.isfinite(v) and 0 <= v <= 255 for v in value):
        raise _Bad()
    return tuple(float(v) for v in value)


def _read_datetime(value):
    if isinstance(value, _dt.time | bool):
        raise _Bad(" (a date is needed too)")
    try:
        return parse_datetime(value)
    except ValueError:
        raise _Bad() from None


def _class_default(cls, name: str):
    if dataclasses.is_dataclass(cls):
        for f in dataclasses.fields(cls):
            if f.name == name:
                return f.default if f.default is not dataclasses.MISSING else None
        return None
    param = inspect.signature(cls.__init__).parameters.get(name)
    return None if param is None else param.default


def _param_doc(cls, name: str) -> str:
    """First sentence of the numpydoc entry for parameter ``name`` of ``cls``."""
    doc = inspect.getdoc(cls) or ""
    lines = doc.splitlines()
    for i, line in enumerate(lines):
        head = line.split(" : ")[0]
        if line and not line[0].isspace() and name in [h.strip() for h in head.split(",")]:
            body = []
            for nxt in lines[i + 1 :]:
                if nxt and not nxt[0].isspace():
                    break
                body.append(nxt.strip())
            text = " ".join(body).strip()
            end = re.search(r"\.(\s|$)", text)
            return text[: end.start() + 1] if end else text
    return ""


def init_keys(cls) -> set:
    """The keyword options of a class's constructor."""
    if dataclasses.is_dataclass(cls):
        return {f.name for f in dataclasses.fields(cls) if f.init}
    return set(inspect.signature(cls.__init__).parameters) - {"self"}


@dataclass(frozen=True, kw_only=True)
class Table:
    """A table of a configuration file: its keys, and what it is for.

    Parameters
    ----------
    name
        How the messages and the docs name it (``"[test]"``, ``"[[faces.cameras]]"``).
    keys
        Its :class:`Key` s.
    doc
        One sentence: what the table describes.
    cls
        The class whose options the table holds (``TargetGrid``, ``HybridTracker``):
        the docs show that class's defaults, and the meaning of a key declared
        without one is the first sentence of the class's docstring for it; a test
        checks that the keys are its options.
    root
        The file itself (its keys are the top-level sections).
    """

    name: str
    keys: tuple[Key, ...]
    doc: str = ""
    cls: type | None = None
    root: bool = False

    @property
    def names(self) -> set:
        """The keys the table may hold."""
        return {k.name for k in self.keys}

    def key(self, name: str) -> Key:
        """The declaration of key ``name``."""
        for k in self.keys:
            if k.name == name:
                return k
        raise KeyError(f"{self.name} declares no key {name!r}")

    def read(self, raw, where: str | None = None) -> dict:
        """The table checked key by key, with its defaults filled in.

        Parameters
        ----------
        raw
            The parsed TOML table.
        where
            How messages name it (default ``name``; e.g. ``"faces[1]"`` for one entry
            of an array of tables).

        Returns
        -------
        dict
            Every given key, checked and converted (numbers as float, lists as lists),
            plus each absent key that has a default.

        Raises
        ------
        ConfigurationError
            An unknown key (naming the valid ones), a missing required key, or a value
            of the wrong type or out of range (naming the key, the value and what was
            expected).
        """
        where = where or self.name
        if self.root and isinstance(raw, dict) and set(raw) - self.names:
            raise ConfigurationError(
                f"unknown section(s) {sorted(set(raw) - self.names)}; valid sections are "
                f"{sorted(self.names)}"
            )
        check_keys(raw, self.names, where)
        out = {}
        for k in self.keys:
            if k.name in raw:
                out[k.name] = k.read(raw[k.name], self._where(where, k))
            elif k.required:
                raise ConfigurationError(f"{where} needs '{k.name}' ({k.expected()}): {k.doc}")
            elif k.default is not None:
                out[k.name] = k.default
        return out

    def _where(self, where: str, key: Key) -> str:
        """How messages name ``key`` of this table (``where``).

        ``[log].path``, ``[log.columns]``, ``faces[0].cell``, ``calibration.cameras``
        (whose entries are ``calibration.cameras[0]``, ...).
        """
        nested = key.kind in ("table", "tables")
        if self.root:
            return f"[{key.name}]" if key.kind == "table" else key.name
        if where.startswith("[") and where.endswith("]") and not where.startswith("[["):
            inner = where[1:-1]
            if key.kind == "table":
                return f"[{inner}.{key.name}]"
            return f"{inner}.{key.name}" if nested else f"{where}.{key.name}"
        return f"{where}.{key.name}"

    def markdown(self) -> str:
        """The table's reference as a Markdown section (for the docs)."""
        lines = [f"### `{self.name}`", ""] + ([self.doc, ""] if self.doc else [])
        lines += ["| key | expected | default | meaning |", "| --- | --- | --- | --- |"]
        for k in self.keys:
            expected = k.expected().replace("|", "\\|")
            doc = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", k.doc or _param_doc(self.cls, k.name))
            lines.append(
                f"| `{k.name}` | {expected} | {k.default_text(self.cls)} | "
                f"{' '.join(doc.split())} |".replace("``", "`")
            )
        return "\n".join(lines) + "\n"

    def subtables(self) -> list[Table]:
        """The table itself and, depth first, every table nested in it."""
        out = [self]
        for k in self.keys:
            if k.table is not None:
                out.extend(k.table.subtables())
        return out


def build(cls, options: dict, where: str):
    """``cls(**options)`` from checked options; its own refusals named by ``where``."""
    try:
        return cls(**options)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{where}: {exc}") from exc


@contextlib.contextmanager
def in_file(path):
    """Name the configuration file in every ConfigurationError raised inside."""
    try:
        yield
    except ConfigurationError as exc:
        msg = str(exc)
        if str(path) in msg:
            raise
        raise ConfigurationError(f"{path}: {msg}") from exc
