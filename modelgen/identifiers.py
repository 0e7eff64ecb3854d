"""What may name a generated C symbol: the rule shared by models (symbol names), configs (the
prefix) and the code generator."""
from __future__ import annotations

import re

C_KEYWORDS = frozenset("""auto break case char const continue default do double else enum extern float
for goto if inline int long register restrict return short signed sizeof static struct switch typedef
union unsigned void volatile while _Bool _Complex _Imaginary""".split())
CXX_KEYWORDS = frozenset("""alignas alignof and and_eq asm bitand bitor bool catch char8_t char16_t char32_t
class compl concept consteval constexpr constinit const_cast co_await co_return co_yield decltype delete
dynamic_cast explicit export false friend mutable namespace new noexcept not not_eq nullptr operator or
or_eq private protected public reinterpret_cast requires static_assert static_cast template this
thread_local throw true try typeid typename using virtual wchar_t xor xor_eq""".split())
# Names the header's own includes and the firmware's toolchain define; a prefix equal to one of
# them (or whose guard PREFIX_H is one) would collide.
RESERVED = frozenset("""assert errno math stdint stddef stdlib stdio string float limits fenv complex
tgmath time signal setjmp stdarg stdbool iso646 ctype locale wchar wctype inttypes isfinite isnan isinf
sin cos tan sqrt exp log pow fabs floor ceil main""".split())
IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def identifier_problem(name) -> str | None:
    """Why ``name`` cannot be a C/C++ identifier of ours (None if it can)."""
    if not isinstance(name, str) or not IDENTIFIER.fullmatch(name):
        return "is not a C identifier (a letter, then letters, digits or _)"
    if name in C_KEYWORDS or name in CXX_KEYWORDS:
        return "is a C or C++ keyword"
    if "__" in name:
        return "contains a double underscore (reserved in C and C++)"
    if name.lower() in RESERVED:
        return "collides with a standard header's name or guard"
    return None
