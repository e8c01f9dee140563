"""`dcur config show`: every hyperparameter of a run, with its default and what it means."""

from __future__ import annotations

import argparse
import re
import shutil
import textwrap
from typing import Any

from dcur_ros.config import LEARN_ALGOS, config_fields

OVERRIDE_HELP = (
    "Override any of them on `dcur teach` / `dcur learn` with --set key=value (repeatable), "
    "e.g. --set train.start_steps=1000 --set algo.gamma=0.98 --set overlap_lr=3e-4. The "
    "train./algo. prefix may be left out when the name is unambiguous; tuples are "
    "comma-separated (--set overlap_hidden_sizes=64,64), optionals take none, booleans "
    "true/false. Each run records the values it used in its config.json."
)


def add_config_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "config", help="list every hyperparameter (key, default, meaning)",
        description="Inspect the hyperparameters of runs. " + OVERRIDE_HELP,
    )
    sub = parser.add_subparsers(dest="config_command", required=True)
    show = sub.add_parser(
        "show", help="print every hyperparameter of the train loop and of an algorithm",
        description="Print every hyperparameter of the train loop (train.*) and of the algorithm "
                    "(algo.*): key, default and its description. " + OVERRIDE_HELP,
    )
    show.add_argument("--algo", choices=LEARN_ALGOS, default="td3",
                      help="the algorithm whose algo.* settings to list (default td3)")
    show.add_argument("--format", choices=("text", "markdown"), default="text", dest="fmt",
                      help="text (default): an aligned table, descriptions wrapped to the terminal; "
                           "markdown: a table for docs")
    show.add_argument("--brief", action="store_true",
                      help="only the first sentence of each description")
    show.set_defaults(func=cmd_config_show)
    return parser


def cmd_config_show(args: argparse.Namespace) -> int:
    fields = config_fields(args.algo)
    rows = [(f.key, format_default(f.default), f.doc) for f in fields]
    if args.fmt == "markdown":
        print(markdown_table(rows, brief=args.brief))
    else:
        width = shutil.get_terminal_size((100, 24)).columns
        print(text_table(rows, width, brief=args.brief))
        print()
        print(textwrap.fill(OVERRIDE_HELP, width=max(40, width - 1), break_on_hyphens=False))
    return 0


def format_default(value: Any) -> str:
    """A default as `--set` would spell it: 256,256 / none / true."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple | list):
        return ",".join(format_default(v) for v in value)
    return str(value)


_SENTENCE_END = re.compile(r"(?<=[.!?])\s+(?=[A-Z`(])")


def first_sentence(doc: str) -> str:
    """The text up to the first sentence end followed by a capital, backquote or parenthesis."""
    return _SENTENCE_END.split(doc, maxsplit=1)[0]


def text_table(rows: list[tuple[str, str, str]], width: int, brief: bool = False) -> str:
    """key, default and description columns; descriptions wrapped under their column."""
    key_w = max(len("key"), *(len(r[0]) for r in rows))
    default_w = max(len("default"), *(len(r[1]) for r in rows))
    indent = key_w + default_w + 4
    doc_w = max(30, width - indent - 1)
    lines = [f"{'key':<{key_w}}  {'default':<{default_w}}  description",
             f"{'-' * key_w}  {'-' * default_w}  {'-' * min(doc_w, 40)}"]
    section = None
    for key, default, doc in rows:
        if section is not None and key.partition(".")[0] != section:
            lines.append("")
        section = key.partition(".")[0]
        text = first_sentence(doc) if brief else doc
        wrapped = textwrap.wrap(text, doc_w, break_on_hyphens=False) or [""]
        lines.append(f"{key:<{key_w}}  {default:<{default_w}}  {wrapped[0]}")
        lines.extend(" " * indent + more for more in wrapped[1:])
    return "\n".join(lines)


def markdown_table(rows: list[tuple[str, str, str]], brief: bool = False) -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines = ["| key | default | description |", "|---|---|---|"]
    lines += [f"| `{key}` | `{cell(default)}` | {cell(first_sentence(doc) if brief else doc)} |"
              for key, default, doc in rows]
    return "\n".join(lines)
