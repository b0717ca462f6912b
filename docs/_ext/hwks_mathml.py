"""Render Sphinx math as MathML (docutils' LaTeX converter): equations need no JavaScript.

Browsers draw MathML Core natively, so the site shows its equations offline, without the
MathJax download that Sphinx's default renderer fetches from a CDN. LaTeX the converter
cannot read is a build warning (an error under ``-W``), never silently dropped.
"""

from __future__ import annotations

import html

from docutils import nodes
from docutils.utils.math import MathError
from docutils.utils.math.latex2mathml import tex2mathml
from sphinx.util import logging

logger = logging.getLogger(__name__)


def _convert(self, node, latex: str, block: bool) -> str:
    try:
        return tex2mathml(latex, as_block=block)
    except MathError as exc:
        logger.warning("cannot render the equation %r as MathML: %s", latex, exc,
                       location=node, type="hwks", subtype="math")
        return f"<code>{html.escape(latex)}</code>"


def visit_math(self, node):
    self.body.append(self.starttag(node, "span", "", CLASS="math notranslate"))
    self.body.append(_convert(self, node, node.astext(), block=False))
    self.body.append("</span>")
    raise nodes.SkipNode


def visit_displaymath(self, node):
    latex = node.astext()
    self.body.append(self.starttag(node, "div", CLASS="math notranslate"))
    if node.get("number"):
        self.body.append(f'<span class="eqno">({node["number"]})</span>')
    parts = [p for p in latex.split("\n\n") if p.strip()]
    for part in parts:
        self.body.append(_convert(self, node, part, block=True))
    self.body.append("</div>\n")
    raise nodes.SkipNode


def setup(app):
    app.add_html_math_renderer("mathml", (visit_math, None), (visit_displaymath, None))
    app.add_css_file("hwks.css")
    return {"parallel_read_safe": True, "parallel_write_safe": True, "version": "1"}
