"""The layers of nnrl import downward only (issue 29): read from the source, every import counted.

From the bottom up: the settings (``nnrl.settings``), the run folder (``nnrl.runs``), then
training (``nnrl.training``) beside the readers of a run (``nnrl.analysis``, ``nnrl.video``), then
what sequences them (``nnrl.experiment``) and the studies, and the command lines on top, which
nothing imports. Each module's whole syntax tree is walked, so an import inside a function (the
lazy ones that keep JAX out of a refused command line) or under ``TYPE_CHECKING`` counts as much
as one at the top; so does ``importlib.import_module`` of a literal name.
"""

import ast
import pathlib

NNRL = pathlib.Path(__file__).resolve().parent.parent / "nnrl"
COMMAND_LINES = ("nnrl.train", "nnrl.explain", "nnrl.render", "nnrl.study", "nnrl.diagnose")
_ABOVE_THE_RUN_FOLDER = ("nnrl.training", "nnrl.analysis", "nnrl.video", "nnrl.studies", "nnrl.experiment")
# What the modules of each package (the key, its submodules included) may not import.
FORBIDDEN = {
    "nnrl.analysis": ("nnrl.training", "nnrl.experiment", "nnrl.studies"),
    "nnrl.video": ("nnrl.training", "nnrl.experiment", "nnrl.studies"),
    "nnrl.training": ("nnrl.analysis", "nnrl.video", "nnrl.experiment", "nnrl.studies"),
    "nnrl.runs": _ABOVE_THE_RUN_FOLDER,
    "nnrl.settings": ("nnrl.runs", *_ABOVE_THE_RUN_FOLDER),
    # The envs are the physics: they know nothing of a run (the registry, nnrl.settings.envs, knows them).
    "nnrl.envs": ("nnrl.settings", "nnrl.runs", *_ABOVE_THE_RUN_FOLDER),
}
# The cart-pole's time limit is written where a preset or an env's configuration says it, nowhere else.
TIME_LIMIT = 195
TIME_LIMIT_HOMES = ("settings/presets.py", "settings/envs.py", "envs/wheeled_cartpole.py")


def _within(name: str, package: str) -> bool:
  return name == package or name.startswith(package + ".")


def module_name(path: pathlib.Path, root: pathlib.Path) -> str:
  """``nnrl.training.runner`` for ``<root>/training/runner.py``; a package is its ``__init__``."""
  parts = [root.name, *path.relative_to(root).with_suffix("").parts]
  return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_names(path: pathlib.Path, root: pathlib.Path) -> set[str]:
  """Every dotted name the module at ``path`` may import: ``from a.b import c`` gives a.b and a.b.c."""
  module = module_name(path, root)
  package = module if path.name == "__init__.py" else module.rpartition(".")[0]
  names = set()
  for node in ast.walk(ast.parse(path.read_text(), str(path))):
    if isinstance(node, ast.Import):
      names.update(alias.name for alias in node.names)
    elif isinstance(node, ast.ImportFrom):
      base = node.module or ""
      if node.level:  # relative: from the module's own package, up level - 1
        anchor = package.split(".")[:len(package.split(".")) - (node.level - 1)]
        base = ".".join(anchor + ([base] if base else []))
      names.add(base)
      names.update(f"{base}.{alias.name}" for alias in node.names)
    elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
          and isinstance(node.args[0].value, str)
          and (getattr(node.func, "attr", None) == "import_module" or getattr(node.func, "id", None) == "__import__")):
      names.add(node.args[0].value)
  return names


def import_graph(root: pathlib.Path) -> dict[str, set[str]]:
  """{module: the modules of the package at ``root`` it imports}, for every module under ``root``.

  A module's own packages are left out: every import of it loads them first anyway.
  """
  files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
  graph = {}
  for module, path in files.items():
    own = {module.rsplit(".", k)[0] for k in range(module.count(".") + 1)}
    graph[module] = {n for n in imported_names(path, root) if n in files and n not in own}
  return graph


def layer_violations(root: pathlib.Path = NNRL) -> list[str]:
  """Every import of the package at ``root`` that runs against its layers, as "importer -> imported"."""
  found = []
  for module, imports in import_graph(root).items():
    for name in sorted(imports):
      if any(_within(name, command) for command in COMMAND_LINES):
        found.append(f"{module} -> {name} (a command line: nothing imports one)")
      for package, forbidden in FORBIDDEN.items():
        if _within(module, package) and any(_within(name, f) for f in forbidden):
          found.append(f"{module} -> {name} ({package} imports none of {', '.join(forbidden)})")
  return found


def mutual_imports(root: pathlib.Path = NNRL) -> list[str]:
  """Every pair of modules under ``root`` that import each other (a package's ``__init__`` included)."""
  graph = import_graph(root)
  return sorted(f"{a} <-> {b}" for a, imports in graph.items() for b in imports if a < b and a in graph.get(b, ()))


def literal_sites(root: pathlib.Path, value: int) -> list[str]:
  """Every ``path:line`` under ``root`` where the integer ``value`` is written as a literal."""
  return [f"{path.relative_to(root)}:{node.lineno}" for path in sorted(root.rglob("*.py"))
          for node in ast.walk(ast.parse(path.read_text(), str(path)))
          if isinstance(node, ast.Constant) and type(node.value) is int and node.value == value]


def test_the_time_limit_is_written_only_in_the_presets_and_the_env_configs():
  stray = [site for site in literal_sites(NNRL, TIME_LIMIT) if not site.startswith(TIME_LIMIT_HOMES)]
  assert stray == []


def test_the_literal_search_finds_a_time_limit(tmp_path):
  (tmp_path / "agent.py").write_text('"""Up to 195 steps."""\nLIMIT = 195\nLONGER = 1950\nSCALE = 195.0\n')
  assert literal_sites(tmp_path, TIME_LIMIT) == ["agent.py:2"]  # not the docstring, 1950 or the float


def test_every_import_runs_downward():
  assert layer_violations() == []


def test_no_two_modules_import_each_other():
  assert mutual_imports() == []


def test_the_checks_see_lazy_relative_and_dynamic_imports(tmp_path):
  # A package laid out as nnrl is, each wrong import hidden a different way.
  root = tmp_path / "nnrl"
  files = {
      "__init__.py": "",
      "train.py": "",
      "settings/__init__.py": "",
      "settings/config.py": "from ..runs import run_folder\n",  # relative
      "runs/__init__.py": "",
      "runs/run_folder.py": "def f():\n  from nnrl.analysis import report\n",  # lazy, inside a function
      "training/__init__.py": "",
      "training/runner.py": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n  import nnrl.video.render\n"
                             "import nnrl.training.outcome\n"),
      "training/outcome.py": "import nnrl.training.runner\n",  # the two import each other
      "analysis/__init__.py": "",
      "analysis/report.py": "import importlib\nimportlib.import_module('nnrl.training.runner')\n",  # dynamic
      "video/__init__.py": "",
      "video/render.py": "class Video:\n  def run(self):\n    from nnrl import train\n",  # a command line
  }
  for name, text in files.items():
    (root / name).parent.mkdir(parents=True, exist_ok=True)
    (root / name).write_text(text)
  found = layer_violations(root)
  for importer, imported in [("nnrl.settings.config", "nnrl.runs"), ("nnrl.runs.run_folder", "nnrl.analysis"),
                             ("nnrl.training.runner", "nnrl.video.render"),
                             ("nnrl.analysis.report", "nnrl.training.runner"), ("nnrl.video.render", "nnrl.train")]:
    assert any(f.startswith(f"{importer} -> {imported}") for f in found), (importer, imported, found)
  assert mutual_imports(root) == ["nnrl.training.outcome <-> nnrl.training.runner"]
