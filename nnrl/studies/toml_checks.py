"""The checks of a study spec's TOML values, shared by its parsers (``spec``, ``stages``).

Each raises ``UsageError``: one line naming the file, the table, the key and the value.
"""

import json
import re

from nnrl.settings.config import UsageError

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def type_name(value) -> str:
  return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
          dict: "a table"}.get(type(value), type(value).__name__)


def need(where: str, key: str, value, kind, what: str):
  """``value`` if it is a ``kind`` (an integer is no boolean, a boolean no integer), else UsageError."""
  if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
    raise UsageError(f"{where}: {key!r} must be {what}, got {type_name(value)} {json.dumps(value, default=str)}")
  return value


def check_name(where: str, kind: str, name: str) -> None:
  if not NAME_PATTERN.fullmatch(name):
    raise UsageError(f"{where}: {kind} name {name!r} must be 1-64 letters, digits, '_' or '-', starting with a "
                     "letter or digit (it names a folder)")


def check_keys(where: str, table: dict, allowed, what: str) -> None:
  """UsageError naming the first key of ``table`` not in ``allowed`` ("a stage has ...")."""
  unknown = [k for k in table if k not in allowed]
  if unknown:
    raise UsageError(f"{where}: unknown key {unknown[0]!r}: {what} has {', '.join(allowed)}")


def table_list(path: str, key: str, value) -> list[dict]:
  """An array of tables (``[[key]]``)."""
  if not isinstance(value, list) or not all(isinstance(item, dict) for item in value):
    raise UsageError(f"{path}: {key!r} must be an array of tables ([[{key}]]), got {type_name(value)}")
  return value
