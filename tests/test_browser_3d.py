"""The rotatable 3D view, checked in a real browser.

Starts ``jupyter lab`` on 127.0.0.1 (a free port, a random token, temporary
Jupyter config, data and runtime folders) on a temporary notebook that calls
``lmnet_lib.course.plotting.show_3d``, drives a headless Chromium (Debian's
``chromium`` and ``chromium-driver``, through selenium) to run the cell, and
checks from screenshots that the trame view is there and shows the cloud
(many saturated, viridis-coloured pixels, where a blank canvas, a loading
screen or the static fallback would have none or none in an iframe), that the
cell wrote nothing to stderr, and that a mouse drag turns the cloud. The
server and the browser are always stopped. The screenshots stay in the test's
``tmp_path`` (``jupyterlab_show_3d.png``, ``jupyterlab_show_3d_turned.png``).

Skipped, with the reason, where there is no Chromium, chromedriver, selenium
or ``trame-pyvista[jupyter]``; with ``LMNET_REQUIRE_BROWSER=1`` (CI sets it)
those are failures instead. Deselect it with ``-m "not browser"``. Two quick
tests without a browser check which figure ``show_3d`` picks where.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

BROWSER_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
DRIVER_NAMES = ("chromedriver",)
SERVER_START_S = 60
CELL_OUTPUT_S = 90
TURN_S = 20
# A turned view: the cloud's pixels overlap those before the drag by less than this (intersection / union).
TURNED_OVERLAP = 0.8
VIEW_W, VIEW_H = 1280, 900

# One code cell: the course's way of getting a cloud, then the 3D helper.
CELL = """\
from lmnet_lib.synthetic.shapes import make_shape
from lmnet_lib.geometry import sample_surface
from lmnet_lib.course.plotting import show_3d

shape = make_shape("chair", seed=0)
points = sample_surface(shape.mesh, 2048, seed=0)
show_3d(points, title="chair")
"""


def _need(condition: bool, reason: str) -> None:
    """Skip (a student's machine) or fail (CI, LMNET_REQUIRE_BROWSER=1) when something is missing."""
    if condition:
        return
    if os.environ.get("LMNET_REQUIRE_BROWSER", "").strip() not in ("", "0"):
        pytest.fail(f"LMNET_REQUIRE_BROWSER is set but {reason}")
    pytest.skip(reason)


def _which(names) -> str | None:
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    return None


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _write_notebook(path: Path) -> None:
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(CELL)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)


def _server_env(root: Path) -> dict[str, str]:
    env = dict(os.environ)
    # CI forces the static figure for nbval; this server is the one place that must not.
    env.pop("LMNET_STATIC_3D", None)
    for name, sub in (
        ("JUPYTER_CONFIG_DIR", "config"),
        ("JUPYTER_DATA_DIR", "data"),
        ("JUPYTER_RUNTIME_DIR", "runtime"),
        ("IPYTHONDIR", "ipython"),
    ):
        folder = root / sub
        folder.mkdir(parents=True, exist_ok=True)
        env[name] = str(folder)
    env["JUPYTER_PLATFORM_DIRS"] = "1"
    # Lab user settings and workspaces of its own: no restored layout, no news prompt over the view.
    settings = root / "lab-settings"
    notification = settings / "@jupyterlab" / "apputils-extension" / "notification.jupyterlab-settings"
    notification.parent.mkdir(parents=True, exist_ok=True)
    notification.write_text(json.dumps({"fetchNews": "false", "checkForUpdates": False}))
    env["JUPYTERLAB_SETTINGS_DIR"] = str(settings)
    env["JUPYTERLAB_WORKSPACES_DIR"] = str(root / "lab-workspaces")
    env.pop("JPY_SESSION_NAME", None)
    return env


def _wait_for_server(url: str, proc: subprocess.Popen, log: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"jupyter lab exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                json.load(response)
                return
        except (urllib.error.URLError, OSError, ValueError):
            time.sleep(0.5)
    pytest.fail(f"jupyter lab did not answer on {url} within {timeout:.0f} s:\n{log.read_text()[-3000:]}")


def _stop_server(proc: subprocess.Popen, api: str, token: str) -> None:
    """Ask the server to shut down (it shuts its kernels down), then end whatever is left of it.

    The kernel runs in a session of its own (jupyter_client starts it so); it
    also exits by itself when its parent, the server, is gone.
    """
    if proc.poll() is None:
        request = urllib.request.Request(f"{api}/shutdown", method="POST", headers={"Authorization": f"token {token}"})
        try:
            urllib.request.urlopen(request, timeout=5).close()
        except (urllib.error.URLError, OSError):
            pass
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            pass
    for sig in (signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10)


@pytest.fixture
def browser_paths():
    """(Chromium, chromedriver) once everything the test needs is there; skip (or fail in CI) otherwise."""
    from lmnet_lib.course.plotting import interactive_backend_available

    browser, driver_path = _which(BROWSER_NAMES), _which(DRIVER_NAMES)
    _need(browser is not None, "no Chromium found (Debian: apt-get install chromium chromium-driver)")
    _need(driver_path is not None, "no chromedriver found (Debian: apt-get install chromium-driver)")
    _need(
        importlib.util.find_spec("selenium") is not None, "selenium is not installed (pip install -r environment.txt)"
    )
    _need(
        interactive_backend_available(),
        'pyvista\'s notebook backend is not installed (pip install "trame-pyvista[jupyter]")',
    )
    return browser, driver_path


@pytest.fixture
def jupyter_lab(browser_paths, tmp_path):
    """(base URL, token, notebook name) of a JupyterLab serving a temporary notebook."""
    work = tmp_path / "notebooks"
    work.mkdir()
    _write_notebook(work / "show_3d.ipynb")
    port, token = _free_port(), secrets.token_hex(16)
    log = tmp_path / "jupyter_lab.log"
    jupyter = Path(sys.executable).with_name("jupyter")
    command = [
        str(jupyter) if jupyter.exists() else "jupyter",
        "lab",
        "--no-browser",
        "--ip",
        "127.0.0.1",
        "--port",
        str(port),
        "--port-retries",
        "0",
        f"--ServerApp.token={token}",
        f"--ServerApp.root_dir={work}",
        "--allow-root",
        "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
        "--LabApp.news_url=None",
        "--ServerApp.shutdown_no_activity_timeout=600",
    ]
    with open(log, "wb") as log_file:
        proc = subprocess.Popen(
            command,
            cwd=work,
            env=_server_env(tmp_path / "jupyter"),
            stdout=log_file,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_for_server(f"{base}/api/status?token={token}", proc, log, SERVER_START_S)
        yield base, token, "show_3d.ipynb"
    finally:
        _stop_server(proc, f"{base}/api", token)


@pytest.fixture
def chromium(browser_paths, tmp_path):
    """A headless Chromium driven by selenium through the system chromedriver."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    browser, driver_path = browser_paths
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--no-default-browser-check",
        f"--window-size={VIEW_W},{VIEW_H}",
        "--force-device-scale-factor=1",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
    ):
        options.add_argument(flag)
    service = Service(executable_path=driver_path, log_output=str(tmp_path / "chromedriver.log"))
    driver = webdriver.Chrome(service=service, options=options)
    try:
        driver.set_page_load_timeout(60)
        yield driver
    finally:
        driver.quit()


VIEW_READY_JS = """
const big = (e) => { const r = e.getBoundingClientRect(); return r.width >= 300 && r.height >= 300; };
const img = [...document.querySelectorAll('img')].some((i) => i.naturalWidth > 0 && big(i));
const canvas = [...document.querySelectorAll('canvas')].some((c) => c.width > 0 && big(c)
    && c.getBoundingClientRect().left >= 0);
return img || canvas;
"""
MIN_CLOUD_PIXELS = 3000


def _crop_to(driver, element, path: Path) -> np.ndarray:
    """Screenshot the page to ``path``; the RGB pixels inside ``element``."""
    from PIL import Image

    driver.save_screenshot(str(path))
    rect = driver.execute_script(
        "const r = arguments[0].getBoundingClientRect();return [r.left, r.top, r.right, r.bottom];", element
    )
    image = np.asarray(Image.open(path).convert("RGB"))
    left, top, right, bottom = (max(int(round(v)), 0) for v in rect)
    return image[top:bottom, left:right]


def _cloud_mask(rgb: np.ndarray) -> np.ndarray:
    """Pixels with a clear hue: the viridis-coloured cloud (the background, text and icons are grey)."""
    rgb = rgb.astype(np.int16)
    return (rgb.max(axis=-1) - rgb.min(axis=-1)) > 60


def _cloud_pixels(rgb: np.ndarray) -> int:
    return int(_cloud_mask(rgb).sum())


def _background_fraction(rgb: np.ndarray) -> float:
    """Share of the most common colour."""
    _, counts = np.unique(rgb.reshape(-1, 3), axis=0, return_counts=True)
    return float(counts.max() / counts.sum())


KERNEL_IDLE_JS = """
const s = document.querySelector('.jp-Notebook-ExecutionIndicator');
return s !== null && s.getAttribute('data-status') === 'idle';
"""
# A modal JupyterLab dialog (e.g. "Select Kernel", which a fresh install can show
# even for a notebook with a kernelspec): press its default button, return its text.
ACCEPT_DIALOG_JS = """
const d = document.querySelector('.jp-Dialog');
if (!d) return null;
const button = d.querySelector('.jp-Dialog-button.jp-mod-accept') || d.querySelector('.jp-Dialog-button');
if (button) button.click();
return d.innerText;
"""
# The first cell's prompt: "[ ]:" until it runs, then "[*]:" and "[1]:".
FIRST_PROMPT_JS = "const p = document.querySelector('.jp-CodeCell .jp-InputPrompt'); return p ? p.innerText : '';"


def run_first_cell(driver, remaining) -> None:
    """Click into the first code cell and press Shift+Enter, until the cell runs.

    Right after the page loads the kernel can show as idle before the notebook
    is connected to it, and a Shift+Enter then only moves to the next cell; so
    press it again (on the first cell) until the prompt shows it ran.
    """
    from selenium.common.exceptions import (
        ElementClickInterceptedException,
        StaleElementReferenceException,
        TimeoutException,
    )
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    while True:
        driver.execute_script(ACCEPT_DIALOG_JS)
        WebDriverWait(driver, remaining()).until(lambda d: d.execute_script(KERNEL_IDLE_JS))
        try:
            editor = WebDriverWait(driver, remaining()).until(
                EC.element_to_be_clickable((By.CSS_SELECTOR, ".jp-CodeCell .cm-content"))
            )
            editor.click()
            editor.send_keys(Keys.SHIFT, Keys.ENTER)
        except (StaleElementReferenceException, ElementClickInterceptedException):
            if remaining() <= 1.0:
                raise
            time.sleep(0.5)
            continue  # the notebook re-rendered under us, or a dialog came up: again
        try:
            WebDriverWait(driver, min(10.0, remaining())).until(
                lambda d: any(ch in d.execute_script(FIRST_PROMPT_JS) for ch in "*0123456789")
            )
            return
        except TimeoutException:
            if remaining() <= 1.0:
                raise


def test_show_3d_picks_static_outside_jupyterlab(monkeypatch):
    """nbval, nbclient and scripts start kernels without JPY_SESSION_NAME: the static figure, as stored."""
    import matplotlib.figure
    import matplotlib.pyplot as plt

    from lmnet_lib.course import plotting

    monkeypatch.delenv("JPY_SESSION_NAME", raising=False)
    monkeypatch.delenv("LMNET_STATIC_3D", raising=False)
    assert not plotting.interactive_3d_default()
    points = np.random.default_rng(0).uniform(-0.5, 0.5, size=(64, 3))
    fig = plotting.show_3d(points, title="cloud")
    try:
        assert isinstance(fig, matplotlib.figure.Figure) and len(fig.axes) == 2
    finally:
        plt.close(fig)

    # A JupyterLab kernel: rotatable when the backend is installed, unless LMNET_STATIC_3D says no.
    monkeypatch.setenv("JPY_SESSION_NAME", "/tmp/notebook.ipynb")
    monkeypatch.setitem(sys.modules, "ipykernel", sys.modules.get("ipykernel") or type(sys)("ipykernel"))
    assert plotting.interactive_3d_default() == plotting.interactive_backend_available()
    for value in ("1", "true", "yes"):
        monkeypatch.setenv("LMNET_STATIC_3D", value)
        assert not plotting.interactive_3d_default()
    monkeypatch.setenv("LMNET_STATIC_3D", "0")
    assert plotting.interactive_3d_default() == plotting.interactive_backend_available()


def test_without_vtk_wasm_blocks_only_inside():
    """The VTK.wasm module is unimportable while pyvista's server starts, and untouched afterwards."""
    from lmnet_lib.course.plotting import _without_vtk_wasm

    name = "trame.widgets.vtklocal"
    had = name in sys.modules
    with _without_vtk_wasm():
        if not had:
            assert sys.modules[name] is None
            with pytest.raises(ImportError):
                __import__(name)
    assert (name in sys.modules) == had


@pytest.mark.slow
@pytest.mark.browser
def test_show_3d_rotatable_in_jupyterlab(chromium, jupyter_lab, tmp_path):
    """JupyterLab runs the cell; its output is pyvista's trame view of the cloud, and a drag turns it."""
    from PIL import Image
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    base, token, name = jupyter_lab
    driver = chromium
    started = time.monotonic()

    def remaining() -> float:
        return max(1.0, CELL_OUTPUT_S - (time.monotonic() - started))

    screenshot = tmp_path / "jupyterlab_show_3d.png"
    turned = tmp_path / "jupyterlab_show_3d_turned.png"
    try:
        driver.get(f"{base}/lab/tree/{name}?token={token}&reset")
        run_first_cell(driver, remaining)
        frame = WebDriverWait(driver, remaining()).until(
            EC.presence_of_element_located((By.CSS_SELECTOR, ".jp-CodeCell .jp-OutputArea-output iframe"))
        )
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", frame)

        def view_drawn(d):
            # Inside the iframe: the trame app is up when its VTK view (an image
            # streamed from the kernel, or a vtk.js canvas) is laid out.
            d.switch_to.frame(frame)
            try:
                ready = d.execute_script(VIEW_READY_JS)
            finally:
                d.switch_to.default_content()
            if not ready:
                return False
            crop = _crop_to(d, frame, screenshot)
            return [crop] if crop.size and _cloud_pixels(crop) > MIN_CLOUD_PIXELS else False

        (crop,) = WebDriverWait(driver, remaining(), poll_frequency=1.0).until(view_drawn)
        Image.fromarray(crop).save(tmp_path / "show_3d_view.png")

        output_text = driver.execute_script("return document.querySelector('.jp-CodeCell .jp-OutputArea').innerText;")
        stderr = driver.find_elements(
            By.CSS_SELECTOR, ".jp-CodeCell .jp-OutputArea-output[data-mime-type='application/vnd.jupyter.stderr']"
        )
        assert not stderr, f"the 3D cell wrote to stderr:\n{output_text[:2000]}"
        assert "Figure size" not in output_text, "show_3d drew the static figure, not the rotatable view"
        height, width = crop.shape[:2]
        assert width >= 300 and height >= 300, f"the 3D view is only {width}x{height} px"
        colours = len(np.unique(crop.reshape(-1, 3), axis=0))
        assert colours > 200, f"the 3D view has only {colours} distinct colours (blank?)"
        background = _background_fraction(crop)
        assert background < 0.99, f"the 3D view is {background:.1%} one colour (blank?)"

        # Rotatable: a drag across the view turns the cloud. A drag is many small
        # moves (one jump is not taken as a rotation); "turned" is judged from
        # where the cloud's pixels are, not from any change (image quality alone
        # changes while the view settles).
        drag = ActionChains(driver, duration=50).move_to_element(frame).click_and_hold()
        for _ in range(8):
            drag = drag.move_by_offset(20, 5).pause(0.05)
        drag.release().perform()
        before = _cloud_mask(crop)

        def view_turned(d):
            now = _crop_to(d, frame, turned)
            if now.shape != crop.shape or _cloud_pixels(now) <= MIN_CLOUD_PIXELS:
                return False
            after = _cloud_mask(now)
            overlap = (before & after).sum() / max((before | after).sum(), 1)
            return overlap < TURNED_OVERLAP

        WebDriverWait(driver, TURN_S, poll_frequency=1.0).until(view_turned)
    finally:
        if not screenshot.exists():
            driver.save_screenshot(str(screenshot))
        print(f"screenshots: {screenshot}, {turned}")
