"""Griffe extension: the docstrings' Sphinx roles become mkdocstrings cross-references.

The docstrings of polypwfs are numpy style and name other objects with Sphinx roles
(``:func:`fit_r0```, ``:class:`~polypwfs.optical_gain.tracking.OpticalGainTracker```), which
read well in ``help()`` and in an editor. mkdocstrings renders Markdown, where a role would show
as literal text, so this extension rewrites each role before the docstring is parsed:

* a target found in polypwfs, looked up as Python would from where the docstring is (the object
  itself, its parents up to the package, the names its module imports), becomes a link
  ``[`label`][canonical.path]`` (``~`` keeps the last component as the label, as in Sphinx);
* a target outside polypwfs (``numpy.fft.fft``, ``xarray.Dataset``) or a private one (a leading
  underscore: not rendered on the site) becomes plain code, ``label``;
* any other target is a broken reference: it is logged as a warning, which fails the strict build.

Used by ``mkdocs.yml`` (``extensions: [tools/griffe_sphinx_roles.py]``).
"""

from __future__ import annotations

import logging
import re
from typing import Any

import griffe

_logger = logging.getLogger("mkdocs.plugins.griffe_sphinx_roles")

ROLE = re.compile(r":(?:py:)?(func|class|meth|attr|data|mod|obj|exc|const):`(~?)([^`<]*?)\s*(?:<([^`>]+)>)?`")
PACKAGE = "polypwfs"
EXTERNAL = ("numpy", "np.", "scipy", "xarray", "xr.", "dask", "distributed", "astropy", "matplotlib", "h5py",
            "tables", "pydantic", "typer", "click", "rich", "yaml", "pathlib", "typing", "collections", "hcipy",
            "OOPAO", "oopao", "pyfftw", "ducc0", "mkl_fft", "blosc2", "mkidpipeline", "mkidcore", "threadpoolctl",
            "os.", "sys.", "json.", "pickle.", "subprocess.", "concurrent.", "multiprocessing.", "functools.")


def _child(obj: Any, name: str, depth: int = 0) -> Any | None:
    """Member ``name`` of ``obj``, following aliases (imports) inside the package."""
    member = obj.members.get(name) if hasattr(obj, "members") else None
    if member is not None and member.is_alias and depth < 20:
        return _lookup(member.target_path, obj, depth + 1)
    return member


def _lookup(path: str, any_obj: Any, depth: int = 0) -> Any | None:
    """The object at absolute ``path`` in the package tree of ``any_obj``, or None."""
    parts = path.split(".")
    if parts[0] != PACKAGE:
        return None
    node = any_obj
    while node.parent is not None:
        node = node.parent
    for part in parts[1:]:
        node = _child(node, part, depth)
        if node is None:
            return None
    return node


def _resolve(target: str, where: Any) -> Any | None:
    """Resolve ``target`` as written in the docstring of ``where``."""
    if target.startswith(PACKAGE + ".") or target == PACKAGE:
        return _lookup(target, where)
    target = target.lstrip(".")  # Sphinx: a leading dot searches from the current scope first
    scope = where
    while scope is not None:
        head, *rest = target.split(".")
        node = _child(scope, head)
        for part in rest:
            if node is None:
                break
            node = _child(node, part)
        if node is not None:
            return node
        scope = scope.parent
    return _unique(target, where)


def _unique(target: str, where: Any) -> Any | None:
    """The one object of the package whose dotted path ends with ``target`` (Sphinx's search
    for a name not found in scope), or None when there is none or several."""
    root = where
    while root.parent is not None:
        root = root.parent
    matches = []
    stack = [root]
    suffix = "." + target
    while stack:
        obj = stack.pop()
        if obj.path.endswith(suffix):
            matches.append(obj)
        stack.extend(m for m in obj.members.values() if not m.is_alias)
    return matches[0] if len(matches) == 1 else None


def _private(obj: Any) -> bool:
    return any(part.startswith("_") and not part.startswith("__") for part in obj.path.split("."))


def convert(text: str, where: Any) -> str:
    """``text`` with every Sphinx role replaced (see the module docstring)."""

    def replace(match: re.Match) -> str:
        _, tilde, title, explicit = match.groups()
        target = "".join((explicit or title).split())  # a role may wrap across lines
        label = title.strip() if explicit else (target.rsplit(".", 1)[-1] if tilde else target.lstrip("."))
        obj = _resolve(target, where)
        if obj is None:
            if not target.startswith(EXTERNAL):
                _logger.warning("%s: unresolved reference %s in the docstring", where.path, match.group(0))
            return f"`{label}`"
        if _private(obj):
            return f"`{label}`"
        return f"[`{label}`][{obj.path}]"

    return ROLE.sub(replace, text)


class SphinxRoles(griffe.Extension):
    """Rewrite the Sphinx roles of every docstring of the package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        stack: list[Any] = [pkg]
        while stack:
            obj = stack.pop()
            if obj.docstring is not None:
                obj.docstring.value = convert(obj.docstring.value, obj)
            stack.extend(m for m in obj.members.values() if not m.is_alias)
