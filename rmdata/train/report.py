"""``rmdata eval report RUN [RUN ...]``: eval runs in the layout of the paper's tables, as text, Markdown, CSV and a
bar chart.

Tables, each printed when the runs cover at least one of its cells (a missing cell reads "–"):
- Table 1: the seven SIMPLER-style tasks as columns, their average last (over the tasks the row covers, marked
  when it is not all seven);
- Table 2: the four MetaWorld tasks, one column per task and camera view;
- Table 4: axis against Euler representation on lift can, move near and close drawer (runs with Euler only).
One row per run (its folder name and policy). ``paper=True`` adds the paper's own rows, labelled as quoted: its
numbers, not ours. Cells are success percentages, with the Wilson 95 % interval in the Markdown and CSV.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rmdata.format.durable import write_text_atomic
from rmdata.train.eval import CellResult, EvalResults, load_results

SIMPLER_COLUMNS = (("lift_can", "Lift coke can"), ("move_near", "Move near"), ("stack_cube", "Stack cube"),
                   ("put_carrot_on_plate", "Put carrot on plate"), ("put_spoon_on_towel", "Put spoon on towel"),
                   ("open_drawer", "Drawer open"), ("close_drawer", "Drawer close"))
METAWORLD_COLUMNS = (("mw_grasp_basketball", "Grasp"), ("mw_soccer", "Move"), ("mw_stack", "Stack"),
                     ("mw_close_drawer", "Close"))
EULER_COLUMNS = (("lift_can", "Lift coke can"), ("move_near", "Move near"), ("close_drawer", "Drawer"))
QUOTED = "(paper, quoted)"
# The paper's rows, in %: Table 1 (SIMPLER), its MetaWorld camera-view table (Table 2 here: view 1 / view 2 of
# SFT+GRPO), and Table 4 (axis vs Euler). Quoted for reference only.
PAPER_ROWS: dict[str, dict[str, list[float | None]]] = {
    "table1": {f"ReasonManip SFT {QUOTED}": [77.0, 30.0, 55.0, 34.0, 32.0, 10.0, 42.0],
               f"ReasonManip SFT+GRPO {QUOTED}": [72.0, 67.0, 57.0, 30.0, 40.0, 10.0, 42.0]},
    "table2": {f"ReasonManip SFT+GRPO {QUOTED}": [96.7, 100.0, 30.0, 26.7, 20.0, 20.0, 40.0, 50.0]},
    "table4": {f"ReasonManip Euler {QUOTED}": [42.0, 28.0, 40.0],
               f"ReasonManip axis {QUOTED}": [96.7, 55.0, 42.0]},
}


@dataclass(frozen=True)
class Table:
    """One paper-shaped table: column titles, and rows of cells (None where the run has no such cell)."""

    key: str
    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, tuple[CellResult | float | None, ...]], ...]  # (label, cells); floats are quoted %
    average: bool  # the last column is the average of the others


def _label(run: Path, r: EvalResults) -> str:
    model = r.policy.get("model")
    return f"{run.name} ({r.policy['name']}{': ' + Path(model).name if model else ''})"


def _simpler(runs: Sequence[tuple[Path, EvalResults]], paper: bool) -> Table | None:
    rows = [(_label(p, r), tuple(r.cell(t) for t, _ in SIMPLER_COLUMNS)) for p, r in runs]
    rows = [(lab, cells) for lab, cells in rows if any(cells)]
    if not rows:
        return None
    if paper:
        rows += [(lab, tuple(v)) for lab, v in PAPER_ROWS["table1"].items()]
    return Table("table1", "Table 1 layout: SIMPLER-style tasks (success %)",
                 tuple(t for _, t in SIMPLER_COLUMNS) + ("Average",), tuple(rows), average=True)


def _metaworld(runs: Sequence[tuple[Path, EvalResults]], paper: bool) -> Table | None:
    keys = [(task, view) for task, _ in METAWORLD_COLUMNS for view in ("1", "2")]
    rows = [(_label(p, r), tuple(r.cell(t, v) for t, v in keys)) for p, r in runs]
    rows = [(lab, cells) for lab, cells in rows if any(cells)]
    if not rows:
        return None
    if paper:
        rows += [(lab, tuple(v)) for lab, v in PAPER_ROWS["table2"].items()]
    titles = {t: name for t, name in METAWORLD_COLUMNS}
    return Table("table2", "Table 2 layout: MetaWorld tasks by camera view (success %)",
                 tuple(f"{titles[t]} v{v}" for t, v in keys), tuple(rows), average=False)


def _euler(runs: Sequence[tuple[Path, EvalResults]], paper: bool) -> Table | None:
    if not any(r.representation == "euler" for _, r in runs):
        return None
    rows = [(f"{_label(p, r)} [{r.representation}]", tuple(r.cell(t) for t, _ in EULER_COLUMNS)) for p, r in runs]
    rows = [(lab, cells) for lab, cells in rows if any(cells)]
    if paper:
        rows += [(lab, tuple(v)) for lab, v in PAPER_ROWS["table4"].items()]
    return Table("table4", "Table 4 layout: Euler vs axis representation (success %)",
                 tuple(t for _, t in EULER_COLUMNS), tuple(rows), average=False)


def build_tables(runs: Sequence[tuple[Path, EvalResults]], paper: bool = False) -> list[Table]:
    return [t for t in (_simpler(runs, paper), _metaworld(runs, paper), _euler(runs, paper)) if t is not None]


def _pct(cell: CellResult | float | None) -> float | None:
    if cell is None:
        return None
    return 100.0 * cell.success_rate if isinstance(cell, CellResult) else float(cell)


def _row_values(table: Table, cells: tuple) -> list[float | None]:
    values = [_pct(c) for c in cells]
    if table.average:
        have = [v for v in values if v is not None]
        values.append(sum(have) / len(have) if have else None)
    return values


def _average_note(table: Table, cells: tuple) -> str:
    n = sum(c is not None for c in cells)
    return "" if not table.average or n == len(cells) else f"*{n}"  # an average over fewer tasks


def render_text(tables: Sequence[Table]) -> str:
    """Fixed-width text, as printed: percentages only."""
    out = []
    for t in tables:
        label_w = max(len(lab) for lab, _ in t.rows)
        col_w = [max(7, len(c)) for c in t.columns]
        out.append(t.title)
        out.append(" " * label_w + "  " + "  ".join(f"{c:>{w}}" for c, w in zip(t.columns, col_w, strict=True)))
        for lab, cells in t.rows:
            values = _row_values(t, cells)
            text = ["–" if v is None else f"{v:.1f}" for v in values]
            if t.average:
                text[-1] += _average_note(t, cells)
            out.append(f"{lab:<{label_w}}  " + "  ".join(f"{x:>{w}}" for x, w in zip(text, col_w, strict=True)))
        out.append("")
    if any(_average_note(t, cells) for t in tables for _, cells in t.rows):
        out.append("*n: the average of the n tasks the row covers")
    return "\n".join(out).rstrip() + "\n"


def _md_cell(cell: CellResult | float | None) -> str:
    if cell is None:
        return "–"
    if isinstance(cell, CellResult):
        lo, hi = cell.ci95
        return f"{100 * cell.success_rate:.1f} ({100 * lo:.0f}–{100 * hi:.0f}, n={cell.episodes})"
    return f"{cell:.1f}"


def render_markdown(tables: Sequence[Table]) -> str:
    out = []
    for t in tables:
        out += [f"### {t.title}", "", "| run | " + " | ".join(t.columns) + " |",
                "|---|" + "---|" * len(t.columns)]
        for lab, cells in t.rows:
            texts = [_md_cell(c) for c in cells]
            if t.average:
                avg = _row_values(t, cells)[-1]
                texts.append("–" if avg is None else f"{avg:.1f}{_average_note(t, cells)}")
            out.append(f"| {lab} | " + " | ".join(texts) + " |")
        out.append("")
    out.append("Cells: success % (Wilson 95 % interval, episodes). Rows marked \"(paper, quoted)\" are the paper's "
               "numbers, not measured here.")
    return "\n".join(out) + "\n"


def render_csv(tables: Sequence[Table]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "row", "column", "success_pct", "ci95_low_pct", "ci95_high_pct", "episodes", "quoted"])
    for t in tables:
        for lab, cells in t.rows:
            for col, cell in zip(t.columns, cells, strict=False):
                if isinstance(cell, CellResult):
                    w.writerow([t.key, lab, col, f"{100 * cell.success_rate:.2f}", f"{100 * cell.ci95[0]:.2f}",
                                f"{100 * cell.ci95[1]:.2f}", cell.episodes, "no"])
                elif cell is not None:
                    w.writerow([t.key, lab, col, f"{cell:.2f}", "", "", "", "yes"])
    return buf.getvalue()


def bar_chart(tables: Sequence[Table], path: Path) -> None:
    """A grouped bar chart per table (tasks along x, one bar per row), the intervals as error bars; PNG."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display, on any machine
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(len(tables), 1, figsize=(max(8.0, 1.3 * max(len(t.columns) for t in tables)),
                                                      3.6 * len(tables)), squeeze=False)
    for ax, t in zip(axes[:, 0], tables, strict=True):
        n_cols = len(t.columns) - int(t.average)
        x = np.arange(n_cols)
        width = 0.8 / max(1, len(t.rows))
        for k, (lab, cells) in enumerate(t.rows):
            vals = [_pct(c) for c in cells[:n_cols]]
            heights = [0.0 if v is None else v for v in vals]
            lo = [100 * (c.success_rate - c.ci95[0]) if isinstance(c, CellResult) else 0.0 for c in cells[:n_cols]]
            hi = [100 * (c.ci95[1] - c.success_rate) if isinstance(c, CellResult) else 0.0 for c in cells[:n_cols]]
            quoted = QUOTED in lab
            ax.bar(x + (k - (len(t.rows) - 1) / 2) * width, heights, width, yerr=None if quoted else [lo, hi],
                   capsize=2, label=lab,
                   hatch="//" if quoted else None, alpha=0.6 if quoted else 1.0)
        ax.set_xticks(x, t.columns[:n_cols], rotation=20, ha="right", fontsize=8)
        ax.set_ylim(0, 100 + 12 * ((len(t.rows) + 2) // 3))  # headroom above 100 % for the legend's rows
        ax.set_ylabel("success %")
        ax.set_title(t.title, fontsize=10)
        ax.legend(fontsize=7, loc="upper center", ncol=min(3, len(t.rows)), frameon=False)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.partial.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


@dataclass(frozen=True)
class ReportFiles:
    text: str
    markdown: Path
    csv: Path
    png: Path | None


def write_report(runs: Sequence[Path | str], out: Path | str | None = None, *, paper: bool = False,
                 stem: str = "report") -> ReportFiles:
    """The tables of ``runs`` (run folders) written into ``out`` (default: the first run) as ``report.md``,
    ``report.csv`` and ``report.png``; returns them and the printed text."""
    loaded = [(Path(r), load_results(r)) for r in runs]
    tables = build_tables(loaded, paper)
    if not tables:
        covered = sorted({c.task for _, r in loaded for c in r.cells})
        text = ("no paper table covers these runs' tasks (" + ", ".join(covered) + ")\n") if covered else \
            "the runs hold no results\n"
    else:
        text = render_text(tables)
    folder = Path(out) if out is not None else Path(runs[0])
    folder.mkdir(parents=True, exist_ok=True)
    md, cs = folder / f"{stem}.md", folder / f"{stem}.csv"
    write_text_atomic(md, render_markdown(tables) if tables else text)
    write_text_atomic(cs, render_csv(tables))
    png = None
    if tables:
        png = folder / f"{stem}.png"
        bar_chart(tables, png)
    return ReportFiles(text, md, cs, png)


__all__ = ["PAPER_ROWS", "ReportFiles", "Table", "bar_chart", "build_tables", "render_csv", "render_markdown",
           "render_text", "write_report"]
