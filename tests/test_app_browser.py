"""`sq2img app` in a real headless browser: Debian's chromium driven by selenium through chromium-driver.

One app process (the tiny offline pipeline) serves the module: the page loads the scene, moves an
object, renders, and shows the new image; the file routes serve the output folder and nothing else.
"""

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BROWSER = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
DRIVER = shutil.which("chromedriver")
pytest.importorskip("gradio", reason="the app extra is not installed (pip install -e '.[app]')")
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")
if not (BROWSER and DRIVER):
    pytest.skip("no chromium and chromedriver (apt-get install chromium chromium-driver)", allow_module_level=True)

from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

SERVER_LOG = []  # the app's output, shown when a page wait times out


class _Wait(WebDriverWait):
    """WebDriverWait whose timeout says the page's status and the app's last output lines."""

    def until(self, method, message=""):
        from selenium.common.exceptions import TimeoutException

        try:
            return super().until(method, message)
        except TimeoutException:
            log = SERVER_LOG[-1].read_text()[-3000:] if SERVER_LOG else ""
            raise AssertionError(f"page status {_status(self._driver)!r}; app output:\n{log}") from None


def _free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _get(url):
    """``(status, body)`` of a GET."""
    try:
        with urllib.request.urlopen(url, timeout=30) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as error:
        return error.code, b""


@pytest.fixture(scope="module")
def server(tiny_pipeline_dir, tmp_path_factory):
    """``(url, scenes folder, output folder, outside file)`` of an app process on a free localhost port."""
    root = tmp_path_factory.mktemp("app")
    scenes, out = root / "scenes", root / "out"
    scenes.mkdir()
    shutil.copy(ROOT / "examples" / "corner.sq.json", scenes)
    secret = root / "secret.txt"
    secret.write_text("not for the page")
    port = _free_port()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    command = [sys.executable, "-m", "sq2img", "app", str(scenes / "corner.sq.json"), "-o", str(out)]
    command += ["--port", str(port), "--quiet", "--model", str(tiny_pipeline_dir / "model")]
    command += ["--controlnet", str(tiny_pipeline_dir / "controlnet")]
    log = (root / "app.log").open("w")
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=root)
    url = f"http://127.0.0.1:{port}/"
    try:
        deadline = time.monotonic() + 180
        while True:
            assert process.poll() is None, (root / "app.log").read_text()
            try:
                if _get(url)[0] == 200:
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, "the app did not start in 180 s"
            time.sleep(0.5)
        SERVER_LOG.append(root / "app.log")
        yield url, scenes, out, secret
    finally:
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
        log.close()


@pytest.fixture(scope="module")
def browser():
    options = webdriver.ChromeOptions()
    options.binary_location = BROWSER
    for argument in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,1700"):
        options.add_argument(argument)
    options.add_argument("--use-angle=swiftshader")  # WebGL without a GPU, for the 3D view
    options.add_argument("--enable-unsafe-swiftshader")
    driver = webdriver.Chrome(service=webdriver.ChromeService(DRIVER), options=options)
    yield driver
    driver.quit()


def _status(driver):
    return driver.find_element(By.CSS_SELECTOR, "#status textarea, #status input").get_attribute("value") or ""


def _type(driver, element_id, text, enter=False):
    field = driver.find_element(By.CSS_SELECTOR, f"#{element_id} input, #{element_id} textarea")
    field.clear()
    field.send_keys(text + (Keys.ENTER if enter else ""))


def test_load_move_and_render_in_the_browser(server, browser, tmp_path):
    url, *_ = server
    wait = _Wait(browser, 120)
    browser.get(url)
    wait.until(lambda d: _status(d).startswith("loaded corner.sq.json"))
    _type(browser, "size", "64x64", enter=True)
    wait.until(lambda d: _status(d) == "camera orbit")
    browser.find_element(By.CSS_SELECTOR, "#preview img").click()  # the centre: an object or the background
    wait.until(lambda d: _status(d).startswith(("picked ", "background")))
    picker = browser.find_element(By.CSS_SELECTOR, "#object input")
    picker.click()
    picker.send_keys(Keys.CONTROL, "a")
    picker.send_keys("plant", Keys.ENTER)
    wait.until(lambda d: _status(d) == "picked plant")
    _type(browser, "x", "0.6")
    browser.find_element(By.ID, "move").click()
    wait.until(lambda d: _status(d).startswith("move plant to 0.6 "))
    assert "move plant to 0.6" in browser.find_element(By.ID, "script").text
    images = len(browser.find_elements(By.CSS_SELECTOR, "#gallery img"))
    _type(browser, "steps", "2")
    browser.find_element(By.ID, "render").click()
    wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#gallery img")) > images or "error" in _status(d))
    assert _status(browser).startswith("rendered 1 image (seed "), _status(browser)
    browser.save_screenshot(str(tmp_path / "app.png"))
    assert (tmp_path / "app.png").stat().st_size > 0


def test_bad_input_in_the_page_is_one_line_and_keeps_the_scene(server, browser):
    wait = _Wait(browser, 60)
    script = browser.find_element(By.ID, "script").text
    _type(browser, "new_id", "bad id")
    browser.find_element(By.ID, "copy").click()
    wait.until(lambda d: _status(d).startswith("error: new object id 'bad id'"))
    _type(browser, "size", "9000x9000", enter=True)
    wait.until(lambda d: _status(d).startswith("error: image size 9000x9000"))
    assert browser.find_element(By.ID, "script").text == script


def test_only_the_output_folder_is_served(server, browser):
    url, scenes, out, secret = server
    served = [p for p in out.rglob("*") if p.is_file() and p.suffix in (".glb", ".png", ".sqe")]
    assert served, "the page wrote nothing into the output folder"
    assert _get(url + "gradio_api/file=" + urllib.parse.quote(str(served[0])))[0] == 200
    for path in (secret, scenes / "corner.sq.json", Path("/etc/passwd"), ROOT / "pyproject.toml"):
        status, body = _get(url + "gradio_api/file=" + urllib.parse.quote(str(path)))
        assert status in (403, 404) and b"not for the page" not in body, path
    # uploads land inside the output folder
    boundary = "sq2imgboundary"
    body = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="files"; filename="up.sq.json"\r\n'
        f"Content-Type: application/json\r\n\r\n{{}}\r\n--{boundary}--\r\n"
    ).encode()
    request = urllib.request.Request(
        url + "gradio_api/upload", data=body, headers={"Content-Type": f"multipart/form-data; boundary={boundary}"}
    )
    with urllib.request.urlopen(request, timeout=30) as response:
        (uploaded,) = __import__("json").loads(response.read())
    assert Path(uploaded).resolve().is_relative_to(out.resolve())
    # nothing was written beside it: the app's working folder and the scene folder are as they were
    assert {p.name for p in secret.parent.iterdir()} == {"scenes", "out", "secret.txt", "app.log"}
    assert [p.name for p in scenes.iterdir()] == ["corner.sq.json"]


def test_an_uploaded_point_cloud_is_decomposed_in_the_page(server, browser, tmp_path):
    import numpy as np

    rng = np.random.default_rng(1)
    half = np.array([0.5, 0.3, 0.2])
    points = rng.uniform(-1, 1, size=(2000, 3)) * half
    axis = rng.integers(0, 3, size=len(points))
    points[np.arange(len(points)), axis] = np.where(rng.uniform(size=len(points)) < 0.5, -1, 1) * half[axis]
    np.save(tmp_path / "crate.npy", points)
    _type(browser, "size", "64x64", enter=True)
    _Wait(browser, 60).until(lambda d: _status(d) == "camera orbit")
    browser.find_element(By.CSS_SELECTOR, "#upload input[type=file]").send_keys(str(tmp_path / "crate.npy"))
    _Wait(browser, 120).until(lambda d: _status(d) != "camera orbit")
    assert _status(browser).startswith("loaded crate.sq.json: 1 objects"), _status(browser)
    assert "# sq2img app: edits of crate.sq.json" in browser.find_element(By.ID, "script").text
