"""reports.render on small hand-built tables: the structure of the LaTeX tabular and of the Markdown pipe table."""

from __future__ import annotations

import itertools
import math
import re
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import pytest

from reports.aggregate import Stat
from reports.render import _plain, caption, to_latex, to_markdown
from reports.tables import Entry, SpecError, Table, with_references
from wat.metrics.stats import format_mean_std

SPECS = {"axis_names": {"dataset": "Dataset", "methods": "Method", "backbones": "Backbone"}}
LABELS = {  # axis -> (key, LaTeX label, Markdown label)
    "dataset": [("a", "Set-A", "Set-A"), ("b", "Set-B", "Set-B")],
    "methods": [("m1", "M$_{1}$ [3]", "M1 [3]"), ("m2", "M$_{2}$", "M2"), ("m3", r"M\_3", "M_3")],
    "backbones": [("rnn", "RNN", "RNN"), ("tr", "Tran.", "Tran.")],
    "metrics": [("acc", r"Acc $\uparrow$", "Acc ↑"), ("fid", r"$FID_{tr}\downarrow$", "FID_tr ↓")],
    "split": [("tr", "Train", "Train"), ("te", "Test", "Test")],
}


REFERENCES = [Entry(key="o", latex="Oracle", md="Oracle"), Entry(key="n", latex="NN", md="NN")]


def make_table(row_axes: Sequence[str], col_axes: Sequence[str] = ("metrics",), empty: Sequence[int] = (),
               labels: dict | None = None, references: Sequence[Entry] = ()) -> Table:
    """A table with every product of the axes' entries (and ``references`` after each outermost block); the rows
    in ``empty`` have no run; the best cells follow a fixed pattern (never an empty one; reference rows included,
    so that the renderer is seen not to bold them)."""
    labels = {**LABELS, **(labels or {})}

    def entries(axis: str) -> list[Entry]:
        return [Entry(key=k, latex=lx, md=md) for k, lx, md in labels[axis]]

    rows, is_ref = with_references(list(itertools.product(*map(entries, row_axes))), references)
    cols = list(itertools.product(*map(entries, col_axes)))
    cells = [[None if i in empty else Stat(10.0 + i + 0.5 * j, 0.1 * (j + 1), 2) for j in range(len(cols))]
             for i in range(len(rows))]
    text_latex = [["---" if c is None else format_mean_std(c.mean, c.std, 2) for c in row] for row in cells]
    text_md = [["—" if c is None else x.replace(r" $\pm$ ", " ± ") for c, x in zip(row, xs, strict=True)]
               for row, xs in zip(cells, text_latex, strict=True)]
    best = [[c is not None and (i + 2 * j) % 3 == 0 for j, c in enumerate(row)] for i, row in enumerate(cells)]
    spec = {"title": "Toy results", "caption": r"\textbf{Toy results} on $FID_{tr}$ and \textbf{$Div_{w}$} (5\%).",
            "label": "tab:toy"}
    missing = [{"dataset": "a"}] if empty else []
    return Table("toy", spec, list(row_axes), list(col_axes), rows, cols, cells, text_md, text_latex, best, missing,
                 n_train=(2, 2), n_eval=(3, 3), reference=is_ref, note="Italic rows: references." * bool(references),
                 flags=["Set-A: a flag."] * bool(references))


# --- parsing ---------------------------------------------------------------------------------------------------

RULES = (r"\toprule", r"\midrule", r"\bottomrule")


def split_cells(row: str, sep: str) -> list[str]:
    """Cells of one table row, split on ``sep`` where it is not escaped."""
    return [c.strip() for c in re.split(rf"(?<!\\){re.escape(sep)}", row)]


def span(cell: str) -> int:
    """Columns a LaTeX cell occupies (``\\multicolumn{n}``)."""
    m = re.match(r"\\multicolumn\{(\d+)\}", cell)
    return int(m[1]) if m else 1


def tabular(tex: str) -> tuple[str, list[str]]:
    """The column format and the lines of the (only) tabular."""
    m = re.search(r"\\begin\{tabular\}\{([^}]*)\}\n(.*?)\n\\end\{tabular\}", tex, re.DOTALL)
    assert m is not None and tex.count(r"\begin{tabular}") == 1, tex
    return m[1], m[2].split("\n")


def parse(tex: str) -> dict:
    """The tabular as ``format``, ``n_cols``, ``lines`` (``("rule", text)`` or ``("row", cells)``), ``header`` and
    ``body`` rows (cells), and ``after[i]``: the rule line after body row ``i`` (None if none)."""
    fmt, raw = tabular(tex)
    lines: list[tuple[str, object]] = []
    for line in raw:
        if line.endswith(r" \\"):
            lines.append(("row", split_cells(line[: -len(r" \\")], "&")))
        else:
            assert line in RULES or re.fullmatch(r"\\cmidrule\(l\)\{\d+-\d+\}( \\cmidrule\(l\)\{\d+-\d+\})*", line), \
                f"neither a row nor a rule: {line!r}"
            lines.append(("rule", line))
    first_mid = next(k for k, (kind, x) in enumerate(lines) if x == r"\midrule")
    header = [x for kind, x in lines[:first_mid] if kind == "row"]
    body, after = [], []
    for kind, x in lines[first_mid + 1:]:
        if kind == "row":
            body.append(x)
            after.append(None)
        else:
            assert body and after[-1] is None, f"two rule lines in a row or a rule first: {x}"
            after[-1] = x
    return {"format": fmt, "n_cols": len(re.findall(r"[lcrS]", fmt)), "lines": lines, "header": header,
            "body": body, "after": after}


def expected_rule(t: Table, i: int) -> str | None:
    """The rule that must follow body row ``i`` (not the last): none inside an innermost group;
    ``\\midrule`` where the outermost label changes; else a ``\\cmidrule(l){level-n}`` per ended level."""
    n = len(t.row_axes) + len(t.cols)
    ended = [k for k in range(len(t.row_axes) - 1) if t.rows[i][: k + 1] != t.rows[i + 1][: k + 1]]
    if not ended:
        return None
    if 0 in ended:
        return r"\midrule"
    return " ".join(rf"\cmidrule(l){{{k + 1}-{n}}}" for k in ended)


CASES = {
    "one row axis": dict(row_axes=["methods"]),
    "one row axis, missing": dict(row_axes=["methods"], empty=[1]),
    "two row axes": dict(row_axes=["dataset", "methods"]),
    "two row axes, missing": dict(row_axes=["dataset", "methods"], empty=[0, 4]),
    "two column axes": dict(row_axes=["methods"], col_axes=["dataset", "metrics"], empty=[2]),
    "three row axes": dict(row_axes=["dataset", "backbones", "methods"], empty=[7]),
}


@pytest.fixture(params=list(CASES), ids=list(CASES))
def table(request: pytest.FixtureRequest) -> Table:
    return make_table(**CASES[request.param])


# --- LaTeX -----------------------------------------------------------------------------------------------------


def test_every_row_has_as_many_columns_as_the_column_format(table: Table) -> None:
    p = parse(to_latex(table, "eval", SPECS))
    assert p["format"] == "l" * len(table.row_axes) + "c" * len(table.cols)
    assert p["n_cols"] == len(table.row_axes) + len(table.cols)
    assert len(p["header"]) == len(table.col_axes) and len(p["body"]) == len(table.rows)
    for cells in p["header"] + p["body"]:
        assert sum(map(span, cells)) == p["n_cols"], cells


def test_booktabs_rules_frame_the_table_and_separate_the_groups(table: Table) -> None:
    tex = to_latex(table, "eval", SPECS)
    p = parse(tex)
    rules = [x for kind, x in p["lines"] if kind == "rule"]
    assert r"\cline" not in tex and r"\hline" not in tex
    assert p["lines"][0] == ("rule", r"\toprule") and p["lines"][-1] == ("rule", r"\bottomrule")
    assert rules.count(r"\toprule") == 1 and rules.count(r"\bottomrule") == 1
    assert p["lines"][len(p["header"]) + 1] == ("rule", r"\midrule")  # right after the header rows
    for i in range(len(table.rows) - 1):
        assert p["after"][i] == expected_rule(table, i), i
    assert p["after"][-1] == r"\bottomrule"  # it closes the last group: no group rule before it
    n_mid = 1 + sum(expected_rule(table, i) == r"\midrule" for i in range(len(table.rows) - 1))
    assert rules.count(r"\midrule") == n_mid
    if len(table.row_axes) == 1:
        assert rules == list(RULES)


def test_cmidrules_span_valid_columns(table: Table) -> None:
    p = parse(to_latex(table, "eval", SPECS))
    spans = [tuple(map(int, m)) for _, x in p["lines"] for m in re.findall(r"\\cmidrule\(l\)\{(\d+)-(\d+)\}", str(x))]
    assert bool(spans) == (len(table.row_axes) > 2)
    for a, b in spans:
        assert 1 <= a < len(table.row_axes) and b == p["n_cols"], (a, b)  # from an ended level to the last column


def test_exactly_the_best_cells_are_bold(table: Table) -> None:
    tex = to_latex(table, "eval", SPECS)
    p = parse(tex)
    k = len(table.row_axes)
    assert any(map(any, table.best))
    for i, cells in enumerate(p["body"]):
        for j, cell in enumerate(cells[k:]):
            bold = re.fullmatch(r"\\textbf\{(.*)\}", cell)
            assert bool(bold) == table.best[i][j], (i, j, cell)
            assert (bold[1] if bold else cell) == table.text_latex[i][j]
        assert not any(r"\textbf" in c for c in cells[:k])
    body = tex[tex.index(r"\begin{tabular}"):]
    assert body.count(r"\textbf{") == sum(map(sum, table.best))


def test_missing_cells_are_dashes_and_the_caption_says_so(table: Table) -> None:
    tex = to_latex(table, "eval", SPECS)
    p = parse(tex)
    k = len(table.row_axes)
    for i, row in enumerate(table.cells):
        assert [c == "---" for c in p["body"][i][k:]] == [c is None for c in row]
    assert ("--- marks a missing run." in tex) == bool(table.missing)
    assert tex.count(r"\caption{") == 1 and r"\label{tab:toy}" in tex and tex.startswith("\\begin{table}[t]\n")


def test_header_names_the_row_axes_and_the_columns(table: Table) -> None:
    k = len(table.row_axes)
    names = [SPECS["axis_names"][a] for a in table.row_axes]
    head = parse(to_latex(table, "eval", SPECS))["header"]
    assert head[-1][:k] == names
    assert head[-1][k:] == [c[-1].latex for c in table.cols]
    for level, cells in enumerate(head[:-1]):  # outer column levels: one \multicolumn per group, blank corner
        assert cells[:k] == [""] * k
        groups = [lab for lab, _ in itertools.groupby(c[level].latex for c in table.cols)]
        n = len(table.cols) // len(groups)
        assert cells[k:] == [rf"\multicolumn{{{n}}}{{c}}{{{g}}}" for g in groups]
    assert parse(to_latex(table, "eval"))["header"][-1][:k] == [""] * k  # no specs: no names


def test_row_labels_span_their_groups(table: Table) -> None:
    body = parse(to_latex(table, "eval", SPECS))["body"]
    sizes = [len(LABELS[a]) for a in table.row_axes]
    for level in range(len(table.row_axes)):
        shown = [cells[level] for cells in body]
        group = math.prod(sizes[level + 1:])  # rows under one label of this level
        for start in range(0, len(body), group):  # the label once, then blanks for the rest of its group
            assert shown[start] == table.rows[start][level].latex, (level, shown)
            assert shown[start + 1: start + group] == [""] * (group - 1), (level, shown)


def test_no_group_end_stacks_two_rules() -> None:
    """The end of an outer group of three row axes is one ``\\midrule``, not two stacked ``\\cmidrule``s."""
    p = parse(to_latex(make_table(["dataset", "backbones", "methods"]), "eval", SPECS))
    assert all(x is None or " " not in x for x in p["after"])


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_a_table_compiles(tmp_path: Path) -> None:
    tex = to_latex(make_table(["dataset", "backbones", "methods"], empty=[1]), "eval", SPECS)
    doc = "\\documentclass{article}\n\\usepackage{booktabs}\n\\begin{document}\n" + tex + "\\end{document}\n"
    (tmp_path / "t.tex").write_text(doc)
    res = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "t.tex"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout[-3000:]


# --- Markdown and captions -------------------------------------------------------------------------------------


def test_markdown_rows_have_the_header_cells(table: Table) -> None:
    md = to_markdown(table, SPECS, "eval")
    title, blank, head, sep, *rows = md.rstrip("\n").split("\n")
    assert title.startswith("**Toy results.** on FID_tr") and blank == ""
    n = len(table.row_axes) + len(table.cols)

    def cells(line: str) -> list[str]:
        assert line.startswith("| ") and line.endswith(" |"), line
        return split_cells(line[2:-2], "|")

    assert cells(head)[: len(table.row_axes)] == [SPECS["axis_names"][a] for a in table.row_axes]
    assert len(cells(head)) == n and sep == "|" + "---|" * n and len(rows) == len(table.rows)
    prev: tuple = ()
    for i, line in enumerate(rows):
        row = cells(line)
        assert len(row) == n, line
        k = len(table.row_axes)
        for j, cell in enumerate(row[k:]):
            assert (cell == f"**{table.text_md[i][j]}**") == table.best[i][j] and cell.strip("*") == table.text_md[i][j]
        labels = tuple(e.md for e in table.rows[i])
        assert row[:k] == [lab if prev[: m + 1] != labels[: m + 1] else "" for m, lab in enumerate(labels)]
        prev = labels


@pytest.mark.parametrize("row_axes", [["methods"], ["dataset", "methods"], ["dataset", "backbones", "methods"]])
def test_reference_rows_are_italic_set_apart_and_never_bold(row_axes: list[str]) -> None:
    """After each outermost block (the whole table for one axis): the references, italic, never bold, below a rule
    (``\\midrule`` for one axis, else ``\\cmidrule(l){2-n}``, a single one); the caption's note; the flags under
    the Markdown table."""
    t = make_table(row_axes, references=REFERENCES)
    n_blocks = 1 if len(row_axes) == 1 else 2
    assert sum(t.reference) == 2 * n_blocks and len(t.rows) == len(t.reference)
    p = parse(to_latex(t, "eval", SPECS))
    assert len(p["body"]) == len(t.rows)
    n = len(row_axes) + len(t.cols)
    for i, (cells, ref) in enumerate(zip(p["body"], t.reference, strict=True)):
        values = cells[len(row_axes):]
        assert all(c.startswith(r"\textit{") for c in values) == ref
        assert not (ref and any("textbf" in c for c in values))
        if ref:
            assert cells[len(row_axes) - 1] == rf"\textit{{{t.rows[i][-1].latex}}}"
        if ref and not t.reference[i - 1]:  # the first reference row of a block: a rule above it
            assert p["after"][i - 1] == (r"\midrule" if len(row_axes) == 1 else rf"\cmidrule(l){{2-{n}}}")
    assert "Italic rows: references." in caption(t, "eval", latex=True)
    md = to_markdown(t, SPECS, "eval").split("\n")
    rows = [line for line in md if line.startswith("| ")][1:]
    for line, ref in zip(rows, t.reference, strict=True):
        cells = split_cells(line[1:-1], "|")[len(row_axes):]
        assert all(c.startswith("*") and not c.startswith("**") for c in cells) == ref
    assert md[-2] == "**Check:** Set-A: a flag."


def test_markdown_escapes_pipes_in_labels() -> None:
    t = make_table(["methods"], labels={"methods": [("x", "A$|$B", "A|B"), ("y", "C", "C")]})
    line = to_markdown(t, SPECS, "eval").split("\n")[4]
    assert line.startswith(r"| A\|B | ") and len(split_cells(line[2:-2], "|")) == 1 + len(t.cols)


def test_captions_as_plain_text() -> None:
    t = make_table(["methods"], empty=[0])
    md = caption(t, "eval", latex=False)
    assert md == ("on FID_tr and Div_w (5%). Mean ± std over 3 evaluation seeds (averaged over 2 training seeds). "
                  "— marks a missing run.")
    assert caption(t, "eval", latex=True).startswith(r"\textbf{Toy results} on $FID_{tr}$")
    assert _plain(r"\textbf{$FID_{tr}$ of \emph{all}} runs, 1--2 seeds, a\_b, \$5, $x^{2}$~$\times$ 3") == \
        "FID_tr of all runs, 1–2 seeds, a_b, $5, x^2 × 3"
    with pytest.raises(SpecError, match="unbalanced"):
        _plain(r"\textbf{open")
