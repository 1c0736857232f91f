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
SERVER_OUT = []  # the app's output folder
STATUSES = ("scene_status", "view_status", "edit_status", "render_status")


class _Wait(WebDriverWait):
    """WebDriverWait whose timeout says the page's status and the app's last output lines."""

    def until(self, method, message=""):
        from selenium.common.exceptions import TimeoutException

        try:
            return super().until(method, message)
        except TimeoutException:
            log = SERVER_LOG[-1].read_text()[-3000:] if SERVER_LOG else ""
            statuses = {name: _status(self._driver, name) for name in STATUSES}
            raise AssertionError(f"page statuses {statuses!r}; app output:\n{log}") from None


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
        SERVER_OUT.append(out)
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
    for argument in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,900"):
        options.add_argument(argument)
    options.add_argument("--use-angle=swiftshader")  # WebGL without a GPU, for the 3D view
    options.add_argument("--enable-unsafe-swiftshader")
    driver = webdriver.Chrome(service=webdriver.ChromeService(DRIVER), options=options)
    yield driver
    driver.quit()


def _status(driver, which):
    """The text of one panel's status line (``scene_status``, ``view_status``, ``edit_status``, ``render_status``)."""
    found = driver.find_elements(By.CSS_SELECTOR, f"#{which} textarea, #{which} input")
    return (found[0].get_attribute("value") or "") if found else ""


def _tab(driver, name):
    """Show the controls' tab ``name`` (Edit, Scene, Camera, Script)."""
    for button in driver.find_elements(By.CSS_SELECTOR, "button[role=tab]"):
        if button.text.strip() == name:
            button.click()
            return
    raise AssertionError(f"no tab {name!r}")


def _click(driver, element_id):
    """Click a button as a user does, even under a toast (Gradio's warnings stay 10 s)."""
    driver.execute_script("document.getElementById(arguments[0]).click()", element_id)


def _in_view(driver, element_id):
    """Whether the element is wholly inside the browser window as it is scrolled now."""
    script = (
        "const r = document.getElementById(arguments[0]).getBoundingClientRect();"
        "return r.width > 0 && r.top >= 0 && r.left >= 0 && r.bottom <= innerHeight && r.right <= innerWidth;"
    )
    return driver.execute_script(script, element_id)


def _type(driver, element_id, text, enter=False):
    field = driver.find_element(By.CSS_SELECTOR, f"#{element_id} input, #{element_id} textarea")
    field.clear()
    field.send_keys(text + (Keys.ENTER if enter else ""))


def _type_settled(driver, element_id, text):
    """Type into a field until it keeps the text: an event still running (a pick fills x, y, z) may
    overwrite what was typed first, as it would for a person typing fast."""
    for _ in range(20):
        _type(driver, element_id, text)
        time.sleep(0.5)
        if _value(driver, element_id) == text:
            return
    raise AssertionError(f"#{element_id} did not keep {text!r}")


def test_load_move_and_render_in_the_browser(server, browser, tmp_path):
    url, *_ = server
    wait = _Wait(browser, 120)
    browser.get(url)
    wait.until(lambda d: _status(d, "edit_status").startswith("loaded corner.sq.json"))  # the tab shown
    _tab(browser, "Camera")
    _type(browser, "size", "64x64", enter=True)
    wait.until(lambda d: _status(d, "view_status") == "camera front")  # the scene's first camera, as the CLI
    assert _value(browser, "prompt").startswith("the corner of a bright")  # the scene's prompt and seed
    _settings(browser, True)
    assert float(_value(browser, "seed")) == 42 and not _checked(browser, "random_seed")
    _settings(browser, False)
    wait.until(lambda d: not d.find_element(By.CSS_SELECTOR, "#azimuth input[type=range]").is_enabled())
    _tab(browser, "Edit")
    browser.find_element(By.CSS_SELECTOR, "#preview img").click()  # the centre: an object or the background
    wait.until(lambda d: _status(d, "edit_status").startswith(("picked ", "background")))
    picker = browser.find_element(By.CSS_SELECTOR, "#object input")
    picker.click()
    picker.send_keys(Keys.CONTROL, "a")
    picker.send_keys("plant", Keys.ENTER)
    wait.until(lambda d: _status(d, "edit_status") == "picked plant")
    _type_settled(browser, "x", "0.6")
    browser.find_element(By.ID, "move").click()
    wait.until(lambda d: _status(d, "edit_status").startswith("move plant to 0.6 "))
    _tab(browser, "Script")
    assert "move plant to 0.6" in browser.find_element(By.ID, "script").text
    _tab(browser, "Edit")
    images = len(browser.find_elements(By.CSS_SELECTOR, "#gallery img"))
    _settings(browser, True)
    _type(browser, "steps", "2")
    _settings(browser, False)
    browser.find_element(By.ID, "render").click()
    wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#gallery img")) > images)
    wait.until(lambda d: _status(d, "render_status").startswith("rendered 1 image (seed "))
    browser.save_screenshot(str(tmp_path / "app.png"))
    assert (tmp_path / "app.png").stat().st_size > 0


def _settings(driver, open_):
    """Open or close the render settings accordion."""
    opened = driver.find_element(By.CSS_SELECTOR, "#steps input").is_displayed() if _exists(driver, "steps") else False
    if opened != open_:
        toggle = driver.find_element(By.CSS_SELECTOR, "#settings > button, #settings .label-wrap")
        driver.execute_script("arguments[0].click()", toggle)  # not through a toast over it
        _Wait(driver, 10).until(lambda d: d.find_element(By.CSS_SELECTOR, "#steps input").is_displayed() == open_)


def _value(driver, element_id):
    return driver.find_element(By.CSS_SELECTOR, f"#{element_id} input, #{element_id} textarea").get_attribute("value")


def _checked(driver, element_id):
    return driver.find_element(By.CSS_SELECTOR, f"#{element_id} input[type=checkbox]").is_selected()


def _exists(driver, element_id):
    return bool(driver.find_elements(By.CSS_SELECTOR, f"#{element_id} input"))


def test_preview_edit_buttons_and_a_render_error_fit_one_screen(server, browser):
    """At 1400x900, unscrolled: the preview, the edit buttons, Render and Render's error line are all in view."""
    wait = _Wait(browser, 60)
    _settings(browser, True)
    depth = browser.find_element(By.XPATH, "//*[@id='conditions']//label[normalize-space()='depth']//input")
    if depth.is_selected():
        depth.click()
    _settings(browser, False)
    _tab(browser, "Edit")
    browser.execute_script("window.scrollTo(0, 0)")
    browser.execute_script("document.getElementById('render').click()")  # a user's click: no scrolling
    wait.until(lambda d: _status(d, "render_status").startswith("error: choose at least one condition"))
    assert browser.execute_script("return window.scrollY") == 0
    for element_id in ("preview", "move", "rotate", "undo", "render", "render_status"):
        assert _in_view(browser, element_id), element_id
    _settings(browser, True)
    depth = browser.find_element(By.XPATH, "//*[@id='conditions']//label[normalize-space()='depth']//input")
    depth.click()
    _settings(browser, False)


def test_bad_input_in_the_page_is_one_line_and_keeps_the_scene(server, browser):
    wait = _Wait(browser, 60)
    _tab(browser, "Script")
    script = browser.find_element(By.ID, "script").text
    _tab(browser, "Edit")
    _type(browser, "new_id", "bad id")
    browser.find_element(By.ID, "copy").click()
    wait.until(lambda d: _status(d, "edit_status").startswith("error: new object id 'bad id'"))
    _tab(browser, "Camera")
    _type(browser, "size", "9000x9000", enter=True)
    wait.until(lambda d: _status(d, "view_status").startswith("error: image size 9000x9000"))
    _tab(browser, "Script")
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
    _tab(browser, "Camera")
    _type(browser, "size", "64x64", enter=True)
    _Wait(browser, 60).until(lambda d: _status(d, "view_status") == "camera front")  # corner's first camera
    _tab(browser, "Scene")
    before = _status(browser, "scene_status")
    browser.find_element(By.CSS_SELECTOR, "#upload input[type=file]").send_keys(str(tmp_path / "crate.npy"))
    _Wait(browser, 120).until(lambda d: _status(d, "scene_status") not in (before, ""))
    loaded = _status(browser, "scene_status")
    assert loaded.startswith("loaded crate.sq.json: 1 objects"), loaded
    assert loaded.endswith(
        "; one object: no labels, no floor plane found: not a room scan, choose segment to split it anyway"
    )
    assert not _value(browser, "example")  # the example list no longer names an example
    _tab(browser, "Camera")  # the decomposed scene's "auto" camera, as the CLI; orbit makes the sliders live
    wait = _Wait(browser, 60)
    assert _value(browser, "camera") == "auto"
    chooser = browser.find_element(By.CSS_SELECTOR, "#camera input")
    chooser.click()
    chooser.send_keys(Keys.CONTROL, "a")
    chooser.send_keys("orbit", Keys.ENTER)
    wait.until(lambda d: _status(d, "view_status") == "camera orbit")
    wait.until(lambda d: d.find_element(By.CSS_SELECTOR, "#azimuth input[type=range]").is_enabled())
    before = browser.find_element(By.CSS_SELECTOR, "#preview img").get_attribute("src")
    box = browser.find_element(By.CSS_SELECTOR, "#azimuth input[type=number]")
    box.clear()
    box.send_keys("10", Keys.ENTER)
    wait.until(lambda d: d.find_element(By.CSS_SELECTOR, "#preview img").get_attribute("src") != before)
    _tab(browser, "Script")
    assert "# sq2img app: edits of crate.sq.json" in browser.find_element(By.ID, "script").text


def test_progress_and_stop_then_another_render(server, browser):
    """A 100-step render says its step as it draws; Stop ends it within 5 s; the next render completes."""
    import re

    wait = _Wait(browser, 120)
    _type(browser, "prompt", "a crate")  # the uploaded cloud's scene has no prompt of its own
    _tab(browser, "Camera")
    _type(browser, "size", "128x128", enter=True)
    wait.until(lambda d: _status(d, "view_status") == "camera orbit")
    _settings(browser, True)
    _type(browser, "steps", "100")
    _settings(browser, False)
    _click(browser, "render")
    wait.until(lambda d: re.search(r"step \d+/100", _status(d, "render_status")))
    assert re.fullmatch(r"image 1/1, step \d+/100", _status(browser, "render_status"))
    files = {p for p in SERVER_OUT[-1].rglob("*.png")}
    _click(browser, "stop")
    stopped = time.monotonic()
    _Wait(browser, 5).until(lambda d: _status(d, "render_status").startswith("stopped"))
    assert time.monotonic() - stopped < 5
    assert not {p for p in SERVER_OUT[-1].rglob("*_seed*.png")} - files  # no partial image saved
    _tab(browser, "Camera")
    _type(browser, "size", "64x64", enter=True)
    _settings(browser, True)
    _type(browser, "steps", "2")
    _settings(browser, False)
    _click(browser, "render")
    wait.until(lambda d: _status(d, "render_status").startswith("rendered 1 image"))


def test_a_reload_keeps_the_edit_script_and_the_gallery(server, browser):
    wait = _Wait(browser, 120)
    _tab(browser, "Scene")
    browser.find_element(By.ID, "load").click()  # the upload cleared the example list: choose one first
    wait.until(lambda d: _status(d, "scene_status").startswith("error: choose an example scene in the list first"))
    chooser = browser.find_element(By.CSS_SELECTOR, "#example input")
    chooser.click()
    chooser.send_keys(Keys.CONTROL, "a")
    chooser.send_keys("corner.sq.json", Keys.ENTER)
    browser.find_element(By.ID, "load").click()
    wait.until(lambda d: _status(d, "scene_status").startswith("loaded corner.sq.json"))
    _tab(browser, "Edit")
    picker = browser.find_element(By.CSS_SELECTOR, "#object input")
    picker.click()
    picker.send_keys(Keys.CONTROL, "a")
    picker.send_keys("plant", Keys.ENTER)
    wait.until(lambda d: _status(d, "edit_status") == "picked plant")
    _type(browser, "x", "-0.2")
    browser.find_element(By.ID, "move").click()
    wait.until(lambda d: _status(d, "edit_status").startswith("move plant to -0.2 "))
    _tab(browser, "Script")
    script = browser.find_element(By.ID, "script").text
    images = len(browser.find_elements(By.CSS_SELECTOR, "#gallery img"))
    assert images >= 1 and "move plant to -0.2" in script
    browser.refresh()
    wait.until(lambda d: _status(d, "edit_status").startswith("restored corner.sq.json with 1 edits"))
    _tab(browser, "Script")
    wait.until(lambda d: d.find_element(By.ID, "script").text == script)
    wait.until(lambda d: len(d.find_elements(By.CSS_SELECTOR, "#gallery img")) == images)


def test_a_dropped_png_restores_its_seed_and_prompt(server, browser):
    from sq2img.record import read_record

    wait = _Wait(browser, 120)
    image = max(SERVER_OUT[-1].rglob("*_seed*.png"), key=lambda p: p.stat().st_mtime)
    record = read_record(image)
    _type(browser, "prompt", "something else")
    _settings(browser, True)
    _type(browser, "seed", "12345")
    _settings(browser, False)
    _tab(browser, "Scene")
    browser.find_element(By.CSS_SELECTOR, "#upload input[type=file]").send_keys(str(image))
    wait.until(lambda d: _status(d, "scene_status").startswith(f"restored {image.name}"))
    assert _value(browser, "prompt") == record.prompt
    _settings(browser, True)
    assert float(_value(browser, "seed")) == record.options["seed"]
    assert float(_value(browser, "steps")) == record.options["steps"]
    _settings(browser, False)
