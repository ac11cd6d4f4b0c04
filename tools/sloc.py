"""Line count of ``wb_ocp/``: code lines (not blank, not comment-only, not in a docstring) and all lines.

``python tools/sloc.py`` counts the tracked files of the working tree; ``python tools/sloc.py REV``
those of a git revision. Issue 9 measured the architecture refactor with it.
"""

from __future__ import annotations

import ast
import io
import subprocess
import sys
import tokenize


def code_lines(src: str) -> int:
    doc: set[int] = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and \
                    isinstance(first.value.value, str):
                doc.update(range(first.lineno, first.end_lineno + 1))
    lines: set[int] = set()
    skip = (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER)
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type not in skip:
            lines.update(n for n in range(tok.start[0], tok.end[0] + 1) if n not in doc)
    return len(lines)


def main() -> None:
    rev = sys.argv[1] if len(sys.argv) > 1 else None
    cmd = ["git", "ls-files", "wb_ocp"] if rev is None else ["git", "ls-tree", "-r", "--name-only", rev, "wb_ocp"]
    files = [f for f in subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.split()
             if f.endswith(".py")]
    code = total = 0
    for f in files:
        if rev is None:
            with open(f, encoding="utf-8") as fh:
                src = fh.read()
        else:
            src = subprocess.run(["git", "show", f"{rev}:{f}"], capture_output=True, text=True, check=True).stdout
        code += code_lines(src)
        total += src.count("\n")
    print(f"{rev or 'working tree'}: {code} code lines, {total} lines in {len(files)} files")


if __name__ == "__main__":
    main()
