"""reports/index.html, the landing page of a run: what ran, the results tables, the figures, the notebooks.

Written by the report stage from saved results only (the tables' CSV/Markdown files, the figures, the training
summaries and the stages' provenance files). Every link is relative, so the page works opened from a clone,
from a copy of `reports/`, or served; figures are linked, not embedded, so the page adds no image bytes.
"""
from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path

import pandas as pd

from ..run import machine
from ..run.atomic import atomic_write
from ..run.provenance import commit
from .output import figure_title

def train_summaries(methods, metrics_dir: str | Path = "reports/metrics") -> dict[str, dict]:
    """CAE configuration -> its train stage's summary (`<metrics_dir>/train_<config>.json`), for every CAE of `methods`."""
    return {m.config: json.loads((Path(metrics_dir) / f"train_{m.config}.json").read_text())
            for m in methods if m.kind == "cae"}


STYLE = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:13px;margin:.5em 0 1.5em}th,td{border:1px solid #ccc;padding:3px 7px}
th{background:#f0f0f0}td.num{text-align:right;font-variant-numeric:tabular-nums}caption{text-align:left;padding:4px 0;color:#444}
dl{display:grid;grid-template-columns:max-content auto;gap:3px 14px}dt{font-weight:600}dd{margin:0}
.note{background:#fff6d6;border-left:4px solid #e0b000;padding:.5em 1em}
.figs{display:flex;flex-wrap:wrap;gap:12px}.figs figure{margin:0;width:360px}.figs img{width:360px;border:1px solid #ddd}
figcaption{font-size:12px;color:#444}pre.summary{background:#f6f8fa;padding:.7em 1em;font-size:13px;overflow-x:auto}"""


@dataclass(frozen=True)
class RunInfo:
    """What a run was: its data, backbones and their weights, input, training length, code and machine."""

    dataset: str
    backbones: dict[str, str]  # name -> weights (as given, and their identity where the evaluation recorded it)
    input_size: str  # HxW
    epochs: list[int]
    train_maps: list[int]
    commit: str
    machines: list[str]
    made: str  # the date the report was made
    note: str = ""  # e.g. that the dataset is the synthetic smoke test
    precision: list[str] = field(default_factory=list)  # the CAEs' training precision (fp32, bf16-autocast)

    def rows(self) -> dict[str, str]:
        return {
            "dataset": self.dataset,
            "backbones (weights)": ", ".join(f"{b} ({w})" for b, w in self.backbones.items()),
            "input": self.input_size,
            "CAE training": (", ".join(f"{e} epochs" for e in self.epochs) + " on "
                             + ", ".join(f"{n} training maps" for n in self.train_maps)
                             + (f" ({', '.join(self.precision)})" if self.precision else "")) if self.epochs else "no CAE trained",
            "code": self.commit,
            "machine": "; ".join(self.machines) or "unknown",
            "report made": self.made,
        }


def machines(provenance_dir: str | Path) -> list[str]:
    """The distinct machines (CPU, threads, GPU) named by the stages' provenance files."""
    seen = []
    for f in sorted(Path(provenance_dir).glob("*.json")):
        p = json.loads(f.read_text())
        m = machine.label(p)
        if m not in seen:
            seen.append(m)
    return seen


DEMO_NOTE = ("No pair of this run is one of the paper's datasets (report.paper_datasets is empty): the default dataset is a "
             "synthetic smoke-test town, and its numbers test the code, not the paper's claims.")


def run_info(P, train_summaries: dict[str, dict], provenance_dir: str | Path = "reports/provenance",
             identities: dict[str, str] | None = None) -> RunInfo:
    """`identities`: backbone -> what its weights were (`pair_results.weights_identities`), shown beside the params' value;
    a run none of whose pairs is one of the paper's datasets says so (DEMO_NOTE)."""
    identities = identities or {}
    note = "" if P.report.paper_datasets else DEMO_NOTE
    return RunInfo(
        dataset=P.data.describe(),
        backbones={b.name: str(b.weights) + (f"; {identities[b.name]}" if identities.get(b.name, b.weights) != b.weights else "")
                   for b in P.features.backbones},
        input_size=f"{P.features.height}x{P.features.width}",
        epochs=sorted({int(t["epochs"]) for t in train_summaries.values()}),
        train_maps=sorted({int(t["train_images"]) for t in train_summaries.values()}),
        commit=commit(), machines=machines(provenance_dir), made=date.today().isoformat(), note=note,
        precision=sorted({str(t.get("precision", "?")) for t in train_summaries.values()}))


def _cell(v) -> str:
    if isinstance(v, float):
        return "–" if pd.isna(v) else f"{v:.3f}"
    text = html.escape("" if v is None or (isinstance(v, float) and pd.isna(v)) else str(v))
    return re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", text)  # the Markdown tables' bold best values


def table_html(df: pd.DataFrame, caption: str = "") -> str:
    """A results table as HTML (numbers right-aligned to 3 decimals, Markdown bold kept as bold)."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = []
    for _, row in df.iterrows():
        cells = []
        for v in row:
            num = isinstance(v, (int, float)) or bool(re.fullmatch(r"\**[-0-9.]+\**", str(v)))
            cells.append(f"<td class='num'>{_cell(v)}</td>" if num else f"<td>{_cell(v)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def paper_vs_run_wide(vs: pd.DataFrame) -> pd.DataFrame:
    """tables.paper_vs_run's long table (one row per cell and metric) as one row per dataset and method,
    the paper's value and this run's side by side for each metric, and the note."""
    rows = []
    for (dataset, method), g in vs.groupby(["dataset", "method"], sort=False):
        row = {"dataset": dataset, "method": method}
        for _, r in g.iterrows():
            row[f"{r['metric']} paper"] = r["paper"]
            row[f"{r['metric']} run"] = r["this run"]
        row["note"] = g["note"].iloc[0]
        rows.append(row)
    return pd.DataFrame(rows)


def _caption(md: Path) -> str:
    """The caption line that output.save_table writes above a Markdown table."""
    first = md.read_text().split("\n\n", 1)[0] if md.exists() else ""
    return "" if first.startswith("|") else first


def _table_section(root: Path, title: str, stem: str, df: pd.DataFrame) -> str:
    links = f" (<a href='tables/{stem}.csv'>csv</a>, <a href='tables/{stem}.md'>Markdown</a>)"
    return f"<h2>{html.escape(title)}{links}</h2>" + table_html(df, _caption(root / "tables" / f"{stem}.md"))


def write(path: str | Path, info: RunInfo, tables: dict[str, tuple[str, pd.DataFrame]],
          reports_dir: str | Path = "reports", after_figures: dict[str, tuple[str, pd.DataFrame]] | None = None,
          summary: list[str] | None = None) -> None:
    """Write the landing page: the run's `summary` lines (report.summary, as the report stage printed them), what
    ran, `tables` (title -> (file stem under reports/tables, table), e.g.
    Table 3 and paper-vs-run; captions are read from the stem's .md), figure thumbnails linking to the full
    figures, `after_figures` tables, then links to every stage notebook, table file and metrics file."""
    root = Path(reports_dir)
    out = [f"<!doctype html><html lang='en'><meta charset='utf-8'><title>caevpr: {html.escape(info.dataset)}</title>",
           f"<style>{STYLE}</style>",
           "<h1>caevpr report</h1>",
           "<p>A replication of <i>Condition-Invariant and Compact Visual Place Description by Convolutional "
           "Autoencoder</i> (CAE-VPR). Everything on this page was made by <code>dvc repro</code> from saved "
           "results; nothing is typed in.</p>"]
    if info.note:
        out.append(f"<p class='note'>{html.escape(info.note)}</p>")
    if summary:
        out.append("<h2>Summary</h2><pre class='summary'>" + html.escape("\n".join(summary)) + "</pre>")
    out.append("<h2>What ran</h2><dl>" + "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>"
                                                 for k, v in info.rows().items()) + "</dl>")
    out += [_table_section(root, title, stem, df) for title, (stem, df) in tables.items()]
    figures = sorted(f for f in (root / "figures").iterdir() if f.suffix in (".png", ".jpg")) if (root / "figures").is_dir() else []
    out.append("<h2>Figures</h2><div class='figs'>")
    for f in figures:
        rel = f.relative_to(root).as_posix()
        pdf = f.with_suffix(".pdf")
        extra = f" (<a href='{pdf.relative_to(root).as_posix()}'>pdf</a>)" if pdf.exists() else ""
        out.append(f"<figure><a href='{rel}'><img src='{rel}' alt='{html.escape(f.stem)}' loading='lazy'></a>"
                   f"<figcaption>{html.escape(figure_title(f) or f.stem)}{extra}</figcaption></figure>")
    out.append("</div>")
    out += [_table_section(root, title, stem, df) for title, (stem, df) in (after_figures or {}).items()]
    # the report's own notebook is rendered after this page is written: listed by name
    notebooks = sorted(set(root.glob("[0-9][0-9]_*.html")) | {root / "06_report.html"})
    out.append("<h2>Stage notebooks (rendered)</h2><ul>" + "".join(
        f"<li><a href='{n.name}'>{n.stem}</a> (<a href='{n.stem}.ipynb'>ipynb</a>)</li>" for n in notebooks) + "</ul>")
    files = sorted((root / "tables").glob("*.csv")) + sorted((root / "metrics").glob("*.json"))
    out.append("<h2>Data files</h2><ul>" + "".join(
        f"<li><a href='{f.relative_to(root).as_posix()}'>{f.relative_to(root).as_posix()}</a></li>" for f in files) + "</ul>")
    with atomic_write(path) as tmp:
        Path(tmp).write_text("\n".join(out) + "\n</html>\n", encoding="utf-8")
