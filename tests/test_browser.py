"""The notebooks in a real browser: JupyterLab on 127.0.0.1, headless Chromium via Playwright.

For every notebook: open it, run all cells, and check that no cell raised, that no widget
failed (no "Error displaying widget", no widget state errors in the console, no error line of
our widgets), that every 3D view drew (non-background pixels in its canvas), that moving
each descriptor explorer's first slider changes the colours, that each morph plays, and (in
the first notebook) that dragging orbits the view and "fit view" brings it back. A last
test times a 100k-vertex mesh: display and recolour (printed, and checked against the
budgets of the issue, display in a few seconds and recolour under 0.5 s, with a margin of
about 3x for a loaded machine: 15 s and 1 s).

Screenshots go to ``$HWKS_LAB_SCREENSHOTS`` (else a temporary folder, printed). Needs the
``playwright`` Python package and a Chromium at ``$HWKS_LAB_CHROMIUM`` (default Debian's
``/usr/bin/chromium``); skipped with the reason otherwise. Run with ``pytest -m browser``.
"""

from __future__ import annotations

import io
import json
import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
CHROMIUM = os.environ.get("HWKS_LAB_CHROMIUM", "/usr/bin/chromium")
# swiftshader WebGL must be allowed explicitly in new Chromium; never --use-gl=swiftshader
CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
# console messages that mean a widget failed (pythreejs and ipywidgets log these, show nothing)
WIDGET_FAILURES = ("Error setting state", "Error displaying widget", "Could not create",
                   "is not a function", "Exception opening new comm", "Failed to load model")

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(pip install playwright)")
if not Path(CHROMIUM).is_file():
    pytest.skip(f"no Chromium at {CHROMIUM} (apt install chromium, or set HWKS_LAB_CHROMIUM)",
                allow_module_level=True)
Image = pytest.importorskip("PIL.Image")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def screenshots(tmp_path_factory) -> Path:
    d = Path(os.environ.get("HWKS_LAB_SCREENSHOTS") or tmp_path_factory.mktemp("screenshots"))
    d.mkdir(parents=True, exist_ok=True)
    print(f"\nscreenshots: {d}")
    return d


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """JupyterLab on 127.0.0.1 (free port, random token) serving copies of the notebooks.

    Copies, so that Lab's autosave never writes outputs into the repository. Settings,
    workspaces and configuration live in temporary folders: ``buildCheck`` is off (open3d's
    Dash extension would otherwise pop up "build recommended") and news are not fetched.
    """
    from hwks_lab.cohorts.samples import write_samples

    base = tmp_path_factory.mktemp("lab")
    served = base / "served"
    (served / "notebooks").mkdir(parents=True)
    for p in NOTEBOOKS:
        shutil.copy(p, served / "notebooks" / p.name)
    samples = base / "samples"
    write_samples(samples)
    config = base / "config"
    (config / "labconfig").mkdir(parents=True)
    (config / "labconfig" / "page_config.json").write_text(
        json.dumps({"buildCheck": False, "buildAvailable": False}))
    settings = base / "settings" / "@jupyterlab" / "apputils-extension"
    settings.mkdir(parents=True)
    (settings / "notification.jupyterlab-settings").write_text(
        json.dumps({"fetchNews": "false", "checkForUpdates": False}))
    port, token = _free_port(), secrets.token_hex(16)
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(config),
               JUPYTERLAB_SETTINGS_DIR=str(base / "settings"),
               JUPYTERLAB_WORKSPACES_DIR=str(base / "workspaces"),
               JUPYTER_RUNTIME_DIR=str(base / "runtime"),
               HWKS_LAB_SAMPLES=str(samples), HWKS_LAB_STUDY_OUT=str(base / "study"))
    real = Path(os.environ.get("HWKS_LAB_REAL_DATA") or ROOT.parent / "shared" / "data")
    if real.is_dir():  # the copies cannot find it relative to themselves
        env["HWKS_LAB_REAL_DATA"] = str(real.resolve())
    cmd = [sys.executable, "-m", "jupyterlab", "--no-browser", "--ip=127.0.0.1",
           f"--port={port}", "--ServerApp.port_retries=0", f"--IdentityProvider.token={token}",
           f"--ServerApp.root_dir={served}", "--LabApp.expose_app_in_browser=True",
           "--ServerApp.allow_root=True"]
    log = open(base / "lab.log", "w")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(240):
            if proc.poll() is not None:
                pytest.fail(f"JupyterLab exited ({proc.returncode}): {(base / 'lab.log').read_text()[-2000:]}")
            try:
                urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2)
                break
            except OSError:
                time.sleep(0.5)
        else:
            pytest.fail("JupyterLab did not answer within 120 s")
        yield {"url": url, "token": token, "served": served, "log": base / "lab.log"}
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------
def open_notebook(browser, lab, name: str):
    page = browser.new_page(viewport={"width": 1500, "height": 1050})
    page.console_errors = []
    page.on("console", lambda m: m.type == "error" and page.console_errors.append(m.text))
    page.on("pageerror", lambda e: page.console_errors.append(f"uncaught: {e}"))
    page.dash_comms = []

    def watch(ws):
        def frame(payload):
            text = payload if isinstance(payload, str) else payload.decode("latin-1")
            page.dash_comms += re.findall(r'"target_name": ?"dash"', text)
        ws.on("framereceived", frame)
    page.on("websocket", watch)
    page.goto(f"{lab['url']}/lab/tree/notebooks/{name}?token={lab['token']}&reset")
    page.wait_for_function("() => window.jupyterapp && window.jupyterapp.shell.currentWidget"
                           " && window.jupyterapp.shell.currentWidget.sessionContext",
                           timeout=90_000)
    page.evaluate("""async () => { const nb = window.jupyterapp.shell.currentWidget;
        await nb.context.ready; await nb.sessionContext.ready; }""")
    return page


def run_all(page, timeout_s: float = 400) -> float:
    """Run every cell; return the seconds until the kernel is idle with every cell run."""
    t0 = time.perf_counter()
    page.evaluate("() => window.jupyterapp.commands.execute('notebook:run-all-cells')")
    page.wait_for_function("""() => { const nb = window.jupyterapp.shell.currentWidget;
        const k = nb.sessionContext.session && nb.sessionContext.session.kernel;
        const cells = nb.content.widgets.filter(c => c.model.type === 'code');
        return k && k.status === 'idle' && cells.every(c => c.model.executionCount !== null); }""",
                           timeout=timeout_s * 1000, polling=300)
    return time.perf_counter() - t0


def error_outputs(page) -> list[str]:
    return page.evaluate("""() => { const nb = window.jupyterapp.shell.currentWidget; const out = [];
        nb.content.widgets.forEach((c, i) => { if (c.model.type !== 'code') return;
          c.model.outputs.toJSON().forEach(o => { if (o.output_type === 'error')
            out.push(`cell ${i}: ${o.ename}: ${o.evalue}`); }); });
        return out; }""")


def widget_errors(page) -> list[str]:
    shown = page.evaluate("""() => Array.from(document.querySelectorAll(
        '.hwks-error, .jupyter-widgets-error-widget, .jp-OutputArea-output')).filter(e =>
        e.classList.contains('hwks-error') || e.classList.contains('jupyter-widgets-error-widget')
        || (e.textContent || '').includes('Error displaying widget')).map(e => e.textContent.slice(0, 300))""")
    logged = [m for m in page.console_errors if any(f in m for f in WIDGET_FAILURES)]
    # importing open3d imports dash, which opens a "dash" comm that only its (unbuilt) lab
    # extension would answer: JupyterLab logs "Exception opening new comm" for each, harmless
    for _ in page.dash_comms:
        if "Exception opening new comm" in logged:
            logged.remove("Exception opening new comm")
    return shown + logged


def canvas_pixels(locator) -> np.ndarray:
    """(h, w, 3) uint8 of what the canvas shows (an element screenshot: WebGL or 2D)."""
    locator.scroll_into_view_if_needed()
    png = locator.screenshot(animations="disabled")
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def drawn_fraction(pixels: np.ndarray, background=(255, 255, 255)) -> float:
    diff = np.abs(pixels.astype(np.int16) - np.array(background, np.int16)).max(axis=2)
    return float((diff > 12).mean())


def coloured_fraction(pixels: np.ndarray, spread: int = 40) -> float:
    """Share of pixels in colour, not grey (channels more than ``spread`` apart): a mesh
    coloured by a colour map, where a plain or back-tinted grey mesh has almost none."""
    px = pixels.astype(np.int16)
    return float(((px.max(axis=2) - px.min(axis=2)) > spread).mean())


def wait_drawn(locator, timeout_s: float = 60.0, min_fraction: float = 0.02):
    t0 = time.perf_counter()
    while True:
        px = canvas_pixels(locator)
        frac = drawn_fraction(px)
        if frac >= min_fraction:
            return time.perf_counter() - t0, px, frac
        if time.perf_counter() - t0 > timeout_s:
            return None, px, frac
        time.sleep(0.1)


def wait_changed(locator, before: np.ndarray, timeout_s: float = 20.0, t0: float | None = None):
    """Seconds (from ``t0``) until the canvas differs from ``before``; None on time-out."""
    t0 = time.perf_counter() if t0 is None else t0
    while time.perf_counter() - t0 < timeout_s:
        px = canvas_pixels(locator)
        if px.shape == before.shape and np.abs(px.astype(np.int16) - before).max(axis=2).__gt__(30).mean() > 0.005:
            return time.perf_counter() - t0, px
        time.sleep(0.03)
    return None, canvas_pixels(locator)


# Pixel checksums of a view's WebGL canvas, read back through a 2D canvas (Chromium keeps
# the presented frame for drawImage), sampled every animation frame: sub-frame timings,
# without the cost of a screenshot per poll.
JS_CHECKSUM = """(c) => { const o = document.createElement('canvas'); o.width = 96;
    o.height = 72; const g = o.getContext('2d', {willReadFrequently: true});
    g.drawImage(c, 0, 0, 96, 72); const d = g.getImageData(0, 0, 96, 72).data;
    let s = 0, drawn = 0; for (let i = 0; i < d.length; i += 4) {
      s += d[i] + 3 * d[i + 1] + 7 * d[i + 2];
      if (d[i] < 243 || d[i + 1] < 243 || d[i + 2] < 243) drawn++; }
    return [s, drawn / (d.length / 4)]; }"""

JS_WATCH_ENTER = """([canvas, checksum]) => { const sum = eval(checksum); const base = sum(canvas)[0];
    const w = window.__hwksWatch = {t0: null, t1: null, tmsg: null};
    const onKey = e => { if (e.key === 'Enter') { w.t0 = performance.now();
      document.removeEventListener('keydown', onKey, true); } };
    const kernel = window.jupyterapp.shell.currentWidget.sessionContext.session.kernel;
    const onMsg = (k, msg) => { if (w.t0 !== null && w.tmsg === null
        && msg.header.msg_type === 'comm_msg' && msg.buffers && msg.buffers.length) {
      w.tmsg = performance.now(); kernel.iopubMessage.disconnect(onMsg); } };
    kernel.iopubMessage.connect(onMsg);
    document.addEventListener('keydown', onKey, true);
    const loop = () => { if (w.t0 !== null && sum(canvas)[0] !== base) {
      w.t1 = performance.now(); return; } requestAnimationFrame(loop); };
    requestAnimationFrame(loop); }"""

JS_RUN_ALL_UNTIL_DRAWN = """async ([checksum, timeoutMs]) => { const sum = eval(checksum);
    const t0 = performance.now();
    window.jupyterapp.commands.execute('notebook:run-all-cells');
    return await new Promise(resolve => { const loop = () => {
      const c = document.querySelector('.hwks-mesh-viewer canvas');
      if (c && c.width > 0 && sum(c)[1] > 0.02) return resolve(performance.now() - t0);
      if (performance.now() - t0 > timeoutMs) return resolve(null);
      requestAnimationFrame(loop); }; loop(); }); }"""


def recolour_seconds(page, viewer_canvas, slider, value, timeout_s: float = 30.0,
                     detail: list | None = None):
    """Seconds from Enter in the slider's readout to the first frame with other pixels.

    ``detail`` gets ``(seconds until the colour buffer arrived from the kernel, seconds
    from then to the drawn frame)``.
    """
    viewer_canvas.scroll_into_view_if_needed()
    viewer_canvas.evaluate("(c, a) => (" + JS_WATCH_ENTER + ")([c, a])", JS_CHECKSUM)
    set_slider(page, slider, value)
    try:
        page.wait_for_function("() => window.__hwksWatch.t1 !== null", timeout=timeout_s * 1000,
                               polling=50)
    except sync_api.TimeoutError:
        return None
    w = page.evaluate("() => window.__hwksWatch")
    if detail is not None and w["tmsg"] is not None:
        detail.append(((w["tmsg"] - w["t0"]) / 1000, (w["t1"] - w["tmsg"]) / 1000))
    return (w["t1"] - w["t0"]) / 1000


def set_slider(page, slider, value) -> None:
    """Type a value into an ipywidgets slider's readout (one change event, as a user would)."""
    readout = slider.locator(".widget-readout")
    readout.scroll_into_view_if_needed()
    readout.click()
    page.keyboard.press("Control+A")
    page.keyboard.type(str(value))
    page.keyboard.press("Enter")


def orbit_and_fit(page, viewer, screenshots) -> None:
    """Dragging turns the mesh (orbit controls); "fit view" brings the first view back."""
    canvas = viewer.locator("canvas").first
    first = canvas_pixels(canvas)
    box = canvas.bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 120, cy + 40, steps=10)
    page.mouse.up()
    took, turned = wait_changed(canvas, first, timeout_s=10)
    Image.fromarray(turned).save(screenshots / "orbit_turned.png")
    assert took is not None, "dragging did not turn the view (orbit controls)"
    viewer.locator("button", has_text="fit view").click()
    time.sleep(1.5)
    back = canvas_pixels(canvas)
    Image.fromarray(back).save(screenshots / "orbit_fit_again.png")

    def dist(a, b):
        return float(np.abs(a.astype(np.int16) - b).mean())
    assert dist(back, first) < 0.5 * dist(turned, first), "fit view did not restore the view"


# ---------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------
@pytest.mark.timeout(900)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_in_lab(path, lab, browser, screenshots):
    page = open_notebook(browser, lab, path.name)
    try:
        seconds = run_all(page)
        print(f"{path.name}: all cells ran in {seconds:.1f} s")
        assert error_outputs(page) == []
        canvases = page.locator(".hwks-mesh-viewer canvas")
        n = canvases.count()
        assert n >= 1, f"{path.name}: no 3D view found"
        for i in range(n):
            took, px, frac = wait_drawn(canvases.nth(i))
            Image.fromarray(px).save(screenshots / f"{path.stem}_view{i}.png")
            assert took is not None, f"{path.name}: 3D view {i} stayed blank ({frac:.1%} drawn)"
        panels = page.locator(".hwks-covariation-panel")
        if path.stem.startswith("03"):  # a template study: its loadings on both templates
            assert panels.locator(".hwks-mesh-viewer canvas").count() == 2, \
                f"{path.name}: the covariation panel shows no 3D loadings"
        for i in range(panels.count()):
            views = panels.nth(i).locator(".hwks-mesh-viewer canvas")
            for j in range(views.count()):
                px = canvas_pixels(views.nth(j))
                Image.fromarray(px).save(screenshots / f"{path.stem}_covariation{i}_{j}.png")
                assert coloured_fraction(px) > 0.02, \
                    f"{path.name}: covariation view {j} is not coloured by its loadings"
        if path.stem.startswith("01"):
            # a viewer of its own (linked views have one "fit views" for the group)
            orbit_and_fit(page, page.locator(
                ".hwks-mesh-viewer:not(.hwks-linked-views .hwks-mesh-viewer)").first, screenshots)
        explorers = page.locator(".hwks-descriptor-explorer")
        for i in range(explorers.count()):
            ex = explorers.nth(i)
            canvas = ex.locator("canvas").first
            before = canvas_pixels(canvas)
            slider = ex.locator(".widget-slider").first
            old = int(slider.locator(".widget-readout").inner_text())
            # a big step: neighbouring energy levels can give nearly the same picture; small
            # values go up threefold (notebook 04's band from eigenpair 5: down to 1 adds only
            # the four smoothest eigenfunctions, a tenth of the colour scale on 8 % of the
            # head's vertices; up to 15, on 36 %)
            took = recolour_seconds(page, canvas, slider, old // 3 if old >= 10 else 3 * old + 2)
            assert took is not None, f"{path.name}: explorer {i}: the colours did not change"
            changed, after = wait_changed(canvas, before, timeout_s=5)
            Image.fromarray(after).save(screenshots / f"{path.stem}_explorer{i}_moved.png")
            assert changed is not None, f"{path.name}: explorer {i}: the picture did not change"
            print(f"{path.name}: explorer {i} recoloured {took:.2f} s after the slider moved")
        studios = page.locator(".hwks-morph-studio")
        for i in range(studios.count()):
            canvas = studios.nth(i).locator(".hwks-morph-viewer canvas").first
            before = canvas_pixels(canvas)
            studios.nth(i).locator("button:has(i.fa-play)").first.click()  # AnimationAction
            took, after = wait_changed(canvas, before)
            Image.fromarray(after).save(screenshots / f"{path.stem}_morph{i}_playing.png")
            assert took is not None, f"{path.name}: the morph did not play"
        page.screenshot(path=str(screenshots / f"{path.stem}.png"))
        for cls in ("hwks-linked-views", "hwks-descriptor-explorer", "hwks-correspondence-view",
                    "hwks-morph-studio", "hwks-cohort-dashboard"):
            found = page.locator(f".{cls}")
            for i in range(found.count()):
                found.nth(i).scroll_into_view_if_needed()
                found.nth(i).screenshot(path=str(screenshots / f"{path.stem}_{cls[5:]}{i}.png"))
        assert widget_errors(page) == []
    finally:
        page.close()


PERF_NOTEBOOK = '''import numpy as np, time, ipywidgets as widgets
from hwks_lab.mesh.shapes import torus
from hwks_lab.widgets import MeshViewer
mesh = torus(400, 250)          # 100,000 vertices, 200,000 faces
t0 = time.perf_counter()
viewer = MeshViewer(mesh, mesh.vertices[:, 2], width=560, height=420)
python_build = time.perf_counter() - t0
frequency = widgets.IntSlider(value=1, min=1, max=20, description="frequency")
recolour_python = []
def recolour(change):
    t = time.perf_counter()
    viewer.set_values(np.sin(change["new"] * np.arctan2(mesh.vertices[:, 1], mesh.vertices[:, 0])))
    recolour_python.append(time.perf_counter() - t)
frequency.observe(recolour, names="value")
print(f"{mesh.n_vertices} vertices; Python side of the viewer: {python_build:.2f} s")
widgets.VBox([frequency, viewer])
'''


@pytest.mark.timeout(600)
def test_100k_vertices_display_and_recolour(lab, browser, screenshots):
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.metadata = {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}}
    nb.cells = [nbformat.v4.new_code_cell(PERF_NOTEBOOK)]
    nbformat.write(nb, lab["served"] / "notebooks" / "perf_100k.ipynb")
    page = open_notebook(browser, lab, "perf_100k.ipynb")
    try:
        ms = page.evaluate(JS_RUN_ALL_UNTIL_DRAWN, [JS_CHECKSUM, 120_000])
        assert ms is not None, "the 100k mesh did not show within 120 s"
        display = ms / 1000
        run_all(page, timeout_s=60)
        printed = page.locator(".jp-OutputArea-output pre").first.inner_text()
        canvas = page.locator(".hwks-mesh-viewer canvas").first
        Image.fromarray(canvas_pixels(canvas)).save(screenshots / "perf_100k.png")
        slider = page.locator(".widget-slider").first
        recolours, parts = [], []
        for value in (5, 9, 13, 17, 3):
            took = recolour_seconds(page, canvas, slider, value, detail=parts)
            assert took is not None, f"the 100k mesh did not recolour (frequency {value})"
            recolours.append(took)
        Image.fromarray(canvas_pixels(canvas)).save(screenshots / "perf_100k_recoloured.png")
        median = float(np.median(recolours))
        print(f"\n{printed.strip()}\n100k vertices: Run All to the first drawn frame "
              f"{display:.2f} s; recolour (Enter in the slider to the first changed frame) "
              f"{', '.join(f'{r:.2f}' for r in recolours)} s, median {median:.2f} s; of which "
              f"kernel round trip {', '.join(f'{a:.2f}' for a, _ in parts)} s and colours "
              f"received to drawn {', '.join(f'{b:.2f}' for _, b in parts)} s; load average "
              f"{', '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
        assert widget_errors(page) == []
        # budgets of the issue (a few seconds; 0.5 s) with a margin for a shared, loaded machine;
        # the timing includes typing into the slider and taking screenshots to see the change
        assert display < 15, f"100k mesh took {display:.1f} s to show"
        assert median < 1.0, f"recolouring 100k vertices took {median:.2f} s (median)"
    finally:
        page.close()


VIEWER_NOTEBOOK = '''import json
import numpy as np
from hwks_lab.mesh.shapes import icosphere, torus
from hwks_lab.widgets import LinkedViews, MeshViewer
sphere = icosphere(4)                       # unit sphere, 2562 vertices, uniform grey
plain = MeshViewer(sphere, None, width=400, height=400)
plain.add_class("hwks-test-sphere")
print(json.dumps({"camera": list(plain.camera.position), "fov": plain.camera.fov,
                  "center": list(map(float, plain.center))}))
plain
'''

BOWL_CELL = '''from hwks_lab.mesh import Mesh
lower = sphere.faces[(sphere.vertices[sphere.faces][:, :, 2] < 0).all(axis=1)]
bowl = MeshViewer(Mesh(sphere.vertices, lower), None, width=300, height=300)
bowl.fit_view([0, 0, 1])            # the lower half seen from above: its inside (its own
bowl.add_class("hwks-test-bowl")    # front, the rule of a first view, is its outside)
bowl
'''

LINKED_CELL = '''ring = torus(60, 30, bumps=0.4, seed=5)    # no symmetry: a turn changes the picture
views = LinkedViews([MeshViewer(ring, width=360, height=320),
                     MeshViewer(ring, width=360, height=320)],
                    [ring.vertices[:, 2], ring.vertices[:, 2]], label="z")
views.add_class("hwks-test-linked")
views
'''


def _brightness_by_ring(px: np.ndarray, bins: int = 6):
    """Mean grey level of the drawn disc in rings from its centre to its rim, and the centre
    and radius found from the pixels (drawn: not the white background)."""
    grey = px.astype(np.float64).mean(axis=2)
    drawn = np.abs(px.astype(np.int16) - 255).max(axis=2) > 12
    ys, xs = np.nonzero(drawn)
    cy, cx = ys.mean(), xs.mean()
    radius = np.sqrt(drawn.sum() / np.pi)
    r = np.hypot(*np.indices(grey.shape) - np.array([cy, cx])[:, None, None]) / radius
    edges = np.linspace(0.0, 0.95, bins + 1)
    means = [float(grey[drawn & (r >= a) & (r < b)].mean()) for a, b in zip(edges, edges[1:])]
    return means, (cx, cy), radius, grey, drawn


def _project(point, camera, fov_deg, width, height):
    """Pixel of a world point for a camera on the +z axis looking at the origin (y up)."""
    x, y, z = np.asarray(point, dtype=float)
    depth = camera[2] - z
    f = 1.0 / np.tan(np.radians(fov_deg) / 2)
    ndc_x, ndc_y = f * x / depth * (height / width), f * y / depth
    return (ndc_x + 1) / 2 * width, (1 - ndc_y) / 2 * height


@pytest.mark.timeout(600)
def test_headlight_picking_and_linked_cameras(lab, browser, screenshots):
    """A lit sphere darkens from centre to rim and stays lit from the eye after a turn; a
    double-click on a known vertex reports it; the screenshot button saves the canvas's
    pixels; turning one linked view turns the other."""
    import nbformat
    from hwks_lab.mesh.shapes import icosphere

    nb = nbformat.v4.new_notebook()
    nb.metadata = {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}}
    nb.cells = [nbformat.v4.new_code_cell(c) for c in (VIEWER_NOTEBOOK, BOWL_CELL, LINKED_CELL)]
    nbformat.write(nb, lab["served"] / "notebooks" / "viewer_checks.ipynb")
    page = open_notebook(browser, lab, "viewer_checks.ipynb")
    try:
        run_all(page, timeout_s=120)
        assert error_outputs(page) == []
        setup = json.loads(page.locator(".jp-OutputArea-output pre").first.inner_text())
        sphere_view = page.locator(".hwks-test-sphere")
        canvas = sphere_view.locator("canvas").first
        took, px, _ = wait_drawn(canvas)
        assert took is not None, "the sphere was not drawn"
        Image.fromarray(px).save(screenshots / "headlight_sphere.png")
        # 1. shading: brightness falls from the centre of the disc to its rim (Lambert,
        #    light at the eye), by a factor that flat ambient/hemisphere light cannot give
        means, (cx, cy), radius, _, _ = _brightness_by_ring(px)
        print(f"\nsphere brightness, centre to rim: {', '.join(f'{m:.0f}' for m in means)}")
        assert all(a > b for a, b in zip(means, means[1:])), f"not darker towards the rim: {means}"
        assert means[0] > 1.8 * means[-1], f"centre/rim brightness {means[0]:.0f}/{means[-1]:.0f}"
        # back faces differ from front faces: the inside of a grey bowl is tinted warm,
        # the outside of the grey sphere is not
        took, bowl_px, _ = wait_drawn(page.locator(".hwks-test-bowl canvas").first)
        assert took is not None, "the bowl was not drawn"
        Image.fromarray(bowl_px).save(screenshots / "headlight_bowl_inside.png")

        def warmth(p):
            d = np.abs(p.astype(np.int16) - 255).max(axis=2) > 12
            return float(p[d][:, 0].astype(float).mean() - p[d][:, 2].astype(float).mean())
        print(f"red - blue: sphere outside {warmth(px):.1f}, bowl inside {warmth(bowl_px):.1f}")
        assert abs(warmth(px)) < 3 and warmth(bowl_px) > 8, "back faces look like front faces"
        # 2. picking: double-click where a known vertex is drawn
        sphere = icosphere(4)
        target = int(np.argmin(np.linalg.norm(sphere.vertices - [0.35, 0.25, 0.9], axis=1)))
        box = canvas.bounding_box()
        world = sphere.vertices[target] - np.asarray(setup["center"])
        u, v = _project(world, setup["camera"], setup["fov"], box["width"], box["height"])
        page.mouse.dblclick(box["x"] + u, box["y"] + v)
        info = sphere_view.locator(".hwks-picked")
        info.wait_for(timeout=20_000)
        assert int(info.get_attribute("data-vertex")) == target, \
            f"clicked vertex {target}, the viewer reports {info.inner_text()}"
        # 3. the screenshot button saves what the canvas shows, next to the notebook
        folder = lab["served"] / "notebooks"
        before_files = set(folder.glob("*.png"))
        shown = canvas_pixels(canvas)
        sphere_view.locator("button.hwks-screenshot").click()
        for _ in range(100):
            new = set(folder.glob("*.png")) - before_files
            if new:
                break
            time.sleep(0.2)
        assert len(new) == 1, f"the screenshot button wrote {sorted(new)}"
        saved = np.asarray(Image.open(new.pop()).convert("RGB"))
        # the element screenshot can take one row or column more (sub-pixel bounds)
        assert np.abs(np.subtract(saved.shape, shown.shape)).max() <= 1, \
            f"screenshot {saved.shape}, canvas {shown.shape}"
        h, w = min(saved.shape[0], shown.shape[0]), min(saved.shape[1], shown.shape[1])
        gap = float(np.abs(saved[:h, :w].astype(np.int16) - shown[:h, :w]).mean())
        assert gap < 3.0 and drawn_fraction(saved) > 0.3, f"the screenshot differs ({gap:.1f})"
        # 4. the light follows the camera: after a turn the brightest spot is still central
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] / 2 + 150, box["y"] + box["height"] / 2 + 60,
                        steps=10)
        page.mouse.up()
        time.sleep(1.0)
        px = canvas_pixels(canvas)
        Image.fromarray(px).save(screenshots / "headlight_sphere_turned.png")
        means, (cx, cy), radius, grey, drawn = _brightness_by_ring(px)
        bright = drawn & (grey >= np.percentile(grey[drawn], 97))
        by, bx = np.nonzero(bright)
        off = np.hypot(bx.mean() - cx, by.mean() - cy) / radius
        assert off < 0.15, f"the brightest spot moved {off:.2f} radii off centre after a turn"
        # 5. linked cameras: drag the first view; the second turns to the same picture
        linked = page.locator(".hwks-test-linked canvas")
        first, second = linked.nth(0), linked.nth(1)
        for c in (first, second):
            assert wait_drawn(c)[0] is not None, "a linked view stayed blank"
        before = canvas_pixels(second)
        np.testing.assert_array_less(np.abs(canvas_pixels(first).astype(np.int16) - before).mean(), 2.0)
        first.scroll_into_view_if_needed()
        b1 = first.bounding_box()
        page.mouse.move(b1["x"] + b1["width"] / 2, b1["y"] + b1["height"] / 2)
        page.mouse.down()
        page.mouse.move(b1["x"] + b1["width"] / 2 + 110, b1["y"] + b1["height"] / 2 - 70, steps=10)
        page.mouse.up()
        took, after = wait_changed(second, before, timeout_s=10)
        Image.fromarray(np.hstack([canvas_pixels(first), after])).save(screenshots / "linked_turned.png")
        assert took is not None, "turning the first linked view did not turn the second"
        time.sleep(0.5)
        gap = float(np.abs(canvas_pixels(first).astype(np.int16) - canvas_pixels(second)).mean())
        assert gap < 2.0, f"the linked views show different poses (mean pixel gap {gap:.1f})"
        assert widget_errors(page) == []
    finally:
        page.close()
