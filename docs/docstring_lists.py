"""The package's docstrings as Markdown lists (a griffe extension of the docs build).

The docstrings are plain text: a list follows its lead-in line directly
("One step:" then "1. predict ..."), and the lines of an item, nested items
included, are indented by the marker's width (3 spaces under "1. ", 2 under
"- "), and a formula stands on lines indented 4 more than its paragraph.
Python-Markdown needs a blank line before a list and 4 spaces per level,
and a blank line around a code block, so for the site (the source is not
changed) a blank line is put before and after each list and each formula
block, and the lines of every item are re-indented to 4 spaces per level.
Everything else keeps its lines and relative indentation.
"""

from __future__ import annotations

import re

import griffe

LIST_ITEM = re.compile(r"^( *)([-*]|\d+\.) +\S")


def as_markdown_lists(text: str) -> str:
    """`text` with blank lines around its lists and their items' lines indented 4 spaces per level."""
    out: list[str] = []
    items: list[tuple[int, int]] = []  # per open item: (source indentation of its content, site indentation of its content)
    was_deep = False  # the last line was indented 4 or more past its paragraph: a formula, shown as a code block
    for line in text.split("\n"):
        if not line.strip():
            out.append(line)
            continue
        indent = len(line) - len(line.lstrip(" "))
        was_in_list = bool(items)
        while items and indent < items[-1][0]:
            items.pop()
        source_base, site_base = items[-1] if items else (0, 0)
        site_indent = site_base + indent - source_base
        item = LIST_ITEM.match(line)
        deep = not item and indent >= source_base + 4
        if out and out[-1].strip() and ((not items and bool(item) != was_in_list) or deep != was_deep):
            out.append("")  # a list starts after a paragraph, a paragraph follows a list, a formula block starts or ends
        was_deep = deep
        if item:
            items.append((indent + len(item.group(2)) + 1, site_indent + 4))
        out.append(" " * site_indent + line.lstrip(" "))
    return "\n".join(out)


class DocstringLists(griffe.Extension):
    """Rewrites every docstring with `as_markdown_lists` once the package is loaded."""

    def on_object(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = as_markdown_lists(obj.docstring.value)
