"""MkDocs hook: the docstrings are written for Sphinx; on the API reference pages, render their roles
(``:class:`~pkg.mod.Name``` and the like) as plain code, and a paragraph's closing ``::`` (which
introduces a literal block) as ``:``. Listed under ``hooks`` in mkdocs.yml; excluded from the site.
"""

from __future__ import annotations

import re

ROLE = re.compile(r":(?:py:)?(?:attr|class|data|exc|func|meth|mod|obj):<code>(~?)([^<]*)</code>")


def _role(m: re.Match) -> str:
    target = m[2].rsplit(".", 1)[-1] if m[1] else m[2]  # ~pkg.mod.Name shows as Name, as in Sphinx
    return f"<code>{target}</code>"


def on_page_content(html: str, page, **kwargs) -> str:
    if not page.file.src_uri.startswith("api/"):
        return html
    return ROLE.sub(_role, html).replace("::</p>", ":</p>")
