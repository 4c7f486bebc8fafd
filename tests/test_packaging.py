"""Tests of what the package declares: the lazy exports' types, py.typed, the licence."""

import ast
import importlib
import inspect
import pathlib
import tomllib

import nnrl

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_type_checking_imports_name_every_lazy_export():
  tree = ast.parse(inspect.getsource(nnrl))
  block = next(node for node in tree.body if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING")
  imported = {alias.name: node.module for node in block.body for alias in node.names}
  assert imported == nnrl._LAZY
  for name, module in nnrl._LAZY.items():
    assert getattr(nnrl, name) is getattr(importlib.import_module(module), name)


def test_py_typed_and_the_licence_ship():
  project = tomllib.loads((ROOT / "pyproject.toml").read_text())
  assert "py.typed" in project["tool"]["setuptools"]["package-data"]["nnrl"]
  assert (ROOT / "nnrl" / "py.typed").is_file()
  licence = (ROOT / "LICENSE").read_text()
  assert project["project"]["license"] == {"text": "Apache-2.0"}
  assert "Apache License" in licence and "Version 2.0, January 2004" in licence
  assert "Typing :: Typed" in project["project"]["classifiers"]


def test_the_agents_type_checking_imports_name_every_lazy_export():
  import nnrl.agents as agents
  tree = ast.parse(inspect.getsource(agents))
  block = next(node for node in tree.body if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING")
  imported = {alias.asname or alias.name: (node.module, alias.name)
              for node in block.body if isinstance(node, ast.ImportFrom) for alias in node.names}
  assert imported == agents._LAZY
  for name, (module, attribute) in agents._LAZY.items():
    assert getattr(agents, name) is getattr(importlib.import_module(module), attribute)
  assert {name: config for name, (config, _) in agents.AGENTS.items()} == agents.CONFIGS
