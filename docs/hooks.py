"""Pages filled from the code when the site is built (mkdocs hook).

A page may hold two kinds of marker, each on a line of its own:

    <!-- options: jaxslam.filters.ekf -->   the filter names and the Option table of that module's FAMILY
    <!-- cli: run -->                        `jaxslam run --help` (`<!-- cli -->`: `jaxslam --help`)

so the option tables and the command-line help are the ones the code
declares. A marker naming a module without a FAMILY, or a command the
parser does not have, stops the build.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import re

MARKER = re.compile(r"^<!-- (options|cli)(?:: *(\S+))? -->$", re.MULTILINE)
MARKDOWN_SPECIALS = re.compile(r"([\\`*_\[\]|<>])")
HELP_WIDTH = "100"


def on_page_markdown(markdown: str, page, config, files) -> str:
    return MARKER.sub(lambda m: _fill(m.group(1), m.group(2), page.file.src_path), markdown)


def _fill(kind: str, target: str | None, page: str) -> str:
    if kind == "options":
        if target is None:
            raise ValueError(f"{page}: an options marker names the filter module, e.g. <!-- options: jaxslam.filters.ekf -->")
        return options_table(target)
    return "```text\n" + command_help(target) + "```"


def _escape(text: str) -> str:
    return MARKDOWN_SPECIALS.sub(r"\\\1", text)


def options_table(module_name: str) -> str:
    """The filter names of `module_name`'s FAMILY (a list) and its options (a table: keyword, flag, type, default, filters, help)."""
    module = importlib.import_module(module_name)
    family = getattr(module, "FAMILY", None)
    if family is None:
        raise ValueError(f"{module_name} declares no FAMILY")
    names = "Filter names:\n\n" + "".join(f"- `{name}`: {_escape(description)}\n" for name, description in family.names.items())
    if not family.options:
        return names + "\nNo options of its own: it takes only the models, the map capacity and the noise.\n"
    rows = ["| keyword | command line | type | default | filters | meaning |", "|---|---|---|---|---|---|"]
    for option in family.options:
        flag = option.cli_flag if option.type is not bool else option.cli_flag + " (flag)"
        choices = f" ({' / '.join(option.choices)})" if option.choices else ""
        default = "see meaning" if option.default is None else f"`{option.default!r}`"
        filters = ", ".join(f"`{n}`" for n in (option.variants or family.names))
        rows.append(f"| `{option.name}` | `{flag}` | {option.type.__name__}{choices} | {default} | {filters} | {_escape(option.help.replace('%%', '%'))} |")
    return names + "\nOptions, by their keyword of `make_filter` and their flag of the command line:\n\n" + "\n".join(rows) + "\n"


def command_help(command: str | None) -> str:
    """The help text of `jaxslam COMMAND` (of `jaxslam` itself for None), as argparse prints it."""
    parser = _parser()
    if command is None:
        return parser.format_help()
    subcommands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if command not in subcommands.choices:
        raise ValueError(f"jaxslam has no command {command!r}; it has {', '.join(subcommands.choices)}")
    return subcommands.choices[command].format_help()


@functools.cache
def _parser() -> argparse.ArgumentParser:
    """jaxslam's parser, with the help wrapped at HELP_WIDTH columns."""
    os.environ["COLUMNS"] = HELP_WIDTH
    from jaxslam.cli import build_parser

    return build_parser()
