"""A griffe extension for the API pages: fjrun's docstrings name other objects with
Sphinx roles (``:class:`fjrun.result.Columns```, ``:func:`.simulate```), which
mkdocstrings would show as raw text; this renders each as inline code, the
object's name without the role and without a leading ``~`` or ``.``."""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const):`~?\.?([^`]+)`")


def unrole(text: str) -> str:
    """``text`` with every Sphinx role replaced by inline code of its target."""
    return ROLE.sub(lambda m: f"`{m.group(1)}`", text)


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every docstring griffe loads."""

    def on_object(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = unrole(obj.docstring.value)
