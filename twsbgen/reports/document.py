"""The one document builder of every command's Markdown and HTML: :class:`Doc`.

A report is a list of blocks (headings, paragraphs, lists, tables, images, comments) printed as
GitHub Markdown or as a standalone HTML page. Commands build their reports with it instead of
writing Markdown by hand, so escaping (a ``|`` in a table cell, HTML special characters) is
done in one place.
"""

from __future__ import annotations

import html
import math
import re

from .. import text as free_text

__all__ = ["Doc", "markdown_table", "table_number"]


class Doc:
    """A report as a list of blocks, printed as Markdown or as standalone HTML.

    Inline text may use **bold**, `code` and bad(...) (a finding: in Markdown in bold capitals,
    **FELL**, which renders alike on GitHub and reads in an editor; in HTML in red).
    """
    RED = "\x00red:"

    def __init__(self):
        self.blocks = []

    def h(self, level, text):
        self.blocks.append(("h", level, text))

    def p(self, text):
        self.blocks.append(("p", text))

    def ul(self, items):
        self.blocks.append(("ul", list(items)))

    def table(self, header, rows):
        self.blocks.append(("table", list(header), [list(r) for r in rows]))

    def img(self, path, alt):
        self.blocks.append(("img", path, alt))

    def comment(self, text):
        self.blocks.append(("comment", text))

    LITERAL = "\x00lit:"

    @classmethod
    def literal(cls, value):
        """Free text from an input file (a description, a unit, a file name), shown as it is:
        escaped for Markdown or HTML when printed, never read as markup. Survives string
        concatenation, like :meth:`bad`."""
        return f"{cls.LITERAL}{str(value).encode('utf-8').hex()}\x00"

    @classmethod
    def code(cls, value):
        """Free text shown as inline code (a file or robot name): like :meth:`literal`."""
        return f"\x00code:{str(value).encode('utf-8').hex()}\x00"

    @classmethod
    def _literals(cls, text, escape):
        return re.sub("\x00lit:([0-9a-f]*)\x00",
                      lambda m: escape(bytes.fromhex(m.group(1)).decode("utf-8")), text)

    @classmethod
    def _codes(cls, text, render):
        return re.sub("\x00code:([0-9a-f]*)\x00",
                      lambda m: render(bytes.fromhex(m.group(1)).decode("utf-8")), text)

    @classmethod
    def bad(cls, text):
        """A finding: any text (an ipopt status, a number), in Markdown in bold capitals (its
        Markdown characters escaped), in HTML in red. Survives string concatenation, like
        :meth:`literal`."""
        return f"{cls.RED}{str(text).encode('utf-8').hex()}\x00"

    @classmethod
    def _red(cls, text, render):
        return re.sub("\x00red:([0-9a-f]*)\x00",
                      lambda m: render(bytes.fromhex(m.group(1)).decode("utf-8")), text)

    @classmethod
    def _inline_md(cls, text):
        # a finding in bold capitals: no colour that GitHub, an editor and a terminal all show
        s = cls._red(str(text), lambda v: "**" + free_text.markdown(v.upper()) + "**")
        s = cls._codes(s, lambda v: "`" + free_text.visible(v).replace("`", "'") + "`")
        return cls._literals(s, free_text.markdown)

    @classmethod
    def _inline_html(cls, text):
        s = html.escape(str(text), quote=False)
        s = cls._red(s, lambda v: '<strong class="bad">' + html.escape(v, quote=False) + "</strong>")
        s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
        s = re.sub(r"`(.+?)`", r"<code>\1</code>", s)
        s = cls._codes(s, lambda v: "<code>" + free_text.html_text(v) + "</code>")
        return cls._literals(s, free_text.html_text)

    @staticmethod
    def _comment(text):
        # Nothing in a comment may close it ("-->") or start a line.
        return free_text.visible(text).replace("--", "- -").replace("<", "(").replace(">", ")")

    def markdown(self):
        out = []
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out += ["#" * b[1] + " " + self._inline_md(b[2]), ""]
            elif kind == "p":
                out += [self._inline_md(b[1]), ""]
            elif kind == "ul":
                out += ["- " + self._inline_md(i) for i in b[1]] + [""]
            elif kind == "table":
                def cell(c):  # a literal | inside a cell would split it (|e|, |z|)
                    return self._inline_md(c).replace("|", "\\|")
                out.append("| " + " | ".join(cell(c) for c in b[1]) + " |")
                out.append("|" + "---|" * len(b[1]))
                out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in b[2]]
                out.append("")
            elif kind == "img":
                out += [f"![{b[2]}]({b[1]})", ""]
            elif kind == "comment":
                out.append(f"<!-- {self._comment(b[1])} -->")
        return "\n".join(out).rstrip("\n") + "\n"

    def html(self, title):
        out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
               f"<title>{self._literals(html.escape(title), free_text.html_text)}</title>",
               "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em;"
               "line-height:1.4}table{border-collapse:collapse;margin:0.5em 0}"
               "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
               "th{background:#eee}.bad{color:#c00}img{max-width:100%}"
               "code{background:#f4f4f4;padding:0 2px}</style>", "</head>", "<body>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out.append(f"<h{b[1]}>{self._inline_html(b[2])}</h{b[1]}>")
            elif kind == "p":
                out.append(f"<p>{self._inline_html(b[1])}</p>")
            elif kind == "ul":
                out.append("<ul>" + "".join(f"<li>{self._inline_html(i)}</li>" for i in b[1]) + "</ul>")
            elif kind == "table":
                out.append("<table><tr>" + "".join(f"<th>{self._inline_html(c)}</th>" for c in b[1])
                           + "</tr>")
                out += ["<tr>" + "".join(f"<td>{self._inline_html(c)}</td>" for c in r) + "</tr>"
                        for r in b[2]]
                out.append("</table>")
            elif kind == "img":
                out.append(f'<p><img src="{html.escape(b[1])}" alt="{html.escape(b[2])}"></p>')
            elif kind == "comment":
                out.append(f"<!-- {html.escape(self._comment(b[1]))} -->")
        out += ["</body>", "</html>"]
        return "\n".join(out) + "\n"


def markdown_table(header, rows) -> str:
    """A Markdown table of ``header`` and ``rows`` (cells escaped as in :class:`Doc`)."""
    doc = Doc()
    doc.table(header, rows)
    return doc.markdown()


def table_number(v, digits=4):
    """A number for a table: 4 significant digits, inf, or a dash for None."""
    if v is None:
        return "-"
    if isinstance(v, str):
        return "∞" if v == "inf" else ("-∞" if v == "-inf" else v)
    v = float(v)
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "∞" if v > 0 else "-∞"
    text = f"{v:.{digits}g}"
    return "0" if float(text) == 0 else text
