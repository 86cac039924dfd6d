"""Checks of parsed TOML tables shared by the configuration readers.

Each names the table and key at fault (see :mod:`stereotriax.config`); ``check_keys``
is public there.
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np

from stereotriax.errors import ConfigurationError


def _need(table: dict, key: str, where: str, kind=None):
    if key not in table:
        raise ConfigurationError(f"{where} needs '{key}'")
    value = table[key]
    if kind is not None and not isinstance(value, kind):
        raise ConfigurationError(
            f"{where}.{key} must be {getattr(kind, '__name__', kind)}; got {value!r}"
        )
    return value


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
        raise ConfigurationError(f"{where} must be a table; got {table!r}")
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise ConfigurationError(
            f"{where} has unknown key(s) {unknown}; valid keys are {sorted(valid)}"
        )


def _build(cls, options: dict, where: str):
    try:
        return cls(**options)
    except TypeError as exc:
        raise ConfigurationError(f"[{where}] has an unknown or misspelt option: {exc}") from exc
    except ValueError as exc:
        raise ConfigurationError(f"[{where}]: {exc}") from exc


def _number(table: dict, key: str, where: str, *, positive=False, default=None):
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise ConfigurationError(f"{where}.{key} must be a finite number; got {value!r}")
    if positive and not value > 0:
        raise ConfigurationError(f"{where}.{key} must be positive; got {value!r}")
    return float(value)


def _init_keys(cls) -> set:
    if dataclasses.is_dataclass(cls):
        return {f.name for f in dataclasses.fields(cls) if f.init}
    return set(inspect.signature(cls.__init__).parameters) - {"self"}


def _positive_number(table: dict, key: str, where: str, default: float) -> float:
    v = table.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
        raise ConfigurationError(f"{where}.{key} must be a positive number; got {v!r}")
    return float(v)
