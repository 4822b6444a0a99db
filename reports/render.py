"""Writing a built :class:`~reports.tables.Table` as LaTeX (booktabs), Markdown and tidy CSV.

The LaTeX comes from :meth:`pandas.io.formats.style.Styler.to_latex`: booktabs ``\\toprule``/``\\midrule``/
``\\bottomrule`` (``hrules``), caption, label, placement, column format, row groups with their repeated labels left
blank (``multirow_align="naive"``), ``\\multicolumn`` column groups and bold best cells (a ``textbf: --rwrap``
style). Three details the Styler cannot write are added afterwards, each by a small function that says why:
:func:`_booktabs_rules` (rules between row groups), :func:`_reference_rules` (the rule above a block of reference
rows) and :func:`_name_row_axes` (the row-axis names in the header).

Reference rows (``Table.reference``: the reference predictors, ``reports/tables.yaml`` ``references``) are italic
in both formats and never bold; the LaTeX sets them apart with a rule, the Markdown lists the table's
``flags`` (:func:`reports.tables.reference_flags`) under it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from reports.aggregate import describe_over
from reports.tables import UNDEFINED, Entry, SpecError, Table


def axis_name(specs: Mapping[str, Any], axis: str) -> str:
    """Display name of an axis (``axis_names`` in the specs, else the axis key)."""
    return str((specs.get("axis_names") or {}).get(axis, axis))


# --- captions: LaTeX -> Markdown text ----------------------------------------------------------------------------

_SYMBOLS = ((r"\pm", "±"), (r"\times", "×"), (r"\uparrow", "↑"), (r"\downarrow", "↓"), ("---", "—"), ("--", "–"),
            ("~", " "))


def _group_end(text: str, start: int) -> int:
    """The index just past the brace group that opens at ``text[start]`` (``{``; escaped ``\\{``/``\\}`` skipped)."""
    depth, i = 0, start
    while i < len(text):
        if text[i] == "\\":
            i += 2
            continue
        depth += {"{": 1, "}": -1}.get(text[i], 0)
        if depth == 0:
            return i + 1
        i += 1
    raise SpecError(f"unbalanced braces in the caption {text!r}")


def _unwrap(text: str, command: str, keep: str = "") -> str:
    """``text`` with every ``command{arg}`` replaced by ``keep + arg`` (``arg`` brace-balanced, so nested groups
    such as ``\\textbf{$FID_{tr}$}`` are kept whole); a ``command`` that is itself escaped (``\\_{``) is left alone."""
    out, i = [], 0
    while (k := text.find(command + "{", i)) >= 0:
        if not command.startswith("\\") and k > 0 and text[k - 1] == "\\":
            out.append(text[i:k + len(command)])
            i = k + len(command)
            continue
        end = _group_end(text, k + len(command))
        out.append(text[i:k] + keep + text[k + len(command) + 1:end - 1])
        i = end
    return "".join(out) + text[i:]


def _plain(latex: str) -> str:
    """A caption's LaTeX as Markdown text: ``\\textbf``/``\\emph``/``\\textit`` unwrapped, math de-dollared
    (``$FID_{tr}$`` -> ``FID_tr``), ``\\pm``, ``\\times``, arrows, dashes and ``~`` as characters, escaped
    ``\\% \\& \\_ \\# \\$`` unescaped."""
    text = latex
    for command, keep in ((r"\textbf", ""), (r"\emph", ""), (r"\textit", ""), ("_", "_"), ("^", "^")):
        text = _unwrap(text, command, keep)
    for a, b in _SYMBOLS:
        text = text.replace(a, b)
    text = re.sub(r"(?<!\\)\$", "", text)  # math shifts, not an escaped dollar
    text = re.sub(r"\\([%&_#$])", r"\1", text)
    return " ".join(text.split())


def caption(t: Table, over: str, latex: bool) -> str:
    """The spec's caption, what the ± is over, and a note on empty cells (Markdown: without the leading bold title,
    which :func:`to_markdown` writes itself)."""
    text = " ".join(str(t.spec.get("caption", t.spec.get("title", t.name))).split())
    if not latex and text.startswith("\\textbf{"):
        text = text[_group_end(text, len("\\textbf")):].lstrip()
    if t.spec.get("kind", "stats") != "values":
        text += " " + describe_over(over, t.n_train, t.n_eval)
    if t.note and any(t.reference):
        text += " " + t.note
    if t.missing:
        text += " --- marks a missing run."
    elif any(c == "—" for row in t.text_md for c in row) and t.spec.get("kind", "stats") != "values":
        text += " --- marks a metric the runs did not compute."
    if any(c == UNDEFINED for row in t.text_md for c in row):
        text += f" {UNDEFINED}: undefined (a correlation with a constant side)."
    return text if latex else _plain(text)


# --- LaTeX -------------------------------------------------------------------------------------------------------


def _axis_index(entries: Sequence[tuple[Entry, ...]], n_axes: int, italic: Sequence[bool] = ()) -> pd.Index:
    """The LaTeX labels of ``t.rows``/``t.cols`` as an index (a MultiIndex for several axes, so that the Styler
    groups repeated outer labels); in the rows flagged ``italic``, every label but the outermost (of several) is
    ``\\textit``."""
    labels = [tuple(rf"\textit{{{e.latex}}}" if italic and italic[i] and (k > 0 or n_axes == 1) else e.latex
                    for k, e in enumerate(tup)) for i, tup in enumerate(entries)]
    return pd.MultiIndex.from_tuples(labels) if n_axes > 1 else pd.Index([lab[0] for lab in labels])


def to_latex(t: Table, over: str, specs: Mapping[str, Any] | None = None) -> str:
    """A ``table`` environment: booktabs rules, row-axis labels in the first columns (their axis names
    in the last header row, from ``specs``), best cells bold."""
    ref = t.reference or [False] * len(t.rows)
    index, columns = _axis_index(t.rows, len(t.row_axes), ref), _axis_index(t.cols, len(t.col_axes))
    bold = pd.DataFrame([["textit: --rwrap;" if r else "textbf: --rwrap;" if b else "" for b in row]
                         for row, r in zip(t.best, ref, strict=True)], index=index, columns=columns)
    styler = pd.DataFrame(t.text_latex, index=index, columns=columns).style.apply(lambda _: bold, axis=None)
    n_cols = len(t.row_axes) + len(t.cols)
    tex = styler.to_latex(hrules=True, column_format="l" * len(t.row_axes) + "c" * len(t.cols),
                          caption=caption(t, over, latex=True), label=t.spec.get("label"), position="t",
                          position_float="centering", multirow_align="naive", multicol_align="c",
                          clines="skip-last;data" if len(t.row_axes) > 1 else None)
    tex = _reference_rules(_booktabs_rules(tex, n_cols), ref, len(t.row_axes), n_cols)
    if specs is not None:  # "Dataset & Method & Acc ..." like the paper, instead of empty corner cells
        tex = _name_row_axes(tex, [axis_name(specs, a) for a in t.row_axes])
    return tex


_CLINE = re.compile(r"\\cline\{(\d+)-(\d+)\}")


def _booktabs_rules(tex: str, n_cols: int) -> str:
    """The Styler's group ``\\cline``s as booktabs rules.

    Why after the Styler: ``clines=`` is the Styler's only way to mark where a group of rows ends, and it always
    writes ``\\cline{a-b}`` (the string is fixed in ``pandas.io.formats.style_render.StylerRenderer._translate_latex``);
    ``hrules`` and the ``toprule``/``midrule``/``bottomrule`` table styles only set the three rules around the
    header, with nothing per row, and a cell style cannot add a line after its row. ``\\cline`` ignores booktabs'
    spacing, so each line the Styler writes after a group's last row (only ``\\cline``s, one per ended level,
    outermost first) is rewritten:

    - before ``\\bottomrule``: dropped (the bottom rule closes the last group);
    - with a full-width ``\\cline{1-n_cols}`` (a new outermost label; the inner levels end with it):
      one ``\\midrule``;
    - else each ``\\cline{a-b}`` becomes ``\\cmidrule(l){a-b}`` (trimmed on the left so that an inner group's
      rule keeps off the outer labels).
    """
    lines = tex.split("\n")
    out = []
    for i, line in enumerate(lines):
        rules = [_CLINE.fullmatch(tok) for tok in line.split(" ")]
        if not line or not all(rules):
            out.append(line)
        elif i + 1 < len(lines) and lines[i + 1] == "\\bottomrule":
            continue
        elif any(m.groups() == ("1", str(n_cols)) for m in rules):
            out.append("\\midrule")
        else:
            out.append(" ".join(f"\\cmidrule(l){{{m[1]}-{m[2]}}}" for m in rules))
    return "\n".join(out)


def _is_rule(line: str) -> bool:
    return line.startswith(("\\midrule", "\\cmidrule", "\\toprule", "\\bottomrule"))


def _reference_rules(tex: str, reference: Sequence[bool], n_row_axes: int, n_cols: int) -> str:
    """A rule above each block of reference rows that the group rules do not already separate.

    Why after the Styler: its rules follow the index levels, and a reference block of a two-axis table (Table 2:
    dataset, method) changes no level but the last one, which ``clines="skip-last;..."`` never rules. The rule is
    ``\\cmidrule(l){2-n}`` below the block's outermost label (``\\midrule`` in a one-axis table), none where a rule
    line already ends the previous group (Table 5: the ``ref.`` middle label starts a group of its own).
    """
    if not any(reference):
        return tex
    head, sep, body = tex.partition("\n\\midrule\n")  # the first \midrule ends the header
    rule = "\\midrule" if n_row_axes == 1 else f"\\cmidrule(l){{2-{n_cols}}}"
    out: list[str] = []
    i = -1  # the body row of the line
    for line in body.split("\n"):
        if line.endswith(" \\\\") and i + 1 < len(reference):
            i += 1
            if reference[i] and i > 0 and not reference[i - 1] and out and not _is_rule(out[-1]):
                out.append(rule)
        out.append(line)
    return head + sep + "\n".join(out)


def _name_row_axes(tex: str, names: Sequence[str]) -> str:
    """The row-axis ``names`` in the first cells of the last header row (``Dataset & Method & Acc ...``).

    Why after the Styler: it writes index names (``index.names``, unless hidden) on a row of their own below the
    column headers (``StylerRenderer._translate_header``), and the corner cells of the column-header rows are fixed
    blanks except the last one, which holds the column level's name (``columns.names``); one row axis could be named
    that way, several cannot.
    """
    head, sep, body = tex.partition("\n\\midrule\n")  # the first \midrule ends the header
    lines = head.split("\n")
    cells = lines[-1].split(" & ")
    if any(c.strip() for c in cells[: len(names)]):
        raise ValueError(f"expected {len(names)} empty corner cells in the header row {lines[-1]!r}")
    lines[-1] = " & ".join([*names, *cells[len(names):]])
    return "\n".join(lines) + sep + body


# --- Markdown, CSV -----------------------------------------------------------------------------------------------


def _md_cell(text: str) -> str:
    """A Markdown table cell: ``|`` escaped so that it cannot split the cell."""
    return text.replace("|", "\\|")


def to_markdown(t: Table, specs: Mapping[str, Any], over: str) -> str:
    """A pipe table: row-axis columns (a repeated label left blank), then one column per column tuple."""
    head = [axis_name(specs, a) for a in t.row_axes] + [" ".join(e.md for e in c) for c in t.cols]
    lines = [f"**{t.spec.get('title', t.name)}.** {caption(t, over, latex=False)}", "",
             "| " + " | ".join(map(_md_cell, head)) + " |", "|" + "---|" * len(head)]
    prev: tuple[str, ...] = ()
    for i, r in enumerate(t.rows):
        labels = [e.md for e in r]
        shown = [lab if prev[: k + 1] != tuple(labels[: k + 1]) else "" for k, lab in enumerate(labels)]
        prev = tuple(labels)
        cells = [f"**{x}**" if b else x for x, b in zip(t.text_md[i], t.best[i], strict=True)]
        if t.reference and t.reference[i]:  # a reference row: italic, never bold
            shown = [f"*{x}*" if x else x for x in shown]
            cells = [f"*{x}*" for x in t.text_md[i]]
        lines.append("| " + " | ".join(map(_md_cell, shown + cells)) + " |")
    if t.flags:
        lines += ["", *(f"**Check:** {f}" + ("  " if k + 1 < len(t.flags) else "") for k, f in enumerate(t.flags))]
    return "\n".join(lines) + "\n"


def to_frame(t: Table, specs: Mapping[str, Any]) -> pd.DataFrame:
    """Tidy cells: one row per cell with its axis keys, selector, metric, mean, std, n, text, best."""
    recs = []
    for i, r in enumerate(t.rows):
        for j, c in enumerate(t.cols):
            st = t.cells[i][j]
            rec: dict[str, Any] = {"table": t.name}
            rec.update({axis_name(specs, a): e.md for a, e in zip(t.row_axes, r, strict=True)})
            rec.update({f"col_{a}": e.md for a, e in zip(t.col_axes, c, strict=True)})
            rec.update({k: t.select[i][j].get(k, "") for k in ("dataset", "method", "backbone", "ablation")})
            rec.update(metric=t.metric[i][j] or "", mean=None if st is None else st.mean,
                       std=None if st is None else st.std, n=0 if st is None else st.n, text=t.text_md[i][j],
                       best=t.best[i][j], reference=bool(t.reference and t.reference[i]))
            recs.append(rec)
    return pd.DataFrame(recs)
