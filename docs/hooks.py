"""MkDocs hook: pages written from the code at build time, so they cannot drift from it.

A page holds a marker comment where generated text goes:

* ``<!-- mmbench:cli -->``: the command-line reference, walked from the Typer app
  (``typer.main.get_command(mmbench.cli.app)``): the options of every command and the exit
  codes (the app's epilog), then each command's usage line, its help and a table of its
  arguments and options (type, default, meaning);
* ``<!-- mmbench:results-schema -->``: the Parquet columns of a result cell, from
  ``mmbench.results.markdown_table()``;
* ``<!-- mmbench:probe-schema -->``: the Parquet columns of a probe cell, from
  ``mmbench.probe.markdown_table()``.

A marker whose generator fails fails the build (``mkdocs build --strict`` in the tests).
"""

from __future__ import annotations

import re
from typing import Any

CLI_MARKER = "<!-- mmbench:cli -->"
SCHEMA_MARKER = "<!-- mmbench:results-schema -->"
PROBE_SCHEMA_MARKER = "<!-- mmbench:probe-schema -->"


def _md_text(text: str) -> str:
    """A docstring as Markdown: click's ``\\b`` markers dropped, ``rst`` literals as code."""
    text = text.replace("\b", "")
    text = re.sub(r"``([^`]+)``", r"`\1`", text)
    return "\n".join(line.strip() for line in text.strip().splitlines())


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ").strip()


def _default(param: Any, ctx: Any) -> str:
    """The default as the user would type it; empty where there is none to show."""
    if getattr(param, "param_type_name", "") == "argument":
        return ""
    value = param.default
    if callable(value) or value is None or value == () or value == []:
        return ""
    if getattr(param, "is_flag", False):
        if getattr(param, "secondary_opts", None):
            return f"`{param.opts[0] if value else param.secondary_opts[0]}`"
        return "on" if value else "off"
    return f"`{value}`"


def _name_and_type(param: Any, ctx: Any) -> tuple[str, str]:
    """(``--opt`` / ``--no-opt`` or ``ARG``, its type) from click's own help record."""
    record = param.get_help_record(ctx)
    head = record[0] if record else param.name
    if param.param_type_name == "argument":
        name = param.name.upper() + ("..." if param.nargs == -1 else "")
    else:
        name = " / ".join(param.opts + list(param.secondary_opts))
    m = re.search(r"<([^>]+)>", head)
    kind = m.group(1) if m else ("flag" if getattr(param, "is_flag", False) else "")
    return name, kind


def _command_markdown(cmd: Any, ctx: Any, path: str, level: int) -> list[str]:
    import typer

    out = [f"{'#' * level} `{path}`", ""]
    if cmd.help:
        out += [_md_text(cmd.help), ""]
    out += ["```text", cmd.get_usage(ctx).replace("Usage: ", "", 1).strip(), "```", ""]
    out += _params_table(cmd, ctx)
    for name, sub in getattr(cmd, "commands", {}).items():
        sub_ctx = typer.Context(sub, info_name=name, parent=ctx)
        out += _command_markdown(sub, sub_ctx, f"{path} {name}", level + 1)
    return out


def _params_table(cmd: Any, ctx: Any) -> list[str]:
    """A command's arguments and options: name, type, default, meaning."""
    params = [p for p in cmd.params if not getattr(p, "hidden", False)]
    if not params:
        return []
    out = ["| argument / option | type | default | meaning |", "| --- | --- | --- | --- |"]
    for p in params:
        name, kind = _name_and_type(p, ctx)
        meaning = _md_text(p.help or "")
        if getattr(p, "required", False):
            meaning = f"{meaning} (required)".strip()
        out.append(f"| `{_cell(name)}` | {_cell(kind)} | {_cell(_default(p, ctx))} "
                   f"| {_cell(meaning)} |")
    return out + [""]


def cli_reference() -> str:
    """Every command of ``mmbench``: usage, help, arguments and options."""
    import typer

    from mmbench.cli import app

    root = typer.main.get_command(app)
    ctx = typer.Context(root, info_name="mmbench")
    out = [_md_text(root.help or ""), ""]
    out += ["## Options of every command", "",
            "Given before the command's name (`mmbench --plugin my.py train ...`) or after "
            "it (`mmbench train --plugin my.py ...`).", ""]
    out += _params_table(root, ctx)
    if root.epilog:
        out += [_md_text(root.epilog), ""]
    for name, cmd in root.commands.items():
        sub_ctx = typer.Context(cmd, info_name=name, parent=ctx)
        out += _command_markdown(cmd, sub_ctx, f"mmbench {name}", 2)
    return "\n".join(out).rstrip() + "\n"


def results_schema() -> str:
    from mmbench.results import markdown_table

    return markdown_table()


def probe_schema() -> str:
    from mmbench.probe import markdown_table

    return markdown_table()


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if CLI_MARKER in markdown:
        markdown = markdown.replace(CLI_MARKER, cli_reference())
    if SCHEMA_MARKER in markdown:
        markdown = markdown.replace(SCHEMA_MARKER, results_schema())
    if PROBE_SCHEMA_MARKER in markdown:
        markdown = markdown.replace(PROBE_SCHEMA_MARKER, probe_schema())
    return markdown
