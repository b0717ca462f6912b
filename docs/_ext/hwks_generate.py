"""Generate the reference pages from the code before Sphinx reads the sources.

Everything the code can say about itself is written into ``docs/generated/`` (not committed)
at the start of every build, so the site follows the code without hand edits:

- ``cli.rst``: every ``hwks-lab`` verb and option, walked from the argparse parsers;
- ``plugins/``: one page per registered descriptor and correspondence plugin (name,
  summary, parameters with defaults, presets), read from the registries;
- ``api/``: one page per pipeline stage, an ``automodule`` for every public module found
  by walking the package, and the stage's public names;
- ``notebooks/``: the notebooks (saved without outputs), executed by myst-nb.

A file is rewritten only when its text changes, so that Sphinx rebuilds only what changed.
"""

from __future__ import annotations

import importlib
import inspect
import shutil
from pathlib import Path

from sphinx.util import logging

import hwks_examples
from hwks_reference import STAGES, public_modules, stage_of

logger = logging.getLogger(__name__)


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def _esc(text) -> str:
    """Text safe inside reStructuredText (argparse help strings, summaries)."""
    text = " ".join(str(text).split())
    for ch in "\\*`|_":
        text = text.replace(ch, "\\" + ch)
    return text


def _title(text: str, char: str = "=") -> str:
    return f"{text}\n{char * len(text)}\n"


# -- CLI ---------------------------------------------------------------------------------
def _option_signature(action) -> str:
    import argparse

    if not action.option_strings:
        return action.metavar if isinstance(action.metavar, str) else action.dest
    if action.nargs == 0 or isinstance(action, (argparse._StoreTrueAction,
                                                argparse._StoreFalseAction,
                                                argparse._HelpAction,
                                                argparse._VersionAction)):
        return ", ".join(action.option_strings)
    if isinstance(action.metavar, tuple):
        metavar = " ".join(action.metavar)
    else:
        metavar = action.metavar or action.dest.upper()
        if isinstance(action.nargs, int) and action.nargs > 1:
            metavar = " ".join([metavar] * action.nargs)
        elif action.nargs in ("+", "*"):
            metavar = f"{metavar} ..."
    return ", ".join(f"{o} {metavar}" for o in action.option_strings)


def _option_text(action) -> str:
    import argparse

    parts = [_esc(action.help) if action.help and action.help != argparse.SUPPRESS else ""]
    if action.choices is not None and not isinstance(action, argparse._SubParsersAction):
        parts.append("One of " + ", ".join(f"``{c}``" for c in action.choices) + ".")
    default = action.default
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        pass
    elif action.option_strings and default not in (None, argparse.SUPPRESS) \
            and not isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
        parts.append(f"Default: ``{default!r}``.")  # the parser's value, even where help says it
    if action.required and action.option_strings:
        parts.append("Required.")
    if isinstance(action, argparse._AppendAction):
        parts.append("Repeatable.")
    return " ".join(p for p in parts if p) or "(no help text)"


def _parser_section(parser, prog: str, help_text: str, level: int) -> list[str]:
    import argparse

    chars = "=-~^\"'"
    out = [f".. _cli-{prog.replace(' ', '-')}:", "", _title(prog, chars[level])]
    if help_text:
        out += [_esc(help_text), ""]
    if parser.description and parser.description != help_text:
        out += [_esc(parser.description), ""]
    usage = parser.format_usage().strip()
    out += [".. code-block:: text", "", "   " + "\n   ".join(usage.splitlines()), ""]
    out += [f".. program:: {prog}", ""]
    subs = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            subs.append(action)
            continue
        if isinstance(action, argparse._HelpAction):
            continue
        out += [f".. option:: {_option_signature(action)}", "", "   " + _option_text(action), ""]
    for action in subs:
        helps = {a.dest: a.help for a in action._choices_actions}
        for name, sub in action.choices.items():
            out += _parser_section(sub, f"{prog} {name}", helps.get(name) or "", level + 1)
    return out


def cli_page() -> str:
    from hwks_lab.cli import build_parser

    parser = build_parser()
    lines = [
        ".. This page is generated from the argparse parsers (docs/_ext/hwks_generate.py).", "",
        ".. _cli:", "", ".. _cli-hwks-lab:", "", _title("Command-line reference"),
        "Every verb and option of ``hwks-lab``, read from the parsers themselves. Errors are "
        "one line on stderr with a non-zero exit code (2 for bad input, 1 otherwise); "
        "``hwks-lab --debug VERB ...`` shows the traceback. The files each verb writes are "
        "described in :doc:`/outputs`.", "",
    ]
    body = _parser_section(parser, "hwks-lab", parser.description or "", 1)
    return "\n".join(lines + body[3:]) + "\n"  # the top parser's own title is the page's


# -- plugins -----------------------------------------------------------------------------
def registries():
    from hwks_lab import correspondence, descriptors

    return [("descriptor", descriptors.REGISTRY), ("correspondence", correspondence.REGISTRY)]


def plugin_label(kind: str, name: str) -> str:
    return f"plugin-{kind}-{name}"


def _param_table(cls) -> list[str]:
    sig = inspect.signature(cls.__init__)
    rows = [(p.name, "required" if p.default is p.empty else f"``{p.default!r}``")
            for p in sig.parameters.values() if p.name != "self"]
    if not rows:
        return ["This plugin has no parameters.", ""]
    out = [".. list-table::", "   :header-rows: 1", "", "   * - parameter", "     - default"]
    for name, default in rows:
        out += [f"   * - ``{name}``", f"     - {default}"]
    return out + [""]


def plugin_page(kind: str, name: str, cls) -> str:
    documented = cls.__module__.startswith("hwks_lab.")
    path = f"{cls.__module__}.{cls.__qualname__}"
    lines = [f".. _{plugin_label(kind, name)}:", "",
             _title(f"{name} ({kind})"), _esc(cls.summary or "(no summary)"), "",
             f"Class :class:`{path}`" + ("" if documented else " (a third-party plugin)") + ".",
             "", _title("Parameters", "-")]
    lines += _param_table(cls)
    presets = getattr(cls, "presets", None) or {}
    if presets:
        lines += [_title("Presets", "-"), ".. list-table::", "   :header-rows: 1", "",
                  "   * - preset", "     - parameters"]
        for preset, params in presets.items():
            shown = ", ".join(f"``{k}={v!r}``" for k, v in params.items()) or "(none)"
            lines += [f"   * - ``{preset}``", f"     - {shown}"]
        lines.append("")
    tunable = getattr(cls, "tunable", None) or {}
    if tunable:
        lines += [_title("Tunable parameters", "-"),
                  "What ``hwks-lab tune`` may sweep over:", ""]
        lines += [f"- ``{k}``: {_esc(v)}" for k, v in tunable.items()] + [""]
    lines += [_title("Use", "-")]
    if kind == "descriptor":
        preset = next(iter(presets), None)
        flag = f" --preset {preset}" if preset else ""
        arg = f', preset="{preset}"' if preset else ""
        lines += [".. code-block:: bash", "", f"   hwks-lab describe MESH --descriptor {name}{flag}",
                  "", ".. code-block:: python", "", "   from hwks_lab import descriptors",
                  f'   values = descriptors.get("{name}"{arg}).compute(spectrum)  # (n, d)', ""]
        flags = [f"scalar (one column): ``{bool(getattr(cls, 'scalar', False))}``",
                 f"sign invariant: ``{bool(getattr(cls, 'sign_invariant', True))}``"]
    else:
        lines += [".. code-block:: bash", "", f"   hwks-lab correspond A B --method {name}", "",
                  ".. code-block:: python", "", "   from hwks_lab import correspondence",
                  f'   pm = correspondence.match(mesh_a, mesh_b, method="{name}")'
                  "  # pm.p2p_ab, pm.p2p_ba", ""]
        flags = [f"needs spectra: ``{bool(getattr(cls, 'needs_spectra', True))}``"]
    lines += [_title("Properties", "-")] + [f"- {f}" for f in flags] + [""]
    lines += [_title("Reference", "-"), f".. autoclass:: {path}"]
    if documented:
        lines.append("   :no-index:")
    lines.append("")
    return "\n".join(lines) + "\n"


def plugin_pages(out: Path) -> None:
    index = [".. This page is generated from the plugin registries.", "", ".. _plugins:", "",
             _title("Plugins"),
             "Every descriptor and correspondence plugin registered when this site was built: "
             "the built-ins and those installed through the entry-point groups "
             "``hwks_lab.descriptors`` and ``hwks_lab.correspondences`` (see "
             ":doc:`/writing-plugins`).", ""]
    for kind, reg in registries():
        classes = reg.classes()
        index += [_title(f"{kind.capitalize()} plugins", "-"), ".. list-table::",
                  "   :header-rows: 1", "", "   * - name", "     - summary"]
        for name in reg.available():
            index += [f"   * - :ref:`{name} <{plugin_label(kind, name)}>`",
                      f"     - {_esc(classes[name].summary or '')}"]
            _write(out / f"{kind}-{name}.rst", plugin_page(kind, name, classes[name]))
        index += ["", ".. toctree::", "   :hidden:", ""]
        index += [f"   {kind}-{name}" for name in reg.available()] + [""]
    _write(out / "index.rst", "\n".join(index) + "\n")
    keep = {f"{k}-{n}.rst" for k, r in registries() for n in r.available()} | {"index.rst"}
    for old in out.glob("*.rst"):
        if old.name not in keep:
            old.unlink()


# -- API ---------------------------------------------------------------------------------
def _names_table(module) -> list[str]:
    """The package's public names (``__all__``) with links to where each is documented."""
    names = getattr(module, "__all__", None)
    if not names:
        return []
    out = [".. list-table:: Public names of ``%s``" % module.__name__, "   :header-rows: 1", "",
           "   * - name", "     - documented at"]
    for name in names:
        obj = getattr(module, name)
        out += [f"   * - ``{module.__name__}.{name}``", f"     - {_link(obj, name)}"]
    return out + [""]


def _link(obj, name: str) -> str:
    if inspect.ismodule(obj):
        return f":mod:`{obj.__name__}`"
    if inspect.ismethod(obj):  # a registry's bound method, e.g. correspondence.available
        owner = type(obj.__self__)
        return f":meth:`{owner.__module__}.{owner.__qualname__}.{obj.__name__}`"
    mod = getattr(obj, "__module__", None)
    qual = getattr(obj, "__qualname__", None)
    if mod and qual and mod.startswith("hwks_lab"):
        role = "class" if inspect.isclass(obj) else "func" if callable(obj) else "data"
        return f":{role}:`{mod}.{qual}`"
    return f"a value: ``{obj!r}``"[:120]


def api_pages(out: Path) -> None:
    mods = public_modules()
    by_stage: dict[str, list[str]] = {key: [] for key, *_ in STAGES}
    for m in mods:
        by_stage[stage_of(m)].append(m)
    index = [".. This page is generated: one page per pipeline stage.", "", ".. _api:", "",
             _title("API reference"),
             "One page per pipeline stage; each documents every public module of the stage "
             "(found by walking the package, so new modules appear by themselves).", "",
             "``import hwks_lab`` is light: the names below load their sub-package on first use.",
             ""]
    import hwks_lab

    index += _names_table(hwks_lab)
    index += [".. toctree::", "   :maxdepth: 1", ""]
    for key, title, summary, _ in STAGES:
        if not by_stage[key]:
            continue
        index.append(f"   {key}")
        page = [f".. _api-{key}:", "", _title(title), _esc(summary), ""]
        for modname in by_stage[key]:
            module = importlib.import_module(modname)
            page += [_title(f"``{modname}``", "-"), f".. automodule:: {modname}",
                     "   :members:", "   :undoc-members:", "   :ignore-module-all:", ""]
            page += _names_table(module) if hasattr(module, "__path__") else []
        _write(out / f"{key}.rst", "\n".join(page) + "\n")
    _write(out / "index.rst", "\n".join(index) + "\n")


# -- notebooks ---------------------------------------------------------------------------
def notebook_pages(root: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    books = sorted((root / "notebooks").glob("*.ipynb"))
    for nb in books:
        target = out / nb.name
        if not target.exists() or target.read_bytes() != nb.read_bytes():
            shutil.copyfile(nb, target)
    readme = (root / "notebooks" / "README.md").read_text()
    page = ["(notebooks)=", "", readme.split("\n", 1)[0].lstrip("# ").strip() and "# Notebooks",
            "", "The notebooks of `notebooks/`, executed when this site was built on the "
            "embedded sample cohort. Their 3D widgets need a running kernel: here each shows "
            "its text summary; open the notebooks in JupyterLab to use them.", "",
            readme.split("\n", 1)[1], "", "```{toctree}", ":maxdepth: 1", ""]
    page += [nb.stem for nb in books] + ["```", ""]
    _write(out / "index.md", "\n".join(page))


# -- what the verbs write ----------------------------------------------------------------
def example_outputs(root: Path, docs: Path, gen: Path) -> None:
    """Fragments of the output contracts from real runs, the study's figures, and a warning
    for every file, column or key the hand-written contract page does not describe."""
    results = hwks_examples.run_examples(root, docs / "_build" / ".examples")
    labels = hwks_examples._labels(root)
    for key, res in results.items():
        _write(gen / "outputs" / f"{key}.inc", hwks_examples.fragment(key, res, labels))
        _write(gen / "outputs" / f"{key}.txt", res["stdout"])
    figures = gen / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    block = []
    for png in sorted((results["study"]["out"] / "figures").glob("*.png")):
        if not (figures / png.name).exists() or \
                (figures / png.name).read_bytes() != png.read_bytes():
            shutil.copyfile(png, figures / png.name)
        block += [f".. figure:: /generated/figures/{png.name}", "   :width: 80%", "",
                  f"   ``figures/{png.name}``", ""]
    _write(gen / "outputs" / "study-figures.inc", "\n".join(block) + "\n")
    contract = (docs / "outputs.rst").read_text()
    for item in hwks_examples.undocumented(results, contract, labels):
        logger.warning("outputs.rst does not describe %s", item, location="outputs",
                       type="hwks", subtype="contract")


# -- Sphinx hook -------------------------------------------------------------------------
def generate(app) -> None:
    docs = Path(app.srcdir)
    root = docs.parent
    gen = docs / "generated"
    _write(gen / "cli.rst", cli_page())
    plugin_pages(gen / "plugins")
    api_pages(gen / "api")
    notebook_pages(root, gen / "notebooks")
    example_outputs(root, docs, gen)
    logger.info("hwks_generate: reference pages written to %s", gen)


def skip_foreign(app, what, name, obj, skip, options):
    """Leave out classes and functions a module imported from another library (autodoc
    cannot always tell them from the module's own, e.g. scipy's Cython cKDTree)."""
    if what == "module" and (inspect.isclass(obj) or inspect.isroutine(obj)):
        if not str(getattr(obj, "__module__", "") or "").startswith("hwks_lab"):
            return True
    return None


def resolve_reexport(app, env, node, contnode):
    """Resolve a reference to a re-exported name (``hwks_lab.studies.run_study``) to where
    the object is documented (``hwks_lab.studies.runner.run_study``); a name that does not
    exist stays unresolved (a warning under ``nitpicky``)."""
    if node.get("refdomain") != "py" or not node.get("reftarget", "").startswith("hwks_lab."):
        return None
    target = node["reftarget"]
    parts = target.split(".")
    obj = None
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        break
    if inspect.ismodule(obj):
        canonical = obj.__name__
    elif hasattr(obj, "__module__") and hasattr(obj, "__qualname__"):
        canonical = f"{obj.__module__}.{obj.__qualname__}"
    else:
        return None
    if canonical == target:
        return None
    domain = env.get_domain("py")
    return domain.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], canonical,
                               node, contnode)


def drop_widget_state(app, pagename, templatename, context, doctree):
    """Leave the executed notebooks' widget state (hundreds of kB of mesh buffers that only a
    live kernel could use) out of their pages."""
    files = context.get("script_files")
    if files:
        context["script_files"] = [
            f for f in files if getattr(f, "attributes", {}).get("type")
            != "application/vnd.jupyter.widget-state+json"]


def setup(app):
    app.connect("builder-inited", generate)
    app.connect("html-page-context", drop_widget_state, priority=900)
    app.connect("missing-reference", resolve_reexport)
    app.connect("autodoc-skip-member", skip_foreign)
    return {"parallel_read_safe": True, "parallel_write_safe": True, "version": "1"}
