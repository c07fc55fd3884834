"""One LaTeX table writer for `rlc compare --format latex` and `rlc reproduce --format latex`.

A `table` environment with a booktabs `tabular` (\\toprule, \\midrule, \\bottomrule: the preamble needs
`\\usepackage{booktabs}`), a caption and a label, and footnotes below the rules. Cells are text: LaTeX's special
characters are escaped, "±" becomes $\\pm$ and an "a x b" product (a QP size) becomes $a \\times b$.
"""

from __future__ import annotations

import re

from .runs import plain

_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
            "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
_MATH = {"±": r"$\pm$", "≤": r"$\leq$", "≥": r"$\geq$", "×": r"$\times$", "θ": r"$\theta$", "ρ": r"$\rho$",
         "Δ": r"$\Delta$", "Θ": r"$\Theta$", "∈": r"$\in$", "ξ": r"$\xi$", "<": r"$<$", ">": r"$>$", "|": r"$|$"}
_ASCII = (("<=", "≤"), (">=", "≥"), ("+-", "±"))  # the ASCII spellings in the reproduction tables
_PRODUCT = re.compile(r"^(\d+) x (\d+)$")


def escape(cell) -> str:
    """A cell's text as LaTeX: control characters dropped, specials escaped, `a x b` as $a \\times b$."""
    s = plain(cell, keep_newlines=False)
    m = _PRODUCT.match(s.strip())
    if m:
        return rf"${m[1]} \times {m[2]}$"
    for a, u in _ASCII:
        s = s.replace(a, u)
    return "".join(_SPECIAL.get(c) or _MATH.get(c) or c for c in s)


def table(heads: list[str], rows: list[list], align: str, caption: str, label: str,
          notes: list[str] = (), colsep_pt: float | None = None) -> str:
    """The table as LaTeX source; `align` is the tabular column spec (one letter per column, e.g. "lllrr");
    `colsep_pt` sets \\tabcolsep inside the table (LaTeX's default is 6 pt)."""
    if len(align) != len(heads):
        raise ValueError(f"align {align!r} has {len(align)} columns, the table {len(heads)}")
    out = [r"\begin{table}[htbp]", r"\centering",
           *([rf"\setlength{{\tabcolsep}}{{{colsep_pt:g}pt}}"] if colsep_pt is not None else []),
           rf"\caption{{{escape(caption)}}}",
           rf"\label{{{plain(label, keep_newlines=False)}}}", rf"\begin{{tabular}}{{{align}}}", r"\toprule",
           " & ".join(escape(h) for h in heads) + r" \\", r"\midrule"]
    out += [" & ".join(escape(c) for c in r) + r" \\" for r in rows]
    out += [r"\bottomrule", r"\end{tabular}"]
    if notes:
        out += [r"\par\smallskip", r"{\footnotesize " + r" \\ ".join(escape(n) for n in notes) + "}"]
    out.append(r"\end{table}")
    return "\n".join(out)
