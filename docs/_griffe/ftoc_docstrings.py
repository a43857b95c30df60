"""A griffe extension: read ftoc's docstrings as the API pages show them (docs/docs.md).

ftoc's docstrings follow numpydoc, with two habits of their own that the numpy parser of
mkdocstrings would misread:

* a parameter or attribute often carries its description on the name's line,
  ``name : what it is, in words``, its type being the signature's hint; a text after
  ``" : "`` that is not a type (``float``, ``list of float``, ``Encoder | None``) is moved to
  the description, and the type comes from the hint;
* Sphinx roles (``:func:`ftoc.run.simulate```, ``:class:`~ftoc.result.Result```) become
  inline code, and a paragraph after the last item of a parameter section (not indented,
  not an item) goes under a Notes heading instead of being read as a parameter.

The source stays as written; only the text handed to the parser changes.
"""

from __future__ import annotations

import ast
import re

import griffe

#: numpydoc sections whose entries are ``name : type`` items
_ITEM_SECTIONS = {"parameters", "other parameters", "attributes", "keyword arguments",
                  "other arguments", "methods"}
_HEADER_RULE = re.compile(r"-{3,}\s*")
_ITEM = re.compile(r"(?P<names>\*{0,2}[A-Za-z_]\w*(?:\s*,\s*\*{0,2}[A-Za-z_]\w*)*)"
                   r"(?:\s+:\s*(?P<rest>.*))?")
_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj|const|ref):`~?([^`]+)`")
_TYPE_CHARS = re.compile(r"[\w.\[\]|, ]+")
_TYPE_WORDS = re.compile(r"\w+(?: of \w+(?: or \w+)?)?(?:, optional)?")


def is_type(text: str) -> bool:
    """Whether the text after ``name :`` reads as a type (numpydoc) rather than prose."""
    text = text.strip()
    if not text or not _TYPE_CHARS.fullmatch(text):
        return False
    if _TYPE_WORDS.fullmatch(text):
        return True
    try:
        ast.parse(text.removesuffix(", optional"), mode="eval")
    except SyntaxError:
        return False
    return True


def _role(match: re.Match) -> str:
    target = match.group(1)
    if match.group(0).count("~"):
        target = target.rsplit(".", 1)[-1]
    return f"``{target}``"


def rewrite(doc: str) -> str:
    """The docstring ``doc`` (already dedented) as the numpy parser should read it."""
    doc = _ROLE.sub(_role, doc)
    lines = doc.splitlines()
    out: list[str] = []
    section = None
    blank = False
    i = 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() and not line[0].isspace() and _HEADER_RULE.fullmatch(nxt):
            section = line.strip().lower()
            out += [line, nxt]
            i += 2
            blank = False
            continue
        if section in _ITEM_SECTIONS and line.strip() and not line[0].isspace():
            m = _ITEM.fullmatch(line.rstrip())
            if m is None:
                if blank:  # prose after the items: a Notes section of its own
                    out += ["Notes", "-----"]
                    section = "notes"
                out.append(line)
            elif m.group("rest") is not None and not is_type(m.group("rest")):
                out += [m.group("names"), "    " + m.group("rest")]
            else:
                out.append(line)
        else:
            out.append(line)
        blank = not line.strip()
        i += 1
    return "\n".join(out)


class FtocDocstrings(griffe.Extension):
    """Rewrite the docstrings of every object of a loaded package (see the module)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        stack: list[griffe.Object] = [pkg]
        seen: set[int] = set()
        while stack:
            obj = stack.pop()
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            if obj.docstring is not None:
                obj.docstring.value = rewrite(obj.docstring.value)
            stack.extend(m for m in obj.members.values() if not m.is_alias)
