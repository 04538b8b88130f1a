"""MkDocs hooks of the documentation site (``mkdocs.yml``: ``hooks: [tools/mkdocs_hooks.py]``).

What the site shows that is not a hand-written page comes from here, so that it cannot drift
from the code:

* ``cli/*.md``: one page per ``polypwfs`` command, generated from the typer app (its usage, its
  help text, a table of its arguments and options, and the ``--help`` a terminal shows);
* ``tutorials/*.ipynb``: the jupytext sources ``docs/tutorials/*.py`` converted to notebooks and
  executed (a cell that raises fails the build) in a fresh folder each, into ``build/tutorials``;
  the mkdocs-jupyter plugin renders the executed notebooks; their links, written as the
  sources sit in ``docs/`` (``../mkid.md``), are pointed at the site's pages and checked;
* ``reproduction.md``: the paper-reproduction page, linking ``docs/results/index.html`` (written
  by ``polypwfs reproduce --out docs/results``) and showing each study's figure, or saying how to
  produce them while they are absent;
* the table of public names in ``api/index.md`` (``polypwfs.PUBLIC_NAMES``).

``POLYPWFS_DOCS_EXECUTE=0`` renders the tutorials without running them (for quick edits with
``mkdocs serve``; CI always executes them).
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import posixpath
import re
import tempfile
import time
from pathlib import Path
from typing import Any

from mkdocs.exceptions import PluginError
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.polypwfs")

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = ROOT / "docs" / "tutorials"
EXECUTED = ROOT / "build" / "tutorials"
RESULTS = ROOT / "docs" / "results"
TUTORIAL_TIMEOUT_S = 600  # one cell; the tutorials take well under 2 minutes in all


# ---------------------------------------------------------------------------------------------
# command pages
# ---------------------------------------------------------------------------------------------


def _commands() -> list[tuple[list[str], Any]]:
    """Every leaf command of the ``polypwfs`` app as (path of names, click command)."""
    import typer

    from polypwfs.cli import _register_all, app

    _register_all()
    root = typer.main.get_command(app)
    found: list[tuple[list[str], Any]] = []

    def walk(cmd: Any, path: list[str]) -> None:
        subs = getattr(cmd, "commands", None)
        if subs:
            for name in sorted(subs):
                walk(subs[name], path + [name])
        else:
            found.append((path, cmd))

    walk(root, [])
    return found


def _slug(path: list[str]) -> str:
    return "-".join(path)


def _terminal_help(path: list[str]) -> str:
    from typer.testing import CliRunner

    from polypwfs.cli import app

    result = CliRunner().invoke(app, [*path, "--help"], terminal_width=100,
                                env={"NO_COLOR": "1", "TERM": "dumb", "COLUMNS": "100"})
    if result.exit_code != 0:
        raise PluginError(f"polypwfs {' '.join(path)} --help exited with {result.exit_code}: {result.output}")
    return "\n".join(line.rstrip() for line in result.output.strip("\n").splitlines())


def _cell(text: Any) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def command_page(path: list[str], cmd: Any) -> str:
    """The Markdown page of one command (see the module docstring)."""
    name = "polypwfs " + " ".join(path)
    ctx = cmd.context_class(cmd, info_name=name)  # click's or typer's vendored click, alike
    usage = " ".join([name, *cmd.collect_usage_pieces(ctx)])
    rows = []
    for param in cmd.params:
        if getattr(param, "hidden", False):
            continue
        is_option = param.param_type_name == "option"
        flags = ", ".join(f"`{o}`" for o in [*param.opts, *param.secondary_opts]) if is_option else f"`{param.name.upper()}`"
        type_name = param.bare_type() if hasattr(param, "bare_type") else param.type.name
        kind = "flag" if is_option and param.is_flag else _cell(type_name)
        default = param.default if is_option and not param.required and param.default not in (None, False) else ""
        if callable(default):
            default = ""
        required = "yes" if param.required else ""
        rows.append(f"| {flags} | {kind} | {_cell(getattr(param, 'help', '') or '')} | {_cell(default)} | {required} |")
    lines = [f"# `{name}`", "", (cmd.help or "").strip(), "", "```text", usage, "```", ""]
    if rows:
        lines += ["| argument / option | type | meaning | default | required |", "|---|---|---|---|---|", *rows, ""]
    lines += ['??? note "`--help` as a terminal shows it"', "", "    ```text"]
    lines += [f"    {line}" if line else "" for line in _terminal_help(path).splitlines()]
    lines += ["    ```", "", "*Generated from the typer app by `tools/mkdocs_hooks.py`.*", ""]
    return "\n".join(lines)


def cli_index(commands: list[tuple[list[str], Any]]) -> str:
    lines = ["# Command line", "",
             "Every command of `polypwfs`, generated from the typer app. Bad input ends in one line on "
             "stderr naming the flag, field or file and the allowed range, with exit code 2 "
             "([Architecture](../architecture.md#errors-at-the-edge)).", "",
             "| command | what it does |", "|---|---|"]
    for path, cmd in commands:
        summary = _cell((cmd.help or "").strip().split("\n\n")[0])
        lines.append(f"| [`polypwfs {' '.join(path)}`]({_slug(path)}.md) | {summary} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# tutorials
# ---------------------------------------------------------------------------------------------


def _execute(source: Path, target: Path, run: bool) -> float:
    """Convert ``source`` (jupytext percent) to a notebook at ``target``, executed when ``run``."""
    import jupytext
    import nbformat

    nb = jupytext.read(source)
    elapsed = 0.0
    if run:
        from nbclient import NotebookClient
        from nbclient.exceptions import CellExecutionError

        with tempfile.TemporaryDirectory(prefix=f"polypwfs-{source.stem}-") as work:
            client = NotebookClient(nb, timeout=TUTORIAL_TIMEOUT_S, kernel_name="python3",
                                    resources={"metadata": {"path": work}})
            t0 = time.perf_counter()
            try:
                client.execute()
            except CellExecutionError as exc:
                raise PluginError(f"tutorial {source.name} failed:\n{exc}") from None
            elapsed = time.perf_counter() - t0
    target.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, target)
    return elapsed


def _page_url(src_uri: str) -> str:
    """The URL of a page (Markdown or notebook) with MkDocs' directory URLs: ``mkid.md`` ->
    ``mkid/``, ``tutorials/index.md`` -> ``tutorials/``."""
    stem = posixpath.splitext(src_uri)[0]
    if posixpath.basename(stem) == "index":
        return posixpath.dirname(stem) + "/" if posixpath.dirname(stem) else "./"
    return stem + "/"


LINK = re.compile(r"\]\(([^)#\s]+)(#[^)\s]*)?\)")


def resolve_links(target: Path, src_uri: str, files: Files) -> None:
    """Point the relative links of a notebook's Markdown cells at the site's pages.

    The tutorials link pages as the sources sit in ``docs/`` (``../mkid.md``,
    ``first_loop.ipynb``); MkDocs rewrites such links in Markdown pages only, so this does it for
    the notebooks, and a link to a file that is not in the site fails the build as it would in
    a page.
    """
    import nbformat

    nb = nbformat.read(target, as_version=4)
    base = posixpath.dirname(src_uri)
    here = _page_url(src_uri)

    def replace(match: re.Match) -> str:
        link, anchor = match.group(1), match.group(2) or ""
        if "://" in link or link.startswith("mailto:"):
            return match.group(0)
        uri = posixpath.normpath(posixpath.join(base, link))
        if files.get_file_from_path(uri) is None:
            raise PluginError(f"{src_uri}: link to {link!r}, which is not in the site")
        url = _page_url(uri) if uri.endswith((".md", ".ipynb")) else uri
        rel = posixpath.relpath(url, here) + ("/" if url.endswith("/") else "")
        return f"]({rel}{anchor})"

    for cell in nb.cells:
        if cell.cell_type == "markdown":
            cell.source = LINK.sub(replace, cell.source)
    nbformat.write(nb, target)


# ---------------------------------------------------------------------------------------------
# the reproduction page
# ---------------------------------------------------------------------------------------------


def reproduction_page() -> str:
    lines = ["# Paper reproduction", "",
             "`polypwfs reproduce --out docs/results --size full` runs every study of the paper "
             "([Studies](studies.md)), judges each claim against the paper's numbers and writes the report "
             "`docs/results/index.html` with one folder per study (its `figure.png`, drawn like the paper's "
             "figure, and `headline.json`, the numbers the claim is about). `--size ci` runs the same "
             "protocols on small systems in a few minutes.", ""]
    report = RESULTS / "index.html"
    studies = sorted(p.parent for p in RESULTS.glob("*/figure.png")) if RESULTS.is_dir() else []
    if report.is_file():
        lines += ["[Open the reproduction report](results/index.html){ .md-button }", ""]
    else:
        lines += ['!!! note "Not produced yet"',
                  "    This copy of the documentation was built before the reproduction report was "
                  "produced: run `polypwfs reproduce --out docs/results --size full` (hours on a "
                  "workstation; `--size ci` for minutes) and build the site again.", ""]
    for folder in studies:
        name = folder.name
        lines += [f"## {name}", "", f"![{name}: figure of the study](results/{name}/figure.png)", ""]
        headline = folder / "headline.json"
        if headline.is_file():
            try:
                numbers = json.loads(headline.read_text())
            except json.JSONDecodeError as exc:
                raise PluginError(f"{headline}: not JSON ({exc})") from None
            lines += ["| headline | value |", "|---|---|"]
            lines += [f"| `{key}` | {_cell(json.dumps(value))} |" for key, value in numbers.items()
                      if not isinstance(value, (dict, list))]
            lines.append("")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# public names
# ---------------------------------------------------------------------------------------------


def public_names_table() -> str:
    import polypwfs

    lines = ["| name | defined in | what it is |", "|---|---|---|"]
    for name, module in polypwfs.PUBLIC_NAMES.items():
        obj = getattr(importlib.import_module(module), name)
        doc = (obj.__doc__ or "").strip().split("\n\n")[0]
        lines.append(f"| [`{name}`][{module}.{name}] | `{module}` | {_cell(doc)} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# events
# ---------------------------------------------------------------------------------------------


def on_config(config: Any) -> Any:
    """Add one navigation entry per command under "Command line"."""
    commands = _commands()
    for i, entry in enumerate(config["nav"]):
        if isinstance(entry, dict) and "Command line" in entry:
            config["nav"][i] = {"Command line": ["cli/index.md", *(f"cli/{_slug(p)}.md" for p, _ in commands)]}
    return config


@event_priority(100)  # before mkdocs-jupyter wraps the notebooks
def on_files(files: Files, config: Any) -> Files:
    commands = _commands()
    files.append(File.generated(config, "cli/index.md", content=cli_index(commands)))
    for path, cmd in commands:
        files.append(File.generated(config, f"cli/{_slug(path)}.md", content=command_page(path, cmd)))
    files.append(File.generated(config, "reproduction.md", content=reproduction_page()))

    run = os.environ.get("POLYPWFS_DOCS_EXECUTE", "1") != "0"
    timings = {}
    for source in sorted(TUTORIALS.glob("*.py")):
        target = EXECUTED / "tutorials" / f"{source.stem}.ipynb"
        log.info("tutorial %s: %s", source.name, "executing" if run else "converting (not executed)")
        timings[source.stem] = _execute(source, target, run)
        log.info("tutorial %s: %.1f s", source.name, timings[source.stem])
        files.append(File(f"tutorials/{source.stem}.ipynb", str(EXECUTED), config["site_dir"], config["use_directory_urls"]))
    for source in sorted(TUTORIALS.glob("*.py")):  # once every page is known
        resolve_links(EXECUTED / "tutorials" / f"{source.stem}.ipynb", f"tutorials/{source.stem}.ipynb", files)
    if run:
        EXECUTED.mkdir(parents=True, exist_ok=True)
        (EXECUTED / "timings.json").write_text(json.dumps({k: round(v, 1) for k, v in timings.items()}, indent=1))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    if page.file.src_uri == "api/index.md":
        return markdown.replace("<!-- public-names -->", public_names_table())
    return markdown

