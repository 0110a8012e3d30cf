"""A report as plain data (sections of paragraphs, tables, pictures and picture grids), and
its two renderings: one self-contained HTML page and a Markdown twin.

The HTML embeds every picture as a base64 PNG ``data:`` URI and carries its own small style
sheet: no external file, font, script or network request, so it opens offline and can be
mailed as one file. The Markdown writes the pictures as files into a folder beside it.

Every table is also written as CSV and as a LaTeX ``booktabs`` tabular into that folder
(``report_files/<table>.csv`` and ``.tex``); the Markdown links the files, the HTML carries
the same two files as ``data:`` download links (so the page still refers to nothing outside).
"""

from __future__ import annotations

import base64
import csv
import html
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

from dicc.datasets.io import atomic_write_bytes

PICTURE_FOLDER = "report_files"
_OWN_SUFFIXES = (".png", ".csv", ".tex")  # what write() puts in PICTURE_FOLDER
NUMERIC = re.compile(r"[-+0-9.,/ %–\[\]]+(\(own\))?")  # cells drawn right-aligned
LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                 "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                 "^": r"\textasciicircum{}", "–": "--", "<": r"\textless{}", ">": r"\textgreater{}"}


@dataclass
class Picture:
    """A PNG; ``name`` (a file stem, unique in the report) names its Markdown file."""

    name: str
    png: bytes
    caption: str = ""


@dataclass
class Paragraph:
    text: str


@dataclass
class Table:
    """Cells are text; ``caption`` goes above, ``note`` below. ``name``: the stem of its CSV
    and LaTeX files (unique in the report; :func:`write` names tables left empty)."""

    columns: list[str]
    rows: list[list[str]]
    caption: str = ""
    note: str = ""
    name: str = ""


@dataclass
class Grid:
    """Pictures in rows (each with a label) under column headings; None leaves a cell empty
    with ``empty`` as its text."""

    columns: list[str]
    rows: list[tuple[str, list[Picture | None]]]
    caption: str = ""
    empty: str = "n/a"


Block = Paragraph | Table | Picture | Grid


@dataclass
class Section:
    title: str
    blocks: list[Block] = field(default_factory=list)

    def add(self, *blocks: Block) -> Section:
        self.blocks.extend(blocks)
        return self


@dataclass
class Document:
    title: str
    preamble: list[Block]
    sections: list[Section]

    def blocks(self) -> list[Block]:
        return [*self.preamble, *(b for s in self.sections for b in s.blocks)]

    def tables(self) -> list[Table]:
        return [b for b in self.blocks() if isinstance(b, Table)]

    def pictures(self) -> list[Picture]:
        found = []
        for block in self.blocks():
            if isinstance(block, Picture):
                found.append(block)
            elif isinstance(block, Grid):
                found += [p for _, row in block.rows for p in row if p is not None]
        return found


# ---------------------------------------------------------------------------- HTML

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em auto;
       max-width: 1200px; padding: 0 1em; color: #222; line-height: 1.45; }
h1 { font-size: 1.7em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; } td.num { text-align: right; white-space: nowrap; }
caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: 0.3em; }
.note { color: #555; font-size: 0.85em; margin-top: -1em; }
.files { font-size: 0.8em; margin-top: -0.8em; }
figure { margin: 0.6em 0 1.4em; } figcaption { color: #555; font-size: 0.85em; }
img { max-width: 100%; height: auto; }
table.grid { width: 100%; table-layout: fixed; } table.grid th:first-child { width: 16%; }
table.grid td { text-align: center; }
"""


def _esc(text: str) -> str:
    return html.escape(text, quote=True)


def _td(text: str) -> str:
    numeric = NUMERIC.fullmatch(text) is not None
    return f'<td class="num">{_esc(text)}</td>' if numeric else f"<td>{_esc(text)}</td>"


def _data_uri(picture: Picture) -> str:
    return "data:image/png;base64," + base64.b64encode(picture.png).decode("ascii")


def _img(picture: Picture) -> str:
    return f'<img alt="{_esc(picture.caption or picture.name)}" src="{_data_uri(picture)}">'


def _html_block(block: Block) -> str:
    if isinstance(block, Paragraph):
        return f"<p>{_esc(block.text)}</p>"
    if isinstance(block, Picture):
        caption = f"<figcaption>{_esc(block.caption)}</figcaption>" if block.caption else ""
        return f"<figure>{_img(block)}{caption}</figure>"
    if isinstance(block, Table):
        head = "".join(f"<th>{_esc(c)}</th>" for c in block.columns)
        body = "".join("<tr>" + "".join(map(_td, row)) + "</tr>" for row in block.rows)
        caption = f"<caption>{_esc(block.caption)}</caption>" if block.caption else ""
        note = f'<p class="note">{_esc(block.note)}</p>' if block.note else ""
        links = " ".join(
            f'<a download="{_esc(block.name)}.{ext}" href="data:{kind};base64,'
            f'{base64.b64encode(text.encode()).decode("ascii")}">{ext.upper()}</a>'
            for ext, kind, text in (("csv", "text/csv", to_csv(block)),
                                    ("tex", "application/x-tex", to_latex(block))))
        files = f'<p class="files">as {links}</p>' if block.name else ""
        return f"<table>{caption}<tr>{head}</tr>{body}</table>{note}{files}"
    head = "".join(f"<th>{_esc(c)}</th>" for c in ["", *block.columns])
    body = "".join(
        f"<tr><th>{_esc(label)}</th>"
        + "".join(f"<td>{_img(p) if p else _esc(block.empty)}</td>" for p in row) + "</tr>"
        for label, row in block.rows
    )
    caption = f"<caption>{_esc(block.caption)}</caption>" if block.caption else ""
    return f'<table class="grid">{caption}<tr>{head}</tr>{body}</table>'


def to_html(document: Document) -> str:
    """The whole page as one string; nothing in it refers to anything outside it."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_esc(document.title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{_esc(document.title)}</h1>",
        *map(_html_block, document.preamble),
    ]
    for section in document.sections:
        parts.append(f"<h2>{_esc(section.title)}</h2>")
        parts += map(_html_block, section.blocks)
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# ---------------------------------------------------------------------------- Markdown


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_link(picture: Picture) -> str:
    return f"![{_cell(picture.caption or picture.name)}]({PICTURE_FOLDER}/{picture.name}.png)"


def _md_table(columns: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(map(_cell, columns)) + " |",
             "| " + " | ".join("---" for _ in columns) + " |"]
    return lines + ["| " + " | ".join(map(_cell, row)) + " |" for row in rows]


def _md_block(block: Block) -> list[str]:
    if isinstance(block, Paragraph):
        return [block.text, ""]
    if isinstance(block, Picture):
        caption = [f"*{block.caption}*", ""] if block.caption else []
        return [_md_link(block), "", *caption]
    if isinstance(block, Table):
        caption = [f"**{block.caption}**", ""] if block.caption else []
        note = [f"*{block.note}*", ""] if block.note else []
        files = ([f"As [CSV]({PICTURE_FOLDER}/{block.name}.csv), "
                  f"[LaTeX]({PICTURE_FOLDER}/{block.name}.tex)", ""] if block.name else [])
        return [*caption, *_md_table(block.columns, block.rows), "", *note, *files]
    rows = [[label, *(_md_link(p) if p else block.empty for p in row)]
            for label, row in block.rows]
    caption = [f"**{block.caption}**", ""] if block.caption else []
    return [*caption, *_md_table(["", *block.columns], rows), ""]


def to_markdown(document: Document) -> str:
    """The report in Markdown; pictures are linked from ``report_files/<name>.png``."""
    lines = [f"# {document.title}", ""]
    for block in document.preamble:
        lines += _md_block(block)
    for section in document.sections:
        lines += [f"## {section.title}", ""]
        for block in section.blocks:
            lines += _md_block(block)
    return "\n".join(lines).rstrip() + "\n"


# ---------------------------------------------------------------------------- CSV, LaTeX


def to_csv(table: Table) -> str:
    """The table as CSV: a header row, then the rows, cells as shown."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(table.columns)
    writer.writerows(table.rows)
    return buffer.getvalue()


def latex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (``_`` -> ``\\_``, ``%`` ...)."""
    return "".join(LATEX_SPECIAL.get(char, char) for char in text)


def _latex_row(cells: list[str]) -> str:
    return " & ".join(map(latex_escape, cells)) + r" \\"


def to_latex(table: Table) -> str:
    """The table as a ``booktabs`` tabular (``\\usepackage{booktabs}``), caption and note as
    comments: first column left-aligned, the others right-aligned."""
    row = _latex_row
    comment = [f"% {line}" for line in (table.caption, table.note) if line]
    return "\n".join([
        *comment,
        r"\begin{tabular}{l" + "r" * (len(table.columns) - 1) + "}",
        r"\toprule", row(table.columns), r"\midrule", *map(row, table.rows), r"\bottomrule",
        r"\end{tabular}",
    ]) + "\n"


def _name_tables(document: Document) -> None:
    """Give every unnamed table a unique file stem from its position and caption."""
    used = {t.name for t in document.tables() if t.name}
    for number, table in enumerate(document.tables(), start=1):
        if table.name:
            continue
        slug = re.sub(r"[^A-Za-z0-9]+", "-", table.caption or "table").strip("-").lower()[:40]
        table.name = f"table-{number:02d}-{slug or 'table'}"
        if table.name in used:
            raise ValueError(f"table name {table.name} repeats")
        used.add(table.name)


def write(document: Document, out: str | Path) -> dict[str, Path]:
    """Write ``out/report.html``, ``out/report.md``, ``out/report_files/*.png`` and each
    table's ``.csv`` and ``.tex`` there, each atomically; the pages last, so that a page
    never links a file not yet written. Then remove the ``.png``, ``.csv`` and ``.tex``
    files of ``report_files/`` that this report did not write: left by an earlier report
    into the same folder (tables and pictures are numbered, so adding a model renumbers
    them), they would pass for parts of this one. Other files there are kept."""
    out = Path(out)
    names = [p.name for p in document.pictures()]
    if len(names) != len(set(names)):
        raise ValueError(f"picture names repeat: {sorted(n for n in names if names.count(n) > 1)}")
    _name_tables(document)
    files = out / PICTURE_FOLDER
    written = {f"{picture.name}.png": picture.png for picture in document.pictures()}
    for table in document.tables():
        written[f"{table.name}.csv"] = to_csv(table).encode()
        written[f"{table.name}.tex"] = to_latex(table).encode()
    for name, data in written.items():
        atomic_write_bytes(files / name, data)
    paths = {"markdown": out / "report.md", "html": out / "report.html"}
    atomic_write_bytes(paths["markdown"], to_markdown(document).encode())
    atomic_write_bytes(paths["html"], to_html(document).encode())
    for stale in files.iterdir() if files.is_dir() else ():
        if stale.suffix in _OWN_SUFFIXES and stale.name not in written and stale.is_file():
            stale.unlink()
    return paths
