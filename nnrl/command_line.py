"""What the five command lines share: tyro parsing with every bad input reported as one line.

``python -m nnrl.train``, ``nnrl.explain``, ``nnrl.render``, ``nnrl.study`` and ``nnrl.diagnose``
(and the ``nnrl-*`` console scripts) each declare their arguments as a dataclass and parse it
with :func:`parse`. tyro reports a malformed command line in a multi-line box; :func:`parse`
keeps what the box says in one line (a typo's "did you mean" included) and raises
:class:`~nnrl.settings.config.UsageError`, which each command prints as ``nnrl.<command>:
error: ...`` with exit code 2, before anything is written.

Choices are ``Literal`` types (tyro lists them in the help and refuses any other value);
arguments grouped in the help are nested dataclasses marked ``tyro.conf.OmitArgPrefixes``
(their flags keep their plain names), which :func:`flatten` merges back into one mapping.
"""

import ast
import contextlib
import dataclasses
import io
import os
import re
import sys
import textwrap
import typing
from typing import Any, Literal, TypeVar

import tyro

from nnrl.settings.config import UsageError

T = TypeVar("T")

# The box's frame (drawn in Unicode, or in ASCII where stderr cannot take Unicode).
_SIDES = "│|"
_RULES = set("─-+")
_SUGGESTIONS = ("Perhaps you meant:", "Arguments similar to ")
_MAX_SUGGESTIONS = 3


def default(text: str) -> Any:
  """A field's help ends in ``(default: text)``: for a None default that means something else.

  tyro would print ``(default: None)``; use it as ``Annotated[str | None, default("runs/<preset>")]``.
  """
  return tyro.conf.arg(help_behavior_hint=f"(default: {text})")


def methods(default_text: str) -> Any:
  """``--methods`` of a command that reads a run: names of the run's methods (the run says which it has)."""
  return tyro.conf.arg(metavar="METHOD [METHOD ...]", help_behavior_hint=f"(default: {default_text})")


def prog(command: str) -> str:
  """The name a user ran ``command`` by: ``nnrl-<command>`` (the console script) or ``python -m nnrl.<command>``."""
  script = f"nnrl-{command}"
  return script if os.path.basename(sys.argv[0] or "") == script else f"python -m nnrl.{command}"


def parse(cls: type[T], argv: list[str] | None, name: str, description: str) -> T:
  """The command line ``argv`` (default ``sys.argv[1:]``) of the command called ``name`` as a ``cls``.

  ``--help`` prints the help and raises SystemExit(0), as tyro does. A ``None`` default cannot be
  given on the command line (``tyro.conf.DisallowNone``): leaving the flag out gives it.

  Raises:
    UsageError: a malformed command line, in one line ending in "(see <name> --help)".
  """
  box = io.StringIO()
  try:
    with contextlib.redirect_stderr(box):
      return tyro.cli(cls, args=argv, prog=name, description=" ".join(description.split()),
                      config=(tyro.conf.DisallowNone,))
  except SystemExit as exit_:
    if exit_.code in (0, None):  # --help
      raise
    raise UsageError(f"{one_line(box.getvalue(), _choices(cls))} (see {name} --help)") from None


def _choices(cls: type) -> dict[str, tuple]:
  """Each flag of the dataclass ``cls`` (its help groups' included) that takes a ``Literal``: its values, in order.

  tyro names the allowed values of a bad choice, but those of an optional one (``Literal[...] | None``)
  come in a set's order, with None: the declaration has them as they should be read.
  """
  found = {}
  for name, kind in typing.get_type_hints(cls).items():
    if dataclasses.is_dataclass(kind):
      found.update(_choices(kind))
      continue
    for part in (kind, *typing.get_args(kind)):  # the type itself, a union's members, a tuple's items
      if typing.get_origin(part) is tuple:
        part = typing.get_args(part)[0]
      if typing.get_origin(part) is Literal:
        found["--" + name.replace("_", "-")] = typing.get_args(part)
  return found


def one_line(box: str, choices: dict[str, tuple] | None = None) -> str:
  """What tyro's error box says, in one line: its message, a typo's closest flags, the missing arguments.

  The box is a title, then sections parted by rules: the message, perhaps the flags it suggests, the
  pointer to --help. tyro draws it framed in Unicode or ASCII, or unframed where it sees no terminal.
  """
  lines = [line.rstrip() for line in box.splitlines()]
  framed = [line[1:-1] for line in lines if len(line) > 1 and line[0] in _SIDES and line[-1] in _SIDES]
  sections, current = [], []
  for line in framed or lines:  # a framed box's title is in its top edge, left out above
    if line.strip() and set(line.strip()) <= _RULES:
      sections.append(current)
      current = []
    else:
      current.append(line)
  sections.append(current)
  if not framed:
    sections = sections[1:]  # the title
  sections = [[line for line in textwrap.dedent("\n".join(section)).splitlines() if line.strip()]
              for section in sections]
  body = sections[0] if sections else []
  if not body:
    said = [line.strip() for line in lines if line.strip()]
    return said[0] if said else "malformed command line"
  if body[0].startswith("Missing from"):  # the required arguments not given, one per indented line
    missing = [line.split()[0] for line in body[1:] if line.startswith("    ") and not line.startswith("     ")]
    return f"the following arguments are required: {', '.join(missing) or '(see the help)'}"
  message = _plain(" ".join(line.strip() for line in body), choices or {})
  suggested = []
  for section in sections[1:]:
    if section and section[0].startswith(_SUGGESTIONS):
      for line in section[1:]:  # "--seeds INT", or a flag and its other names: "--explain, --no-explain"
        if line.strip().startswith("-") and not line.startswith("     "):
          suggested += [word.rstrip(",") for word in line.split() if word.startswith("-")]
  suggested = list(dict.fromkeys(suggested))[:_MAX_SUGGESTIONS]
  return message + (f" (did you mean {' or '.join(suggested)}?)" if suggested else "")


def _plain(message: str, choices: dict[str, tuple]) -> str:
  """tyro's (and Python's) wording of a bad value, as nnrl's other messages put it (``choices``: see _choices)."""
  choice = re.fullmatch(r"invalid choice (.+?) for argument '(.+?)'\. Expected one of (\(.*\)) ?\.?", message)
  if choice:
    value, flag, listed = choice.groups()
    try:
      allowed = choices.get(flag) or [c for c in ast.literal_eval(listed) if c != "None"]
    except (ValueError, SyntaxError):
      allowed = [listed]
    return f"{flag} {value} is not one of {', '.join(str(c) for c in allowed)}"
  # An optional value (``int | None``) reports why each type of the union failed: only int or float can.
  message = re.sub(r"no type matching \S+ could be instantiated from .+?\. Got errors: - "
                   r"(?:<class '\w+'>|typing\.Literal\[.*?\]): ", "", message)
  message = re.sub(r"invalid literal for int\(\) with base 10: (.+)$", r"must be a whole number, got \1", message)
  return re.sub(r"could not convert string to float: (.+)$", r"must be a number, got \1", message)


def flatten(instance: Any) -> dict[str, Any]:
  """A parsed dataclass's fields by name, those of its nested (help-group) dataclasses merged in."""
  values = {}
  for field in dataclasses.fields(instance):
    value = getattr(instance, field.name)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
      values.update(flatten(value))
    else:
      values[field.name] = value
  return values
