"""A griffe extension for the API reference: doctests in docstrings become code blocks.

The package's docstrings hold doctests (`>>> ...` lines and their output) in running text,
as `pytest --doctest-modules` reads them. Markdown would read `>>>` as nested quotes and
`[[1, 0], [0, 1]]` in an output line as a reference link, so every run of doctest lines
(from a `>>>` line to the next blank line) is wrapped in a fenced `pycon` block, at the
indentation of its first line. Nothing else in a docstring changes.
"""
from __future__ import annotations

import griffe

_FENCE = "```"


def fence_doctests(text: str) -> str:
    """`text` with each run of doctest lines inside a ```pycon fence.

    >>> print(fence_doctests("Adds.\\n\\n>>> 1 + 1\\n2\\n\\nDone."))
    Adds.
    <BLANKLINE>
    ```pycon
    >>> 1 + 1
    2
    ```
    <BLANKLINE>
    Done.
    """
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith(">>>"):
            indent = line[: len(line) - len(line.lstrip())]
            out.append(f"{indent}{_FENCE}pycon")
            while i < len(lines) and lines[i].strip():
                out.append(lines[i])
                i += 1
            out.append(f"{indent}{_FENCE}")
            continue
        out.append(line)
        i += 1
    return "\n".join(out)


class FenceDoctests(griffe.Extension):
    """Fences the doctests of every object's docstring before it is parsed."""

    def on_object(self, *, obj, **kwargs) -> None:
        if obj.is_alias or obj.docstring is None:
            return
        if ">>>" in obj.docstring.value:
            obj.docstring.value = fence_doctests(obj.docstring.value)
