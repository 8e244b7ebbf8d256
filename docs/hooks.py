"""Pages of the site built from the code and from stored results (mkdocs hook, mkdocs.yml).

A page asks for generated text with a marker on a line of its own:

- ``<!-- cli -->``: every command of ``jaxtissue`` with its options, from the parsers of
  :func:`jaxtissue.cli.build_parser` (what ``jaxtissue COMMAND --help`` prints);
- ``<!-- benchmark NAME KEY -->``: table KEY of ``docs/benchmarks/NAME.json``, the record a
  benchmark script writes with ``--json`` (``benchmarks/_record.py``), with its machine,
  precision, threads and command; ``KEY`` may be ``*`` for every table of the file;
- ``<!-- gallery -->``: the pictures of ``docs/gallery/`` with the captions ``docs/gallery.py``
  wrote beside them (``docs/gallery/gallery.json``).

The menu's "Notebooks" section is filled with every notebook of ``notebooks/``.

Run as a script, ``python docs/hooks.py PAGE.md`` prints the page with its markers expanded.
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
MARKER = re.compile(r"^<!-- (cli|benchmark (\S+) (\S+)|gallery) -->$", re.M)
WIDTH = "96"  # argparse wraps the help text to $COLUMNS


def cli_reference() -> str:
    """Markdown of ``jaxtissue --help`` and of every sub-command's ``--help``."""
    import argparse

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        from jaxtissue.cli import build_parser

        parser = build_parser()
        out = [_help_block("jaxtissue", None, parser.format_help())]
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        for name, p in sub.choices.items():
            out.append(_help_block(f"jaxtissue {name}", p.description, p.format_help()))
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


def _help_block(title: str, description: str | None, text: str) -> str:
    head = f"### {title}\n\n" + (f"{description[0].upper()}{description[1:]}.\n\n"
                                  if description else "")
    return f"{head}```text\n{text.rstrip()}\n```\n"


def benchmark_tables(name: str, key: str) -> str:
    """Markdown of table ``key`` (or ``*``: all) of ``docs/benchmarks/<name>.json``."""
    path = DOCS / "benchmarks" / f"{name}.json"
    if not path.exists():
        return (f"No stored record: run `python benchmarks/{name}.py --json "
                f"docs/benchmarks/{name}.json` to add one.\n")
    record = json.loads(path.read_text())
    tables = record["tables"]
    if key != "*" and key not in tables:
        raise KeyError(f"{path.name} has no table {key!r} (it has {', '.join(tables)})")
    keys = list(tables) if key == "*" else [key]
    return "\n".join(_table(tables[k]) for k in keys)


def _cell(v) -> str:
    if v is None:
        return "-"
    return str(v).replace("|", "\\|").replace("\n", " ")


def _table(t: dict) -> str:
    lines = [f"**{t['title'][0].upper()}{t['title'][1:]}**", ""]
    lines += [f"- machine: {t['machine']}", f"- precision: {t['precision']}",
              f"- threads: {t['threads']}", f"- command: `{t['command']}`", ""]
    lines.append("| " + " | ".join(_cell(c) for c in t["columns"]) + " |")
    lines.append("| " + " | ".join("---" for _ in t["columns"]) + " |")
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in t["rows"]]
    if t.get("notes"):
        lines += ["", t["notes"]]
    return "\n".join(lines) + "\n"


def gallery() -> str:
    """Markdown of the gallery pictures, in the order gallery.py wrote them."""
    manifest = DOCS / "gallery" / "gallery.json"
    if not manifest.exists():
        return "No pictures yet: run `.venv/bin/python docs/gallery.py`.\n"
    out = []
    for item in json.loads(manifest.read_text())["pictures"]:
        out.append(f"## {item['title']}\n\n{item['caption']}\n\n"
                   f"![{item['title']}](gallery/{item['file']})\n")
    return "\n".join(out)


def expand(markdown: str) -> str:
    def one(m: re.Match) -> str:
        if m.group(1) == "cli":
            return cli_reference()
        if m.group(1) == "gallery":
            return gallery()
        return benchmark_tables(m.group(2), m.group(3))

    return MARKER.sub(one, markdown)


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001 - mkdocs' signature
    return expand(markdown)


def on_config(config):
    """The "Notebooks" section of the menu lists every notebook of ``notebooks/``, each under
    the title of its first heading, so that a new notebook is on the site without an edit."""
    for item in config["nav"] or []:
        if isinstance(item, dict) and "Notebooks" in item:
            item["Notebooks"] = [f"notebooks/{p.name}"
                                 for p in sorted((DOCS / "notebooks").glob("*.ipynb"))]
    return config


if __name__ == "__main__":
    print(expand(Path(sys.argv[1]).read_text()))
