"""A self-contained HTML report: text, tables, links to the output files and PNG figures.

Each figure is written as ``NAME.png`` next to ``report.html``; its caption says which run and
which file the plotted data come from, and the same text is stored in the PNG's ``Description``
and ``Source`` metadata, so a figure copied out of the report still says what it shows.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib.pyplot as plt

from .io import atomic_path

__all__ = ["Report"]

_STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.4}"
    "table{border-collapse:collapse;margin:0.5em 0 1em}"
    "td,th{border:1px solid #bbb;padding:3px 8px;font-size:13px}"
    "th{background:#eee;text-align:center;font-weight:600}"
    "td{text-align:right}td:first-child{text-align:left}"
    "table.kv td{text-align:left}table.kv td:first-child{font-weight:600;white-space:nowrap}"
    "figure{margin:1.5em 0}figcaption{font-size:13px;color:#444}"
    "p.meta{color:#555;font-size:13px}h2{margin-top:1.6em;border-bottom:1px solid #ddd}"
)


class Report:
    """Collect text, tables, links and figures, then write ``report.html`` and its PNGs.

    Parameters
    ----------
    title : str
        The page title and heading.
    meta : str, optional
        One line under the title (package version, date).
    """

    def __init__(self, title: str, meta: str = "") -> None:
        self.title = title
        self.meta = meta
        self._items: list[tuple[str, Any]] = []  # payload per kind: str, (caption, rows), ...

    def add_heading(self, text: str) -> None:
        self._items.append(("heading", text))

    def add_text(self, text: str) -> None:
        self._items.append(("text", text))

    def add_key_values(self, caption: str, rows: Mapping[str, object]) -> None:
        """A two-column table ``name | value`` (a configuration)."""
        self._items.append(("kv", (caption, dict(rows))))

    def add_table(
        self,
        caption: str,
        rows: Mapping[str, object] | Sequence[Mapping[str, object]],
        columns: Mapping[str, str] | None = None,
    ) -> None:
        """A table, one row per mapping; ``columns`` maps each key to its header (with units).

        Without ``columns`` every key of every row is a column, headed by the key itself.
        """
        rows = [rows] if isinstance(rows, Mapping) else list(rows)
        if columns is None:
            columns = {k: k for k in dict.fromkeys(k for r in rows for k in r)}
        self._items.append(("table", (caption, rows, dict(columns))))

    def add_links(self, caption: str, links: Mapping[str, str]) -> None:
        """A list of output files, ``links[file name] = what it holds``."""
        self._items.append(("links", (caption, dict(links))))

    def add_figure(self, name: str, caption: str, fig, source: str = "") -> None:
        """A matplotlib figure, written as ``name.png``; ``source`` names the data it plots."""
        self._items.append(("figure", (name, caption, fig, source)))

    def write(self, folder: str | Path) -> Path:
        """Write ``report.html`` and the figures into ``folder``; returns the HTML path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        esc = html.escape
        parts = [
            "<!doctype html><html><head><meta charset='utf-8'>",
            f"<title>{esc(self.title)}</title><style>{_STYLE}</style></head><body>",
            f"<h1>{esc(self.title)}</h1>",
        ]
        if self.meta:
            parts.append(f"<p class='meta'>{esc(self.meta)}</p>")
        for kind, item in self._items:
            if kind == "heading":
                parts.append(f"<h2>{esc(str(item))}</h2>")
            elif kind == "text":
                parts.append(f"<p>{esc(str(item))}</p>")
            elif kind == "kv":
                caption, rows = item
                parts.append(f"<h3>{esc(caption)}</h3><table class='kv'>")
                parts.extend(f"<tr><td>{esc(str(k))}</td><td>{esc(_fmt(v))}</td></tr>" for k, v in rows.items())
                parts.append("</table>")
            elif kind == "table":
                caption, rows, columns = item
                parts.append(f"<h3>{esc(caption)}</h3><table><tr>")
                parts.extend(f"<th>{esc(h)}</th>" for h in columns.values())
                parts.append("</tr>")
                for r in rows:
                    cells = "".join(f"<td>{esc(_fmt(r.get(k, '')))}</td>" for k in columns)
                    parts.append(f"<tr>{cells}</tr>")
                parts.append("</table>")
            elif kind == "links":
                caption, links = item
                parts.append(f"<h3>{esc(caption)}</h3><ul>")
                parts.extend(
                    f"<li><a href='{esc(name, quote=True)}'>{esc(name)}</a>: {esc(what)}</li>" for name, what in links.items()
                )
                parts.append("</ul>")
            else:
                name, caption, fig, source = item
                png = folder / f"{name}.png"
                with atomic_path(png) as tmp:
                    fig.savefig(tmp, dpi=110, format="png", metadata={"Description": caption, "Source": source})
                plt.close(fig)
                note = f" Data: {source}." if source else ""
                parts.append(
                    f"<figure id='{esc(name, quote=True)}'><img src='{esc(png.name, quote=True)}' style='max-width:100%'"
                    f" alt='{esc(caption, quote=True)}'><figcaption>{esc(caption)}{esc(note)}</figcaption></figure>"
                )
        parts.append("</body></html>")
        out = folder / "report.html"
        with atomic_path(out) as tmp:
            tmp.write_text("\n".join(parts), encoding="utf-8")
        return out


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
