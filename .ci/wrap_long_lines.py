"""Split the lines ruff's E501 reports that `ruff format` cannot: a string literal alone on its
line inside brackets becomes two adjacent literals (split at a space outside any {...}); a
comment line becomes two comment lines. Whatever else is left is printed for hand-fixing.

    python .ci/wrap_long_lines.py PATH...      (then: ruff format PATH...)
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

LIMIT = 100
LITERAL = re.compile(r'^(\s*)(f?)"(.*)"(,?)$')


def split_literal(ind: str, f: str, body: str, comma: str) -> list[str] | None:
    if body.startswith('"') or body.endswith('"') or '"' in body:
        return None  # a docstring or a quote inside: by hand
    depth, best = 0, None
    for i, ch in enumerate(body):
        depth += (ch == "{") - (ch == "}")
        if ch == " " and depth == 0 and i < LIMIT - len(ind) - len(f) - 2:
            best = i
    if not best:
        return None
    a, b = body[: best + 1], body[best + 1 :]
    fa, fb = (f if "{" in a else ""), (f if "{" in b else "")
    return [f'{ind}{fa}"{a}"', f'{ind}{fb}"{b}"{comma}']


def split_comment(line: str) -> list[str] | None:
    stripped = line.lstrip()
    ind, text = line[: len(line) - len(stripped)], stripped[1:].strip()
    cut = text.rfind(" ", 0, LIMIT - len(ind) - 2)
    return None if cut <= 0 else [f"{ind}# {text[:cut]}", f"{ind}# {text[cut + 1 :]}"]


def main(paths: list[str]) -> int:
    out = subprocess.run(
        ["ruff", "check", "--select", "E501", "--output-format", "json", *paths],
        capture_output=True,
        text=True,
    ).stdout
    rows: dict[str, list[int]] = {}
    for item in json.loads(out or "[]"):
        rows.setdefault(item["filename"], []).append(item["location"]["row"])
    left = 0
    for name, numbers in rows.items():
        with open(name) as f:
            lines = f.read().split("\n")
        for r in sorted(numbers, reverse=True):
            line = lines[r - 1]
            m = LITERAL.match(line)
            new = (
                split_comment(line)
                if line.lstrip().startswith("#")
                else (split_literal(*m.groups()) if m else None)
            )
            if new is None:
                print(f"{name}:{r}: {line.strip()[:80]}")
                left += 1
            else:
                lines[r - 1 : r] = new
        with open(name, "w") as f:
            f.write("\n".join(lines))
    print(f"{left} lines left to wrap by hand", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or ["."]))
