"""A screenshot button: the browser's pixels of the 3D views around it, saved as a PNG.

pythreejs sends no pixels back to the kernel, so this is a tiny anywidget (no bundle, a few
lines of JavaScript): on click it finds the canvases of the nearest enclosing
``.hwks-screenshot-root`` element (one viewer, or a row of linked viewers), draws them side by
side into a 2-D canvas (Chromium keeps the presented WebGL frame for ``drawImage``), and sends
the PNG bytes to the kernel, which writes them next to the notebook (the kernel's working
folder) under a new name: an existing file is never overwritten.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import anywidget
import traitlets

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

_ESM = r"""
function render({ model, el }) {
  const button = document.createElement("button");
  button.className = "jupyter-widgets jupyter-button widget-button hwks-screenshot";
  button.title = "save the view(s) as a PNG next to the notebook";
  button.textContent = "screenshot";
  button.style.width = "100px";
  el.appendChild(button);
  button.addEventListener("click", () => {
    const root = el.closest(".hwks-screenshot-root") || el.parentElement;
    const canvases = Array.from(root.querySelectorAll("canvas")).filter(c => c.width > 0);
    if (!canvases.length) { model.send({ error: "no 3D view to capture" }); return; }
    const out = document.createElement("canvas");
    out.width = canvases.reduce((w, c) => w + c.width, 0);
    out.height = Math.max(...canvases.map(c => c.height));
    const g = out.getContext("2d");
    g.fillStyle = "white"; g.fillRect(0, 0, out.width, out.height);
    let x = 0;
    for (const c of canvases) { g.drawImage(c, x, 0); x += c.width; }
    out.toBlob(blob => blob.arrayBuffer().then(buf =>
      model.send({ png: true, width: out.width, height: out.height }, undefined, [buf])),
      "image/png");
  });
}
export default { render };
"""


def next_free_path(folder, stem: str, suffix: str = ".png") -> Path:
    """``folder/stem-001.png``, or the number after the highest taken (``stem``: no glob
    characters, :class:`ScreenshotButton` checks)."""
    folder = Path(folder)
    taken = [int(m.group(1)) for p in folder.glob(f"{stem}-*{suffix}")
             if (m := re.fullmatch(re.escape(stem) + r"-(\d+)" + re.escape(suffix), p.name))]
    return folder / f"{stem}-{max(taken, default=0) + 1:03d}{suffix}"


def write_new_file(folder, stem: str, data: bytes, suffix: str = ".png") -> Path:
    """Write ``data`` whole under the first free ``folder/stem-NNN.png``; never overwrite.

    The bytes go to a temporary file first, then a hard link gives them their name (a link
    fails where the name exists, so two clicks at once take two names).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=".part", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        for _ in range(1000):
            path = next_free_path(folder, stem, suffix)
            try:
                os.link(tmp, path)
                return path
            except FileExistsError:
                continue
        raise FileExistsError(f"{folder}: no free name for {stem}-NNN{suffix}")
    finally:
        os.unlink(tmp)


class ScreenshotButton(anywidget.AnyWidget):
    """Saves the pixels of the 3D views of the enclosing ``.hwks-screenshot-root`` as a PNG.

    Parameters
    ----------
    folder : path or None
        Where PNGs go (None: the kernel's working folder, which is the notebook's folder).
    stem : str
        File names are ``{stem}-001.png``, ``{stem}-002.png``, ...

    Attributes
    ----------
    last_path : str
        The file written last ("" before the first click); ``message`` says what happened.
    """

    _esm = _ESM
    last_path = traitlets.Unicode("").tag(sync=True)
    message = traitlets.Unicode("").tag(sync=True)

    def __init__(self, folder=None, stem: str = "hwks-view", **kwargs):
        if not re.fullmatch(r"[\w.-]+", stem):
            raise ValueError(f"screenshot stem {stem!r}: use letters, digits, '.', '_', '-'")
        super().__init__(**kwargs)
        self.folder = None if folder is None else Path(folder)
        self.stem = stem
        self.on_msg(self._on_msg)

    def _on_msg(self, _widget, content, buffers) -> None:
        if content.get("error"):
            self.message = str(content["error"])
            return
        data = bytes(buffers[0]) if buffers else b""
        self.save(data)

    def save(self, png: bytes) -> Path:
        """Write ``png`` (the bytes of a PNG file) under a new name; return its path."""
        if not png.startswith(PNG_SIGNATURE):
            self.message = "the browser sent no PNG"
            raise ValueError(f"screenshot: got {len(png)} bytes that are not a PNG")
        path = write_new_file(self.folder or Path.cwd(), self.stem, png)
        self.last_path = str(path)
        self.message = f"saved {path.name}"
        return path
