"""The documentation site's generators (tools/) and the public API they document.

The strict site build itself (``mkdocs build --strict``, tutorials executed) runs in ``.ci/run``
after the tests; these tests check the pieces that build could get silently wrong.
"""

from __future__ import annotations

import importlib.util
import logging
import re
import sys
from pathlib import Path

import pytest

import polypwfs

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str):
    path = ROOT / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_polypwfs_docs_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_public_names_import_from_their_modules():
    """Every name of ``polypwfs.__all__`` is the object its module defines (not a copy)."""
    import importlib

    assert polypwfs.__all__[0] == "__version__"
    for name, module in polypwfs.PUBLIC_NAMES.items():
        assert getattr(polypwfs, name) is getattr(importlib.import_module(module), name), name
    with pytest.raises(AttributeError, match="no attribute 'Pyramid'"):
        polypwfs.Pyramid  # noqa: B018 - public through its module only


def test_version_is_the_installed_distribution_version():
    from importlib.metadata import version

    assert polypwfs.__version__ == version("polypwfs")
    assert (Path(polypwfs.__file__).parent / "py.typed").is_file()


def test_every_command_gets_a_page_with_every_option():
    pytest.importorskip("mkdocs")
    hooks = _load("mkdocs_hooks")
    commands = dict((" ".join(path), cmd) for path, cmd in hooks._commands())
    # the commands the README documents (README.md, "Commands")
    for name in ("run", "demo", "bands", "photometry", "og-lut", "track", "sweep", "study", "mkid bin", "mkid simulate"):
        assert name in commands, name
    page = hooks.command_page(["track"], commands["track"])
    for flag in ("--lut", "--method", "--window", "--json", "TELEMETRY"):
        assert f"`{flag}`" in page, flag
    assert "| `--method` | str |" in page and "| lsq |" in page  # type and default from the typer app
    index = hooks.cli_index(list(hooks._commands()))
    assert index.count(".md) |") == len(commands)  # one row per command


def test_reproduction_page_without_and_with_results(tmp_path, monkeypatch):
    pytest.importorskip("mkdocs")
    hooks = _load("mkdocs_hooks")
    monkeypatch.setattr(hooks, "RESULTS", tmp_path)
    assert "Not produced yet" in hooks.reproduction_page()
    (tmp_path / "index.html").write_text("<html></html>")
    (tmp_path / "band_loops").mkdir()
    (tmp_path / "band_loops" / "figure.png").write_bytes(b"")
    (tmp_path / "band_loops" / "headline.json").write_text('{"strehl_gain": 0.05}')
    page = hooks.reproduction_page()
    assert "Not produced yet" not in page and "](results/index.html)" in page
    assert "results/band_loops/figure.png" in page and "| `strehl_gain` | 0.05 |" in page


def test_sphinx_roles_become_cross_references(caplog):
    griffe = pytest.importorskip("griffe")
    roles = _load("griffe_sphinx_roles")
    pkg = griffe.load("polypwfs", search_paths=[str(ROOT / "src")])
    tracker = pkg["optical_gain.tracking.OpticalGainTracker"]
    # a name in scope, a ~ absolute path, an external target, a private one
    text = roles.convert(":meth:`update`, :class:`~polypwfs.wfs.photons.PhotonList`, "
                         ":func:`numpy.fft.fft`, :class:`_Moments`", tracker)
    assert text == ("[`update`][polypwfs.optical_gain.tracking.OpticalGainTracker.update], "
                    "[`PhotonList`][polypwfs.wfs.photons.PhotonList], `numpy.fft.fft`, `_Moments`")
    # an import followed to the defining module
    loop = pkg["simulation.loop"]
    assert roles.convert(":class:`SystemConfig`", loop) == "[`SystemConfig`][polypwfs.config.SystemConfig]"
    with caplog.at_level(logging.WARNING):
        assert roles.convert(":func:`no_such_function`", tracker) == "`no_such_function`"
    assert any("unresolved reference" in r.getMessage() for r in caplog.records)


def test_tutorials_are_jupytext_percent_scripts():
    """Each tutorial parses as a notebook whose first cell is its title, and writes only to its
    working folder (relative paths), so that the site build can run it in a temporary folder."""
    jupytext = pytest.importorskip("jupytext")
    sources = sorted((ROOT / "docs" / "tutorials").glob("*.py"))
    assert [p.stem for p in sources] == ["first_loop", "mkid_photon_tables", "sweep_on_a_cluster", "telemetry_optical_gains"]
    for source in sources:
        nb = jupytext.read(source)
        assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# "), source.name
        code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
        assert not re.search(r"""["'](/|\.\./)""", code), f"{source.name}: absolute or parent path"


def test_tutorial_links_point_at_site_pages(tmp_path):
    """A notebook's links written as in docs/ (``../mkid.md``) become the site's URLs; a link
    to a page that does not exist fails the build."""
    pytest.importorskip("mkdocs")
    import nbformat
    from mkdocs.exceptions import PluginError
    from mkdocs.structure.files import File, Files

    hooks = _load("mkdocs_hooks")
    site = str(tmp_path / "site")
    files = Files([File(p, str(tmp_path), site, True) for p in ("mkid.md", "tutorials/a.ipynb", "tutorials/b.ipynb")])
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(
        "[m](../mkid.md#energy) [b](b.ipynb) [web](https://example.org/x.md)")])
    path = tmp_path / "a.ipynb"
    nbformat.write(nb, path)
    hooks.resolve_links(path, "tutorials/a.ipynb", files)
    assert nbformat.read(path, as_version=4).cells[0].source == (
        "[m](../../mkid/#energy) [b](../b/) [web](https://example.org/x.md)")
    nbformat.write(nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("[x](../nope.md)")]), path)
    with pytest.raises(PluginError, match="nope.md"):
        hooks.resolve_links(path, "tutorials/a.ipynb", files)
