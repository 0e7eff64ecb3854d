"""Every string from outside (paths, model names, descriptions, units) that enters generated
C goes through one of these, made safe for its context. A comment cannot be closed (`*/`),
continued (a trailing backslash, the `??/` trigraph) or split (newlines). Identifiers are
checked, never repaired (modelgen.identifiers)."""
from __future__ import annotations


def c_comment(text) -> str:
    """``text`` as one line that is inert inside a /* */ comment: printable ASCII only (other
    characters as \\uXXXX), no newline, no `*/` or `/*`, no trigraph `??`, no backslash run."""
    out = []
    for ch in str(text):
        if ch == "\\":
            out.append("\\\\")
        elif 0x20 <= ord(ch) < 0x7F:
            out.append(ch)
        else:
            out.append(f"\\u{ord(ch):04x}" if ord(ch) <= 0xFFFF else f"\\U{ord(ch):08x}")
    s = "".join(out)
    s = s.replace("*/", "* /").replace("/*", "/ *")
    while "??" in s:
        s = s.replace("??", "? ?")
    return s


def c_string(text) -> str:
    """``text`` as a C string literal (quotes included), ASCII with escapes."""
    out = []
    for ch in str(text):
        o = ord(ch)
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "?":
            out.append("\\?")  # no trigraphs
        elif 0x20 <= o < 0x7F:
            out.append(ch)
        elif o <= 0xFF:
            out.append(f"\\{o:03o}")
        else:
            out.append("?")
    return '"' + "".join(out) + '"'
