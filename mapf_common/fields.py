"""The one validator of our frozen config dataclasses: typed, bounded, described fields.

Every option of `mapf_env.config.NavigationConfig`, `sb3_ext.config.PPOConfig` and the configs
of `wm_encoder.config` is declared with `option`: its default, a description, where the value
comes from, and what it allows (a lower bound, open or closed; an upper bound; the values of a
str option). On construction a config calls `check_fields`, which checks every field by its
annotation and raises `ValueError` naming the field and what it allows:

=================  ======================================  ===================================
annotation         accepts                                 message
=================  ======================================  ===================================
``int``            an int (never a bool)                   ``n must be an int, got 2.0 (float)``
``int | None``     an int or None                          ``n must be an int or None, ...``
``float``          an int or a float, finite               ``x must be a number, ...`` /
                                                           ``x must be finite, got nan``
``float | None``   a number or None                        ``x must be a number or None, ...``
``bool``           a bool                                  ``b must be a bool, ...``
``str``            a str (one of `choices` when given)     ``s must be a str, ...``
=================  ======================================  ===================================

Then the bounds (``x=-1 is out of range; allowed [0, inf)``) and the choices (``s='x' is not
allowed; choose one of [...]``). A numpy scalar counts as the Python scalar it holds
(``np.int64(20)`` is the int 20) and is stored as that. Fields of other annotations (tuples,
dicts, unions) are the config's own to check.

`check_known_keys` is the one unknown-key check of ``from_dict`` / ``from_options``, and
`describe` the one shape of a config's description: ``{name: {"value", "doc", "source"}}``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from typing import Any

_NUMBER_KINDS = ("float", "float | None")


def option(default: Any = dataclasses.MISSING, doc: str = "", source: str = "",
           low: float | None = None, low_open: bool = False, *, high: float | None = None,
           choices: tuple[str, ...] | None = None,
           default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with its description, source and allowed values kept beside it.

    Args:
        default: the field's default (or give `default_factory`).
        doc: what the option does.
        source: where its value comes from ("thesis §x", "VMAS", "SB3", "ours").
        low: lower bound of a number, or None.
        low_open: whether `low` itself is refused.
        high: upper bound of a number (closed), or None.
        choices: the values a str option accepts, or None for any str.
        default_factory: the factory of a mutable default (a dict), instead of `default`.
    """
    metadata = {"doc": doc, "source": source, "low": low, "low_open": low_open, "high": high,
                "choices": choices}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def check_fields(config: Any) -> None:
    """Check every field of the frozen dataclass `config` that `option` declared.

    Numpy scalars are replaced by the Python scalar they hold (on the frozen instance).
    ValueError naming the first field that is of the wrong type, out of its range or not one
    of its choices.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        kind = type(value)
        if kind.__module__ == "numpy" and getattr(value, "ndim", None) == 0:
            value = value.item()  # a numpy scalar: np.int64(20) means 20, np.float32 a float
            object.__setattr__(config, f.name, value)
        _check_type(f, value)
        _check_range(f, value)
        _check_choice(f, value)


def _check_type(f: dataclasses.Field, value: Any) -> None:
    """Reject values whose type does not match the field's annotation."""
    kind = str(f.type)
    is_int = isinstance(value, int) and not isinstance(value, bool)
    is_number = is_int or isinstance(value, float)
    if kind == "int":
        ok, expected = is_int, "an int"
    elif kind == "int | None":
        ok, expected = is_int or value is None, "an int or None"
    elif kind == "float":
        ok, expected = is_number, "a number"
    elif kind == "float | None":
        ok, expected = is_number or value is None, "a number or None"
    elif kind == "bool":
        ok, expected = isinstance(value, bool), "a bool"
    elif kind == "str":
        choices = f.metadata.get("choices")
        ok, expected = isinstance(value, str), (f"one of {list(choices)}" if choices
                                                else "a str")
    else:  # tuples, dicts, unions: the config's own checks
        return
    if not ok:
        raise ValueError(f"{f.name} must be {expected}, got {value!r} ({type(value).__name__})")
    if kind in _NUMBER_KINDS and isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{f.name} must be finite, got {value!r}")


def _check_range(f: dataclasses.Field, value: Any) -> None:
    """Reject a number outside the field's declared bounds."""
    low, high = f.metadata.get("low"), f.metadata.get("high")
    low_open = f.metadata.get("low_open", False)
    if (value is None or isinstance(value, (bool, str)) or str(f.type) not in
            ("int", "int | None", *_NUMBER_KINDS)):
        return
    below = low is not None and (value <= low if low_open else value < low)
    above = high is not None and value > high
    if below or above:
        lo = "-inf" if low is None else f"{low}"
        hi = "inf)" if high is None else f"{high}]"
        raise ValueError(f"{f.name}={value!r} is out of range; allowed "
                         f"{'(' if low_open or low is None else '['}{lo}, {hi}")


def _check_choice(f: dataclasses.Field, value: Any) -> None:
    """Reject a str option's value that is not one of the field's declared choices."""
    choices = f.metadata.get("choices")
    if choices is not None and value not in choices:
        raise ValueError(f"{f.name}={value!r} is not allowed; choose one of {list(choices)}")


def check_known_keys(cls: type, keys: Iterable[str], what: str) -> None:
    """ValueError when `keys` hold a name that is not a field of the dataclass `cls`.

    The message is ``unknown <what> [...]; valid: [...]``, both lists sorted.
    """
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(keys) - known)
    if unknown:
        raise ValueError(f"unknown {what} {unknown}; valid: {sorted(known)}")


def describe(config: Any) -> dict[str, dict[str, Any]]:
    """Each field's value, description and source: ``{name: {"value", "doc", "source"}}``.

    For a README table, ``--help`` or a log; the defaults are ``describe(Config())``.
    """
    return {f.name: {"value": getattr(config, f.name), "doc": f.metadata.get("doc", ""),
                     "source": f.metadata.get("source", "")}
            for f in dataclasses.fields(config)}
