"""The reproduction report's numbers are its study.csv's: every table of docs/reproduction.md
(and of docs/distillation.md) that names its source checks, value by value, against that csv
(issues 27 and 31).

A table names its source in an HTML comment on the line before its header:

    <!-- numbers: reproduction/screen-16/study.csv score=training -->

Its first column is the cell (bold marks are ignored); a column named after a method holds that
method's mean; ``asga - M [95% CI]`` holds ``mean_difference [difference_low, difference_high]``
of method M, and ``P(asga > M) [95% CI]`` holds ``p_improvement [p_low, p_high]``. Each printed
number must be the csv's value rounded to the digits printed. ``score=column`` reads each row's
score from its second column (``training``, ``training, all episodes`` or ``evaluation``).

The confirmatory tests are checked the same way against the study's confirmatory.csv: a table
after ``<!-- tests: reproduction/<study>/confirmatory.csv -->`` (or ``distillation/confirmatory.csv``) has the columns of study.md's
tests table (hypothesis, test, seeds, runs, ``estimate [95% CI]``, r, ``p (one-sided)``,
``Holm p``, rejected), and every row must be a row of the csv with those values.

The budget stage's table of scores at several points of training (studies/budget_windows.py)
follows ``<!-- windows: reproduction/<study>/budget/windows.csv -->``: its first column is the
episode count, a column named after a method holds its ``mean``, and ``asga - M [95% CI]`` holds
``asga_minus [asga_minus_low, asga_minus_high]`` of M at that count.
"""

import csv
import os
import re

import pytest

DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs")
REPORT = os.path.join(DOCS, "reproduction.md")
DISTILLATION = os.path.join(DOCS, "distillation.md")  # the distillation study's report (issue 31)
SOURCE = re.compile(r"<!-- numbers: (\S+) score=(\S+) -->")
TESTS = re.compile(r"<!-- tests: (\S+) -->")
WINDOWS = re.compile(r"<!-- windows: (\S+) -->")
NUMBER = re.compile(r"[-+]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?")
DIFFERENCE = re.compile(r"^asga - (\S+) \[95% CI\]$")
IMPROVEMENT = re.compile(r"^P\(asga > (\S+)\) \[95% CI\]$")
SCORE_NAMES = {"training": "training", "training, all episodes": "training-all", "evaluation": "evaluation"}


def sourced_tables(text: str, pattern: re.Pattern = SOURCE) -> list[tuple]:
  """(csv path, score, header, rows) of every table with a ``numbers:`` comment (``pattern``'s groups, then
  the header and rows: for ``TESTS``, (csv path, header, rows))."""
  lines, tables = text.splitlines(), []
  for i, line in enumerate(lines):
    match = pattern.fullmatch(line.strip())
    if not match:
      continue
    cells = lambda row: [c.strip() for c in row.strip().strip("|").split("|")]
    header, rows = cells(lines[i + 1]), []
    for row in lines[i + 3:]:
      if not row.startswith("|"):
        break
      rows.append(cells(row))
    tables.append((*match.groups(), header, rows))
  return tables


def numbers(text: str) -> list[tuple[float, int]]:
  """The numbers printed in a table cell, each with its count of decimals."""
  found = []
  for token in NUMBER.findall(text):
    mantissa, _, exponent = token.partition("e")
    decimals = (len(mantissa.split(".")[1]) if "." in mantissa else 0) - int(exponent or 0)
    found.append((float(token.replace(",", "")), decimals))
  return found


def expected(row: dict, column: str) -> list[float] | None:
  """The csv values a column of a row prints, or None for a column with no csv source."""
  if DIFFERENCE.match(column):
    return [float(row["mean_difference"]), float(row["difference_low"]), float(row["difference_high"])]
  if IMPROVEMENT.match(column):
    return [float(row["p_improvement"]), float(row["p_low"]), float(row["p_high"])]
  return [float(row["mean"])]


def method_of(column: str, methods: set[str]) -> str | None:
  for pattern in (DIFFERENCE, IMPROVEMENT):
    match = pattern.match(column)
    if match:
      return match.group(1)
  return column if column in methods else None


def check_table(source: str, score: str, header: list[str], rows: list[list[str]]) -> int:
  """Asserts every sourced value of one table; returns how many it checked."""
  with open(os.path.join(DOCS, source), newline="") as f:
    data = {(r["cell"], r["method"], r["score"]): r for r in csv.DictReader(f)}
  methods = {method for _, method, _ in data}
  checked = 0
  for row in rows:
    cell = row[0].replace("*", "").strip("` ")
    row_score, first = (SCORE_NAMES[row[1]], 2) if score == "column" else (score, 1)
    for column, text in zip(header[first:], row[first:]):
      method = method_of(column, methods)
      if method is None or not text.strip():
        continue
      key = (cell, method, row_score)
      assert key in data, f"{source}: no row for cell {cell!r}, method {method!r}, score {row_score!r}"
      printed, values = numbers(text.replace("*", "")), expected(data[key], column)
      assert len(printed) == len(values), f"{cell} / {column}: {text!r} does not print {len(values)} numbers"
      for (value, decimals), truth in zip(printed, values):
        assert abs(value - truth) <= 0.5 * 10**-decimals + 1e-9, (
            f"{source} {cell} / {column} ({row_score}): the report prints {value}, the csv holds {truth}")
        checked += 1
  return checked


TEST_COLUMNS = {"estimate [95% CI]": ("estimate", "low", "high"), "r": ("correlation",), "p (one-sided)": ("p",),
                "Holm p": ("holm_p",)}


def check_tests_table(source: str, header: list[str], rows: list[list[str]]) -> int:
  """Asserts every row of a confirmatory-tests table against its confirmatory.csv; returns the values checked."""
  with open(os.path.join(DOCS, source), newline="") as f:
    data = {(r["hypothesis"], r["test"]): r for r in csv.DictReader(f)}
  assert header[:2] == ["hypothesis", "test"] and "rejected" in header, header
  checked = 0
  for row in rows:
    values = dict(zip(header, (c.replace("*", "").strip() for c in row)))
    key = (values["hypothesis"], values["test"])
    assert key in data, f"{source}: no test {key!r}"
    truth = data[key]
    assert values["rejected"] == ("yes" if truth["rejected"] == "True" else "no"), f"{key}: rejected"
    assert "seeds" not in values or values["seeds"] == truth["seeds"], f"{key}: seeds"
    assert "runs" not in values or values["runs"] == truth["runs"], f"{key}: runs"
    for column, fields in TEST_COLUMNS.items():
      if column not in values or values[column] == "-":
        continue
      printed = numbers(values[column])
      assert len(printed) == len(fields), f"{key} / {column}: {values[column]!r} does not print {len(fields)} numbers"
      for (value, decimals), field in zip(printed, fields):
        assert abs(value - float(truth[field])) <= 0.5 * 10**-decimals + 1e-9, (
            f"{source} {key} / {column}: the report prints {value}, the csv holds {truth[field]}")
        checked += 1
    checked += 1
  return checked


def check_windows_table(source: str, header: list[str], rows: list[list[str]]) -> int:
  """Asserts every value of a budget-windows table against its windows.csv; returns how many it checked."""
  with open(os.path.join(DOCS, source), newline="") as f:
    data = {(int(r["episodes"]), r["method"]): r for r in csv.DictReader(f)}
  methods = {method for _, method in data}
  checked = 0
  for row in rows:
    episodes = int(row[0].replace(",", ""))
    for column, text in zip(header[1:], row[1:]):
      difference = DIFFERENCE.match(column)
      method = difference.group(1) if difference else column if column in methods else None
      if method is None:
        continue
      assert (episodes, method) in data, f"{source}: no row for {episodes} episodes, method {method!r}"
      truth = data[(episodes, method)]
      fields = ("asga_minus", "asga_minus_low", "asga_minus_high") if difference else ("mean",)
      printed = numbers(text.replace("*", ""))
      assert len(printed) == len(fields), f"{episodes} / {column}: {text!r} does not print {len(fields)} numbers"
      for (value, decimals), field in zip(printed, fields):
        assert abs(value - float(truth[field])) <= 0.5 * 10**-decimals + 1e-9, (
            f"{source} {episodes} / {column}: the report prints {value}, the csv holds {truth[field]}")
        checked += 1
  return checked


def test_the_budget_table_is_its_csvs():
  with open(REPORT) as f:
    tables = sourced_tables(f.read(), WINDOWS)
  assert tables, "docs/reproduction.md prints no budget-windows table: its numbers go unchecked"
  assert all(check_windows_table(*table) == 30 for table in tables)  # 3 points x (4 means + 2 differences x 3)
  source, header, rows = tables[0]
  bad = [list(r) for r in rows]
  bad[-1][header.index("asga")] = "54.30"
  with pytest.raises(AssertionError, match="the report prints 54.3, the csv holds 54.2"):
    check_windows_table(source, header, bad)


@pytest.mark.parametrize("report", [REPORT, DISTILLATION])
def test_every_confirmatory_test_the_report_prints_is_its_csvs(report):
  with open(report) as f:
    tables = sourced_tables(f.read(), TESTS)
  assert tables, f"{os.path.relpath(report, DOCS)} prints no confirmatory tests table: its verdicts go unchecked"
  for table in tables:
    assert check_tests_table(*table) > 0


@pytest.mark.parametrize("report", [REPORT, DISTILLATION])
def test_every_sourced_table_of_the_report_matches_its_csv(report):
  with open(report) as f:
    tables = sourced_tables(f.read())
  assert tables, f"{os.path.relpath(report, DOCS)} names no table's source: its numbers go unchecked"
  assert sum(check_table(*table) for table in tables) > 0


def test_a_number_that_disagrees_with_the_csv_is_caught(tmp_path):
  with open(REPORT) as f:
    source, score, header, rows = sourced_tables(f.read())[0]
  column = next(i for i, name in enumerate(header) if i and name in ("asga", "csga-kaiming"))
  value, decimals = numbers(rows[0][column])[0]
  bad = [list(r) for r in rows]
  bad[0][column] = f"{value + 2 * 10**-decimals:.{decimals}f}"
  with pytest.raises(AssertionError, match="the report prints"):
    check_table(source, score, header, bad)


def test_numbers_reads_signs_thousands_and_decimals():
  assert numbers("**+10.7 [+3.2, -18.50]**") == [(10.7, 1), (3.2, 1), (-18.5, 2)]
  assert numbers("1e-05 and 2.5e-03") == [(1e-05, 5), (2.5e-03, 4)]
  assert numbers("2,634.05") == [(2634.05, 2)]


def test_a_confirmatory_test_that_disagrees_with_its_csv_is_caught():
  with open(REPORT) as f:
    tables = sourced_tables(f.read(), TESTS)
  assert tables, "docs/reproduction.md prints no confirmatory tests table: its verdicts go unchecked"
  source, header, rows = tables[0]
  holm = header.index("Holm p")
  bad = [list(r) for r in rows]
  bad[0][holm] = f"{float(bad[0][holm]) + 0.01:.3g}"
  with pytest.raises(AssertionError, match="the report prints"):
    check_tests_table(source, header, bad)
  flipped = [list(r) for r in rows]
  flipped[0][header.index("rejected")] = "no" if flipped[0][header.index("rejected")] == "yes" else "yes"
  with pytest.raises(AssertionError, match="rejected"):
    check_tests_table(source, header, flipped)
