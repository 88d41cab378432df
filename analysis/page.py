"""The report's page: sections, tables and figures collected in order, written as
``index.html`` with ``fits.json`` beside it (analysis.report fills it)."""

from __future__ import annotations

import contextlib
import html as html_lib
import json
import math
import traceback
from pathlib import Path

import numpy as np

from . import data, figures, tables

SUMMARY_MARK = "<!-- summary -->"

class Page:
    """Collects sections, tables and figures, and writes index.html and fits.json."""

    def __init__(self, ds):
        self.parts: list[str] = []
        self.summary: list[str] = []
        self.title = f"Campaign report: {ds.attrs.get('campaign_name', 'hopperflow')}"
        self.provenance = {k: ds.attrs[k] for k in (
            "campaign_name", "git_commit", "hopperflow_version", "started", "finished", "host")
            if k in ds.attrs}

    @contextlib.contextmanager
    def guard(self, directory, name):
        """Run one section; if it fails, say so on the page and in errors.txt, and go on.

        A report that stops at the first odd dataset helps nobody: the other sections are
        still worth having, and the failure is visible where the section would have been.
        """
        try:
            yield
        except Exception as err:  # noqa: BLE001 -- recorded and shown, never silent
            with open(directory / "errors.txt", "a", encoding="utf-8") as log:
                log.write(f"--- {name}\n{traceback.format_exc()}\n")
            message = (f"The {name} section could not be computed ({type(err).__name__}: "
                       f"{err}); see errors.txt. Please report it with the dataset.")
            self.parts.append(f"<p><strong>{esc(message)}</strong></p>")
            self.add_summary(message)

    def summary_here(self):
        """Mark where the summary list goes (it is filled as the estimators run)."""
        self.parts.append(SUMMARY_MARK)

    def add_summary(self, text):
        if text:
            self.summary.append(text)

    def section(self, title, text):
        self.parts.append(f"<h2>{esc(title)}</h2>")
        if text:
            self.para(text)

    def para(self, text):
        self.parts.append(f"<p>{esc(text)}</p>")

    def table(self, directory, name, frame, caption, index=False):
        tables_dir = directory / "tables"
        tables_dir.mkdir(parents=True, exist_ok=True)
        frame.to_csv(tables_dir / f"{name}.csv", index=index)
        (tables_dir / f"{name}.md").write_text(f"{caption}\n\n" + tables.markdown(frame, index),
                                               encoding="utf-8")
        self.parts.append(
            f"<details><summary>{esc(caption)} "
            f"(<a href='tables/{name}.csv'>CSV</a>, <a href='tables/{name}.md'>Markdown</a>)"
            f"</summary>{tables.html(frame, index)}</details>")

    def row_start(self):
        """Figures up to :meth:`row_end` go side by side (wrapping on a narrow window)."""
        self.parts.append("<div class='row'>")

    def row_end(self):
        self.parts.append("</div>")

    def figure(self, directory, name, fig, caption):
        figures.save(fig, directory / "figures", name)
        self.parts.append(
            f"<figure><img src='figures/{name}.png' alt='{esc(caption)}'>"
            f"<figcaption>{esc(caption)} (<a href='figures/{name}.pdf'>PDF</a>)"
            f"</figcaption></figure>")

    def write(self, directory, fits) -> Path:
        (directory / "fits.json").write_text(json.dumps(fits, indent=1, allow_nan=False,
                                                        default=json_value), encoding="utf-8")
        meta = ", ".join(f"{k}: {v}" for k, v in self.provenance.items())
        summary = ("<h2>What the data do and do not support</h2><ul>"
                   + "".join(f"<li>{esc(item)}</li>" for item in self.summary) + "</ul>")
        body = "\n".join(self.parts).replace(SUMMARY_MARK, summary)
        page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(self.title)}</title>
<style>
body {{ font-family: sans-serif; max-width: 1100px; margin: 2em auto; line-height: 1.45; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }}
figcaption {{ font-size: 0.9em; color: #444; }}
table {{ border-collapse: collapse; font-size: 0.8em; margin: 0.5em 0; }}
td, th {{ border: 1px solid #ccc; padding: 2px 6px; text-align: right; }}
summary {{ cursor: pointer; margin: 0.4em 0; }}
.row {{ display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; }}
.row figure {{ flex: 1 1 300px; max-width: 48%; }}
</style></head><body>
<h1>{esc(self.title)}</h1>
<p><small>{esc(meta)}. Fit parameters: <a href="fits.json">fits.json</a>;
tables: <code>tables/</code>; figures (PNG, PDF): <code>figures/</code>.</small></p>
{body}
</body></html>
"""
        (directory / "index.html").write_text(page, encoding="utf-8")
        return directory

def esc(text) -> str:
    return html_lib.escape(str(text), quote=True)

def json_value(v):
    v = data.plain(v)
    if isinstance(v, float):
        if math.isnan(v):
            return None
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
    if isinstance(v, np.ndarray):
        return [json_value(x) for x in v.tolist()]
    return v
