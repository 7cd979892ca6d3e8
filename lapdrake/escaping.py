"""Escaping what a table quotes from its input: sweep labels, episode names and reasons come from
files a user was given, and a table is opened by LaTeX or a spreadsheet.

- `latex_text`: LaTeX's special characters as text (a label `\\input{...}` is printed, never run).
- `markdown_cell`: a table cell's `|`, backslash and line breaks as text (a label never adds a column).
- `csv_cell`: a text cell beginning with `=`, `+`, `-`, `@` (or a tab or carriage return) is a
  formula to a spreadsheet; it is prefixed with `'` (OWASP's advice). Numbers stay numbers, so a
  negative value is not touched.
"""

from __future__ import annotations

import re

_LATEX = {"\\": r"\textbackslash{}", "{": r"\{", "}": r"\}", "%": r"\%", "&": r"\&", "_": r"\_", "#": r"\#",
          "$": r"\$", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
_LATEX_RE = re.compile("|".join(re.escape(c) for c in _LATEX))
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def latex_text(text) -> str:
    return _LATEX_RE.sub(lambda m: _LATEX[m.group(0)], str(text))


def markdown_cell(text) -> str:
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def csv_cell(value):
    """`value` as a CSV writer should get it: strings that a spreadsheet would evaluate are quoted with a
    leading `'`; anything that is not a string (numbers, bools, None) is returned as is."""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        try:
            float(value)
            return value  # "-0.5" is a number, not a formula
        except ValueError:
            return "'" + value
    return value
