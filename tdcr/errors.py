"""tdcr's own error type (a problem with the user's input, data or files) and field checks.

The command line reports a :class:`TdcrError` (and file and config errors) in one line with
exit status 2; any other exception is a bug in tdcr and shows its traceback. It subclasses
``ValueError`` (as python-control's ``ControlDimension`` does), so callers may catch either.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any


class TdcrError(ValueError):
    """Bad input, data or files: the message says what was wrong and what to do."""


@contextlib.contextmanager
def about_file(path: Path | str | None) -> Iterator[None]:
    """A :class:`TdcrError` raised inside about the data of ``path`` (a recording too short,
    all its samples invalid) gets the file's name in front, unless it names it already: the
    user must know which file to fix. ``None``: no file, errors as they are."""
    try:
        yield
    except TdcrError as error:
        if path is None or str(path) in str(error):
            raise
        raise type(error)(f"{path}: {error}") from error


def is_number(value: Any) -> bool:
    """An int or float (JSON ``true`` is a bool, not a number); NaN is left to range checks."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def is_finite_number(value: Any) -> bool:
    """A number (not a bool) that is neither NaN nor ±inf."""
    return is_number(value) and math.isfinite(value)


def is_integer(value: Any) -> bool:
    """An int that is not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


FIELD_TYPES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "float": (is_number, "a number"),
    "float | None": (lambda v: v is None or is_number(v), "a number or null"),
    "int": (is_integer, "an integer"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "str | float": (lambda v: isinstance(v, str) or is_number(v), "a string or a number"),
    "dict": (lambda v: isinstance(v, dict), "a JSON object"),
    "tuple[int, ...]": (lambda v: all(is_integer(x) for x in v), "a list of integers"),
    "tuple[str, ...]": (lambda v: all(isinstance(x, str) for x in v), "a list of strings"),
    "tuple[float, float, float]": (
        lambda v: isinstance(v, tuple) and all(is_number(x) and math.isfinite(x) for x in v),
        "a list of finite numbers",
    ),
    "tuple[float, ...]": (
        lambda v: isinstance(v, tuple) and all(is_number(x) and math.isfinite(x) for x in v),
        "a list of finite numbers",
    ),
}
"""Field annotation (as written, ``from __future__ import annotations``) → (check, what a value
must be). Fields with other annotations are left to the class's own checks."""


def refuse_unknown_keys(
    keys: Iterable[str], known: Iterable[str], what: str, error: type[TdcrError] = TdcrError
) -> None:
    """Refuse keys of a config file or mapping that are not ``known``, naming them and listing
    the known ones: ``"{what} [unknown]; known: [known]"``. The one check every config uses."""
    known = sorted(known)
    unknown = sorted(set(keys) - set(known))
    if unknown:
        raise error(f"{what} {unknown}; known: {known}")


def check_field_types(config: Any, prefix: str = "", error: type[TdcrError] = TdcrError) -> None:
    """Refuse a dataclass field of the wrong type (a string or ``true`` for a number), naming
    the field, before any comparison could fail with a Python message."""
    for item in dataclasses.fields(config):
        check = FIELD_TYPES.get(str(item.type))
        value = getattr(config, item.name)
        if check and not check[0](value):
            raise error(f"{prefix}{item.name} must be {check[1]}. Got {value!r}")


def check_finite_fields(config: Any, prefix: str = "", error: type[TdcrError] = TdcrError) -> None:
    """Refuse a dataclass field holding NaN or ±inf (a number or numbers in a tuple), naming
    the field: a range check such as ``x > 0`` lets inf through, and NaN through ``x >= 0``'s
    negation."""
    for item in dataclasses.fields(config):
        value = getattr(config, item.name)
        numbers = value if isinstance(value, tuple) else (value,)
        if any(is_number(v) and not math.isfinite(v) for v in numbers):
            raise error(f"{prefix}{item.name} must be finite. Got {value!r}")
