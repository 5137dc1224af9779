"""Free text from input files, as data: validation and one escaping function per target.

Names, units, descriptions and file names from a description reach generated C, generated
Python, Markdown and HTML. None of them may ever become code there: every such string goes
through the escaping function of the target it lands in, which keeps printable ASCII except the
characters that could end the comment or literal, and writes everything else (newlines, control
characters, non-ASCII) as visible escapes. Units and descriptions are also validated at load
time as single printable lines of bounded length, so a bad file is refused before any output.
"""

from __future__ import annotations

import html

__all__ = ["MAX_UNIT", "MAX_DESCRIPTION", "visible", "c_comment", "python_comment",
           "python_string", "markdown", "html_text", "one_line"]

MAX_UNIT = 40            # characters of a unit ("kg m^2", "N m/(rad/s)")
MAX_DESCRIPTION = 400    # characters of a description


def visible(text) -> str:
    """``text`` as printable ASCII: backslash, control characters, newlines and non-ASCII
    written as Python-style escapes (\\n, \\x1b, \\u210e), so nothing in it can start a line."""
    out = []
    for ch in str(text):
        code = ord(ch)
        if ch == "\\":
            out.append("\\\\")
        elif 32 <= code < 127:
            out.append(ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif code < 256:
            out.append(f"\\x{code:02x}")
        elif code < 0x10000:
            out.append(f"\\u{code:04x}")
        else:
            out.append(f"\\U{code:08x}")
    return "".join(out)


def c_comment(text) -> str:
    """Text safe inside a C ``/* ... */`` comment: one line, no ``*/``, ``/*`` or trigraph."""
    s = visible(text)
    while "*/" in s or "/*" in s or "??" in s:
        s = s.replace("*/", "* /").replace("/*", "/ *").replace("??", "? ?")
    return s


def python_comment(text) -> str:
    """Text safe after ``#`` in Python: one line of printable ASCII."""
    return visible(text)


def python_string(text) -> str:
    """A Python string literal (with its quotes) whose value is ``text``."""
    return ascii(str(text))


def markdown(text) -> str:
    """Text shown literally in GitHub Markdown: one line, HTML special characters escaped,
    the characters that make emphasis, code, links, math or a block at the start of a line
    backslash-escaped. ``|`` is left to the table that holds the text (Doc escapes cells)."""
    s = html.escape(" ".join(str(text).split()), quote=False)
    # "_" stays: intraword underscores are literal in GitHub Markdown, and file names have them.
    s = "".join("\\" + ch if ch in "\\`*[]$~" else ch for ch in s)
    return "\\" + s if s[:1] in ("#", "+", "-", ">", "=") else s


def html_text(text) -> str:
    """Text shown literally in HTML (one line)."""
    return html.escape(" ".join(str(text).split()), quote=True)


def one_line(text, limit=300) -> str:
    """A message for one stderr line: control characters escaped, truncated to ``limit``."""
    s = visible(text).replace("\\\\", "\\")
    return s if len(s) <= limit else s[:limit - 15] + f"... ({len(s)} chars)"
