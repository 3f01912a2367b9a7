"""The noise designer in a real Chromium: it loads with the service's own controls, its views
follow the controls, errors appear beside the control they name, its exports make the same
bytes as the page, its link restores the page, and a dropped OBJ renders."""

from __future__ import annotations

import base64
import io
import json
import os
import pathlib
import shlex
import subprocess
import sys

import httpx
import numpy as np
import pytest
from PIL import Image

from .conftest import start_server, stop_server

pytest.importorskip("selenium", reason="selenium is not installed (pip install -e '.[dev]')")
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

WAIT_S = 60  # CPU renders on a busy two-core machine


def wait(driver, condition, timeout=WAIT_S):
    return WebDriverWait(driver, timeout).until(lambda d: condition(d))


def serial(driver, view: str) -> int:
    return int(driver.execute_script(f"return document.body.dataset.{view}Serial || 0"))


def settled(driver, view: str, after: int) -> None:
    """Wait until `view` has answered a request begun after serial `after` and is idle."""

    def done(d):
        return serial(d, view) > after and d.execute_script(
            f"return window.designer.idle('{view}')"
        )

    wait(driver, done)


def open_page(driver, url: str) -> None:
    driver.get("about:blank")  # a fresh document even when only the hash differs
    driver.get(url)
    wait(driver, lambda d: d.execute_script("return document.body.dataset.ready === 'true'"))
    settled(driver, "texture", 0)


def page_bytes(driver, expr: str) -> bytes:
    """The bytes of a Uint8Array the page holds (`expr`), through base64."""
    b64 = driver.execute_script(
        f"const a = {expr}; let s = ''; for (const x of a) s += String.fromCharCode(x);"
        " return btoa(s);"
    )
    return base64.b64decode(b64)


def texture(driver) -> tuple[bytes, dict]:
    body = driver.execute_script("return window.designer.lastTexture.body")
    return page_bytes(driver, "window.designer.lastTexture.bytes"), body


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=np.int16)


def control(driver, path: str, part: str = "input[type=number], input[type=text], select"):
    scope = f'.ctl[data-path="{path}"]'
    return driver.find_element(By.CSS_SELECTOR, ", ".join(f"{scope} {p}" for p in part.split(",")))


def type_into(driver, path: str, text: str) -> None:
    box = control(driver, path)
    box.clear()
    box.send_keys(text)


def export(driver, tab: str) -> str:
    driver.find_element(By.CSS_SELECTOR, f'#export-tabs button[data-tab="{tab}"]').click()
    return driver.find_element(By.ID, "export-text").get_property("value")


@pytest.fixture
def page(browser, ui_server):
    open_page(browser, ui_server + "/ui/")
    settled(browser, "spectrum", 0)
    settled(browser, "render", 0)
    return browser


def test_index_links_the_designer(ui_server):
    index = httpx.get(ui_server + "/")
    assert index.status_code == 200 and 'href="/ui/"' in index.text
    ui = httpx.get(ui_server + "/ui/")
    assert ui.status_code == 200 and ui.headers["content-type"].startswith("text/html")
    assert '<script type="module" src="designer.js">' in ui.text
    assert "server-timing" in ui.headers


def test_page_loads_with_the_services_controls(page, ui_server, shot):
    doc = httpx.get(ui_server + "/openapi.json").json()["components"]["schemas"]
    info = httpx.get(ui_server + "/v1/info").json()
    for name, prop in doc["NoiseParams"]["properties"].items():
        box = page.find_element(By.CSS_SELECTOR, f'.ctl[data-path="noise.{name}"]')
        default = prop.get("default")
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            shown = box.find_element(By.CSS_SELECTOR, "input[type=number]").get_property("value")
            assert float(shown) == default, name
    types = [
        o.get_property("value")
        for o in control(page, "noise.type").find_elements(By.TAG_NAME, "option")
    ]
    assert types == [
        t for t in doc["NoiseParams"]["properties"]["type"]["enum"] if t in info["noise_types"]
    ]
    impulses = control(page, "noise.impulses")
    assert float(impulses.get_attribute("data-max")) == min(1024, info["limits"]["max_impulses"])
    # every view answered, with the server's timings
    png, body = texture(page)
    assert png == httpx.post(ui_server + "/v1/texture", json=body).content
    assert pixels(png).shape == (256, 256)
    for view in ("texture", "spectrum", "render"):
        assert "server" in page.find_element(By.ID, f"{view}-timings").text, view
    assert "ray_cast" in page.find_element(By.ID, "render-timings").text
    asked = page.execute_script("return window.designer.lastSpectrum.body")
    assert asked["size"] == min(
        doc["SpectrumRequest"]["properties"]["size"]["default"], info["limits"]["max_spectrum_size"]
    )
    spectrum = httpx.post(ui_server + "/v1/spectrum", json=asked).json()
    shown = float(page.find_element(By.ID, "variance").text)
    assert shown == pytest.approx(spectrum["variance"], rel=1e-4)
    size = page.execute_script(
        "return [document.getElementById('render-img').naturalWidth,"
        " document.getElementById('render-img').naturalHeight]"
    )
    assert size == [320, 240]
    # offline: every resource the page loaded came from the service itself
    origins = page.execute_script(
        "return performance.getEntriesByType('resource').map(e => new URL(e.name).origin)"
        ".concat([location.origin])"
    )
    assert set(origins) == {ui_server}
    shot("loaded")


def test_moving_frequency_changes_the_texture(page, shot):
    before, body0 = texture(page)
    n = serial(page, "texture")
    slider = control(page, "noise.frequency", "input[type=range]")
    ActionChains(page).click_and_hold(slider).move_by_offset(45, 0).release().perform()
    settled(page, "texture", n)
    after, body1 = texture(page)
    shown = float(control(page, "noise.frequency").get_property("value"))
    assert body1["noise"]["frequency"] == shown and shown > body0["noise"].get("frequency", 4.0)
    a, b = pixels(before), pixels(after)
    assert a.shape == b.shape and np.mean(a != b) > 0.5
    shot("frequency")


def test_moves_are_debounced_and_stale_requests_aborted(page):
    """Many moves in one go make one request; a move while a render is in flight aborts it."""
    n, nr = serial(page, "texture"), serial(page, "render")
    page.execute_script(
        "const box = document.querySelector('.ctl[data-path=\"noise.seed\"] input');"
        " for (const v of [1, 2, 3, 4, 5]) {"
        "   box.value = v; box.dispatchEvent(new Event('input', {bubbles: true})); }"
    )
    settled(page, "texture", n)
    assert serial(page, "texture") == n + 1
    assert page.execute_script("return window.designer.lastTexture.body.noise.seed") == 5
    settled(page, "render", nr)
    # wait (in the page) for a render in flight, then move a control in the same task
    before = page.execute_script("return window.designer.aborted.render || 0")
    n = serial(page, "render")
    page.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        " const box = document.querySelector('.ctl[data-path=\"noise.seed\"] input');"
        " box.value = 6; box.dispatchEvent(new Event('input', {bubbles: true}));"
        " const poll = () => { if (window.designer.aborts.render) {"
        "   box.value = 7; box.dispatchEvent(new Event('input', {bubbles: true})); done(); }"
        "   else setTimeout(poll, 5); };"
        " poll();"
    )
    settled(page, "render", n)
    assert page.execute_script("return window.designer.aborted.render") == before + 1
    assert serial(page, "render") == n + 1  # the aborted one never showed
    assert page.execute_script("return window.designer.lastRender.params.noise.seed") == 7


def test_invalid_value_shows_the_servers_message(page, ui_server, shot):
    type_into(page, "noise.frequency", "-3")
    err = page.find_element(By.CSS_SELECTOR, '[data-error-for="noise.frequency"]')
    wait(page, lambda d: err.text != "")
    answer = httpx.post(
        ui_server + "/v1/texture", json={"noise": {"frequency": -3}, "width": 256, "height": 256}
    )
    assert answer.status_code == 422
    problem = answer.json()
    messages = [e["message"] for e in problem["errors"] if e["field"] == "noise.frequency"]
    assert err.text == messages[0]
    # the view says so too, over the last good image rather than a blank one
    status = page.find_element(By.ID, "texture-status").text
    assert "noise.frequency" in status and messages[0] in status
    assert page.execute_script("return document.getElementById('texture-img').naturalWidth") > 0
    shot("invalid")
    type_into(page, "noise.frequency", "6")
    wait(page, lambda d: err.text == "")


def test_a_type_without_spectrum_says_so_in_the_view(page, ui_server):
    n = {view: serial(page, view) for view in ("texture", "spectrum")}
    control(page, "noise.type").send_keys("perlin")
    for view in n:
        settled(page, view, n[view])
    answer = httpx.post(ui_server + "/v1/spectrum", json={"noise": {"type": "perlin"}})
    assert answer.status_code == 422
    message = answer.json()["errors"][0]["message"]
    assert message in page.find_element(By.ID, "spectrum-status").text
    assert page.find_element(By.ID, "variance").text == "–"
    # the type itself is fine: no message beside it, and the texture is Perlin noise
    assert page.find_element(By.CSS_SELECTOR, '[data-error-for="noise.type"]').text == ""
    png, body = texture(page)
    assert (
        body["noise"] == {"type": "perlin"}
        and page.find_element(By.ID, "texture-status").text == ""
    )
    assert png == httpx.post(ui_server + "/v1/texture", json=body).content


def test_exports_make_the_pages_texture(page, tmp_path, ui_server):
    n = serial(page, "texture")
    type_into(page, "noise.frequency", "9.5")
    control(page, "noise.spectrum").send_keys("anisotropic")
    extent_u0 = page.find_element(By.CSS_SELECTOR, '.ctl[data-path="extent"] input')
    extent_u0.clear()
    extent_u0.send_keys("-1.5")
    settled(page, "texture", n)
    png, body = texture(page)
    assert body["noise"] == {"frequency": 9.5, "spectrum": "anisotropic"}
    assert body["extent"] == [-1.5, 0, 1, 1]
    env = {**os.environ, "PATH": f"{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}"}

    def run(args, name):
        out = tmp_path / name
        out.mkdir()
        subprocess.run(args, cwd=out, env=env, check=True, timeout=120, capture_output=True)
        return (out / "noise.png").read_bytes()

    curl = export(page, "curl")
    assert curl.startswith("curl ") and ui_server in curl
    assert run(["bash", "-c", curl], "curl") == png
    python = export(page, "python")
    assert run([sys.executable, "-c", python], "python") == png
    cli = export(page, "cli")
    assert run(shlex.split(cli), "cli") == png
    assert json.loads(export(page, "json")) == body


def test_link_restores_the_state(page, shot):
    n = serial(page, "texture")
    type_into(page, "noise.frequency", "12")
    type_into(page, "noise.seed", "7")
    control(page, "noise.spectrum").send_keys("band")
    control(page, "tileable", "input[type=checkbox]").click()
    settled(page, "texture", n)
    noise = {"frequency": 12, "seed": 7, "spectrum": "band"}
    assert page.execute_script("return window.designer.lastTexture.body") == {
        "noise": noise,
        "tileable": True,
        "width": 256,
        "height": 256,
    }
    png, body = texture(page)
    link = page.find_element(By.ID, "state-link").get_property("href")
    open_page(page, link)
    assert float(control(page, "noise.frequency").get_property("value")) == 12
    assert control(page, "noise.seed").get_property("value") == "7"
    assert control(page, "noise.spectrum").get_property("value") == "band"
    assert control(page, "tileable", "input[type=checkbox]").is_selected()
    restored, body2 = texture(page)
    assert body2 == body and restored == png
    assert page.find_element(By.ID, "tiled-box").is_displayed()
    # the 2x2 preview repeats the texture: its quadrants are the same pixels
    tiled = page.execute_script(
        "const c = document.getElementById('tiled');"
        " const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        " return [c.width, c.height, Array.from(d.filter((_, i) => i % 4 === 0))]"
    )
    w, h, grey = tiled
    grid = np.array(grey).reshape(h, w)
    assert (w, h) == (512, 512)
    assert np.array_equal(grid[:256, :256], grid[256:, 256:])
    assert np.array_equal(grid[:256, :256], pixels(png))
    settled(page, "spectrum", 0)
    shot("restored")


CUBE_OBJ = """# a unit cube
v -0.5 -0.5 -0.5
v 0.5 -0.5 -0.5
v 0.5 0.5 -0.5
v -0.5 0.5 -0.5
v -0.5 -0.5 0.5
v 0.5 -0.5 0.5
v 0.5 0.5 0.5
v -0.5 0.5 0.5
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 4 7 3
f 4 8 7
f 1 5 8
f 1 8 4
f 2 3 7
f 2 7 6
"""


def test_dropped_obj_renders(page, ui_server, shot):
    n = serial(page, "render")
    page.execute_script(
        "const dt = new DataTransfer();"
        " dt.items.add(new File([arguments[0]], 'cube.obj', {type: 'text/plain'}));"
        " const frame = document.getElementById('render-frame');"
        " for (const type of ['dragover', 'drop'])"
        "   frame.dispatchEvent(new DragEvent(type, {dataTransfer: dt, bubbles: true,"
        "     cancelable: true}));",
        CUBE_OBJ,
    )
    settled(page, "render", n)
    wait(page, lambda d: d.execute_script("return window.designer.lastRender.mesh") == "mesh.obj")
    params = page.execute_script("return window.designer.lastRender.params")
    shown = page_bytes(page, "window.designer.lastRender.bytes")
    # the page framed the cube: its camera looks at the cube's centre
    assert params["camera"]["look_at"] == [0, 0, 0]
    direct = httpx.post(
        ui_server + "/v1/render",
        files={"mesh": ("cube.obj", CUBE_OBJ.encode()), "params": (None, json.dumps(params))},
        timeout=60,
    )
    assert direct.status_code == 200 and direct.content == shown
    img = np.asarray(Image.open(io.BytesIO(shown)).convert("RGB"))
    background = np.all(img == 255, axis=-1)
    assert 0.05 < 1 - background.mean() < 0.9  # the cube is on the image, not all of it
    assert page.find_element(By.ID, "render-mesh").get_property("value") == "file"
    shot("dropped")


def test_plane_to_the_horizon_is_filtered(page, shot):
    n = serial(page, "render")
    control_select = page.find_element(By.ID, "render-mesh")
    control_select.send_keys("plane")
    settled(page, "render", n)
    wait(page, lambda d: d.execute_script("return window.designer.lastRender.mesh") == "plane.obj")
    img = np.asarray(
        Image.open(io.BytesIO(page_bytes(page, "window.designer.lastRender.bytes"))).convert("L"),
        dtype=float,
    )
    ground = ~np.all(img == 255, axis=1)  # rows that reach the plane
    horizon = int(np.argmax(ground))
    assert 0 < horizon < img.shape[0] // 2  # sky above, the plane below
    # far rows (just below the horizon) are filtered towards the mean: less contrast there
    far = img[horizon + 2 : horizon + 12].std()
    near = img[-40:].std()
    assert far < 0.5 * near
    shot("plane")


def test_orbit_moves_the_camera(page):
    before = page.execute_script("return window.designer.lastRender.params.camera.position")
    n = serial(page, "render")
    frame = page.find_element(By.ID, "render-frame")
    ActionChains(page).click_and_hold(frame).move_by_offset(60, -20).release().perform()
    settled(page, "render", n)
    wait(
        page,
        lambda d: (
            d.execute_script("return window.designer.lastRender.params.camera.position") != before
        ),
    )
    after = page.execute_script("return window.designer.lastRender.params.camera.position")
    # an orbit keeps the distance to the target
    assert np.linalg.norm(after) == pytest.approx(np.linalg.norm(before), rel=1e-9)


def test_bake_downloads_a_glb(page):
    page.execute_script("window.designer.lastDownload = null")
    page.find_element(By.ID, "dl-glb").click()
    wait(page, lambda d: d.execute_script("return window.designer.lastDownload"))
    got = page.execute_script("return window.designer.lastDownload")
    assert got["name"] == "sphere.glb" and bytes(got["magic"]) == b"glTF"
    page.find_element(By.ID, "dl-exr").click()
    wait(
        page, lambda d: d.execute_script("return window.designer.lastDownload.name") == "noise.exr"
    )
    got = page.execute_script("return window.designer.lastDownload")
    assert bytes(got["magic"]) == b"\x76\x2f\x31\x01"  # OpenEXR's magic number


def test_api_key_kept_in_session_storage(browser, shot):
    url, proc = start_server({"GABORTEX_API_KEYS": "designer-test-key"})
    try:
        browser.get(url + "/ui/")
        box = browser.find_element(By.ID, "keybox")
        wait(browser, lambda d: box.is_displayed())
        shot("key")
        # a wrong key: the service's 401 message beside the key field
        browser.find_element(By.ID, "apikey").send_keys("not-the-key")
        browser.find_element(By.CSS_SELECTOR, "#keyform button").click()
        refused = httpx.get(url + "/v1/info", headers={"authorization": "Bearer not-the-key"})
        assert refused.status_code == 401
        keyerr = browser.find_element(By.ID, "keyerr")
        wait(browser, lambda d: keyerr.text == refused.json()["detail"])
        browser.find_element(By.ID, "apikey").send_keys("designer-test-key")
        browser.find_element(By.CSS_SELECTOR, "#keyform button").click()
        wait(browser, lambda d: d.execute_script("return document.body.dataset.ready === 'true'"))
        settled(browser, "texture", 0)
        png, body = texture(browser)
        keyed = httpx.post(
            url + "/v1/texture", json=body, headers={"authorization": "Bearer designer-test-key"}
        )
        assert keyed.status_code == 200 and keyed.content == png
        stored = browser.execute_script(
            "return [sessionStorage.getItem('gabortex.apiKey'), localStorage.length,"
            " document.cookie, location.href]"
        )
        assert stored[0] == "designer-test-key" and stored[1] == 0 and stored[2] == ""
        assert "designer-test-key" not in stored[3]
        curl = export(browser, "curl")
        assert "$GABORTEX_API_KEY" in curl and "designer-test-key" not in curl
    finally:
        browser.execute_script("sessionStorage.clear()")
        stop_server(proc)


def test_chosen_files_are_framed(page, ui_server, tmp_path):
    """A binary STL chosen with the file input is circled about its own centre; a PLY, whose
    bounds the page does not read, is framed by the service."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 0.5, 0.8))
    box.apply_translation((2.0, 0.0, -1.0))
    stl, ply = tmp_path / "box.stl", tmp_path / "box.ply"
    box.export(stl)
    box.export(ply)
    chooser = page.find_element(By.ID, "mesh-file")
    for path in (stl, ply):
        n = serial(page, "render")
        chooser.send_keys(str(path))
        settled(page, "render", n)
        ext = path.suffix
        wait(
            page,
            lambda d, ext=ext: (
                d.execute_script("return window.designer.lastRender.mesh") == "mesh" + ext
            ),
        )
        assert page.find_element(By.ID, "render-status").text == ""
        params = page.execute_script("return window.designer.lastRender.params")
        if ext == ".stl":
            assert params["camera"]["look_at"] == pytest.approx([2.0, 0.0, -1.0], abs=1e-6)
        else:
            assert "position" not in params["camera"]
            assert "no orbit" in page.find_element(By.ID, "orbit-note").text
        shown = page_bytes(page, "window.designer.lastRender.bytes")
        direct = httpx.post(
            ui_server + "/v1/render",
            files={"mesh": (path.name, path.read_bytes()), "params": (None, json.dumps(params))},
            timeout=60,
        )
        assert direct.status_code == 200 and direct.content == shown


def test_a_normal_map_from_the_output_control(page, tmp_path, ui_server):
    """The texture's `output` control comes from the schema (less the gradient, which a
    PNG cannot hold): a normal map with a strength shows as RGB, equal to the service's
    answer, and the command-line export makes the same bytes."""
    choices = [
        o.get_property("value")
        for o in control(page, "output").find_elements(By.TAG_NAME, "option")
    ]
    doc = httpx.get(ui_server + "/openapi.json").json()["components"]["schemas"]
    assert choices == [
        o for o in doc["TextureRequest"]["properties"]["output"]["enum"] if o != "gradient"
    ]
    n = serial(page, "texture")
    control(page, "output").send_keys("normal")
    type_into(page, "strength", "0.05")
    settled(page, "texture", n)
    png, body = texture(page)
    assert body["output"] == "normal" and body["strength"] == 0.05
    assert png == httpx.post(ui_server + "/v1/texture", json=body).content
    assert Image.open(io.BytesIO(png)).mode == "RGB"
    cli = export(page, "cli")
    assert "--noise-output normal" in cli and "--strength 0.05" in cli
    env = {**os.environ, "PATH": f"{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}"}
    subprocess.run(shlex.split(cli), cwd=tmp_path, env=env, check=True, timeout=120)
    assert (tmp_path / "noise.png").read_bytes() == png


def test_mip_levels_show_the_services_chain(page, tmp_path, ui_server):
    """The `mipmaps` control (from the schema) shows the chain below the texture: every
    level down to 1 x 1, each the service's plain texture of that size (the bytes a
    `mipmaps` answer holds for it); the texture view stays level 0, and the command-line
    export writes the chain (unpacked into a folder)."""
    type_into(page, "width", "64")
    type_into(page, "height", "32")
    n = serial(page, "texture")
    control(page, "mipmaps", "input[type=checkbox]").click()
    settled(page, "texture", n)
    wait(
        page,
        lambda d: d.execute_script("return document.getElementById('mips').dataset.levels") == "7",
    )
    assert page.find_element(By.ID, "mips-box").is_displayed()
    png, body = texture(page)
    assert "mipmaps" not in body and Image.open(io.BytesIO(png)).size == (64, 32)
    level3 = page.execute_script(
        "const c = document.getElementById('mips'); const g = c.getContext('2d');"
        "return Array.from(g.getImageData(64 + 4 + 32 + 4 + 16 + 4, 32 - 4, 8, 4).data);"
    )
    plain = httpx.post(ui_server + "/v1/texture", json={**body, "width": 8, "height": 4})
    want = np.asarray(Image.open(io.BytesIO(plain.content)).convert("L"))
    got = np.asarray(level3, dtype=np.uint8).reshape(4, 8, 4)[:, :, 0]
    np.testing.assert_array_equal(got, want)
    cli = export(page, "cli")
    assert "--mipmaps" in cli
    env = {**os.environ, "PATH": f"{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}"}
    subprocess.run(shlex.split(cli), cwd=tmp_path, env=env, check=True, timeout=120)
    assert sorted(p.name for p in (tmp_path / "noise").iterdir())[:2] == [
        "texture.json", "texture.mip0.png"
    ]  # fmt: skip
    assert (tmp_path / "noise" / "texture.mip0.png").read_bytes() == png


def test_frames_play_the_loop_and_export_it(page, ui_server, shot, tmp_path):
    """`frames` (from the schema) turns the texture view into the loop, played as an
    animated WebP the service made; the exports ask for the same animation."""
    n = serial(page, "texture")
    type_into(page, "noise.speed", "2")
    type_into(page, "frames", "4")
    settled(page, "texture", n)
    data, body = texture(page)
    assert body["frames"] == 4 and body["animation"] == "webp" and body["noise"]["speed"] == 2
    assert data == httpx.post(ui_server + "/v1/texture", json=body).content
    im = Image.open(io.BytesIO(data))
    assert im.format == "WEBP" and im.is_animated and im.n_frames == 4
    assert '"frames":4' in export(page, "curl") and "noise.webp" in export(page, "curl")
    cli = export(page, "cli")
    assert "--frames 4" in cli and "-o noise.webp" in cli
    env = {**os.environ, "PATH": f"{pathlib.Path(sys.executable).parent}:{os.environ['PATH']}"}
    subprocess.run(shlex.split(cli), cwd=tmp_path, env=env, check=True, timeout=120)
    assert (tmp_path / "noise.webp").read_bytes() == data
    shot("frames")


# -- stored meshes: the render's mesh is sent once, then named by its id ---------------------

TETRAHEDRON_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"

# every request the page sends from now on, in window.sentRequests: its path, method, whether
# its body is multipart, and the mesh_id a JSON body names
SPY = """
const sent = (window.sentRequests = []);
const fetch0 = window.fetch;
window.fetch = (path, options = {}) => {
  const body = options.body;
  const meshId = typeof body === 'string' ? (JSON.parse(body).mesh_id ?? null) : null;
  sent.push({path: String(path), method: options.method, form: body instanceof FormData,
             mesh_id: meshId});
  return fetch0(path, options);
};
"""


@pytest.fixture(scope="module")
def small_share():
    """A server (open) whose key may hold two stored meshes."""
    url, proc = start_server({"GABORTEX_KEY_MESHES": "2"})
    yield url
    stop_server(proc)


def held(url: str) -> list[dict]:
    """The key's stored meshes, as the service lists them."""
    answer = httpx.get(url + "/v1/meshes")
    assert answer.status_code == 200
    return answer.json()["meshes"]


def empty_share(url: str) -> None:
    for mesh in held(url):
        assert httpx.delete(f"{url}/v1/meshes/{mesh['id']}").status_code == 204


def sent(driver, path: str, method: str = "POST") -> list[dict]:
    got = driver.execute_script("return window.sentRequests")
    return [r for r in got if r["path"] == path and (r["method"] or "GET") == method]


def last_render(driver) -> dict:
    return driver.execute_script(
        "const r = window.designer.lastRender; return {params: r.params, mesh: r.mesh,"
        " mesh_id: r.mesh_id}"
    )


def render_after(driver, act, changed) -> dict:
    """Do `act()`, wait for the render it starts and for `changed(last render)`."""
    n = serial(driver, "render")
    act()
    settled(driver, "render", n)
    assert driver.find_element(By.ID, "render-status").text == ""
    wait(driver, lambda d: changed(last_render(d)))
    return last_render(driver)


def orbit(driver) -> dict:
    before = last_render(driver)["params"]["camera"]["position"]
    frame = driver.find_element(By.ID, "render-frame")
    drag = ActionChains(driver).click_and_hold(frame).move_by_offset(40, -15).release()
    return render_after(driver, drag.perform, lambda r: r["params"]["camera"]["position"] != before)


def choose(driver, path: pathlib.Path) -> dict:
    """Choose `path` with the file input; the page's render of it."""
    before = last_render(driver)["mesh_id"]
    chooser = driver.find_element(By.ID, "mesh-file")
    return render_after(
        driver,
        lambda: chooser.send_keys(str(path)),
        lambda r: r["mesh"] == "mesh.obj" and (r["mesh_id"] != before or before is None),
    )


def rendered_by_upload(url: str, data: bytes, params: dict) -> bytes:
    """The service's render of `data` uploaded with `params` (multipart, as before)."""
    direct = httpx.post(
        url + "/v1/render",
        files={"mesh": ("mesh.obj", data), "params": (None, json.dumps(params))},
        timeout=60,
    )
    assert direct.status_code == 200
    return direct.content


def test_a_chosen_mesh_is_stored_once_and_rendered_by_id(browser, small_share, tmp_path, shot):
    """A chosen file is uploaded once (POST /v1/meshes) and each render names it by id; a copy
    the service lost is stored again and the render retried; choosing another mesh deletes
    the previous one's copy, so the key holds the page's one mesh."""
    url = small_share
    empty_share(url)
    open_page(browser, url + "/ui/")
    settled(browser, "render", 0)
    sphere = held(url)  # the built-in sphere, stored by the first render
    assert [m["id"] for m in sphere] == [last_render(browser)["mesh_id"]]
    assert sphere[0]["format"] == "obj" and sphere[0]["has_uvs"]
    browser.execute_script(SPY)
    cube = tmp_path / "cube.obj"
    cube.write_text(CUBE_OBJ)
    first = choose(browser, cube)
    second = orbit(browser)
    meshes = held(url)
    assert len(meshes) == 1 and meshes[0]["faces"] == 12  # the cube; the sphere's deleted
    cube_id = meshes[0]["id"]
    assert first["mesh_id"] == second["mesh_id"] == cube_id
    assert len(sent(browser, "/v1/meshes")) == 1  # the cube's one upload, for both renders
    renders = sent(browser, "/v1/render")
    assert len(renders) >= 2 and all(not r["form"] and r["mesh_id"] == cube_id for r in renders)
    assert len(sent(browser, f"/v1/meshes/{sphere[0]['id']}", "DELETE")) == 1
    shown = page_bytes(browser, "window.designer.lastRender.bytes")
    assert shown == rendered_by_upload(url, CUBE_OBJ.encode(), second["params"])

    # the copy gone behind the page's back (expired, or a restarted service): the next
    # render gets a 422 naming mesh_id, stores the cube again and shows its render
    assert httpx.delete(f"{url}/v1/meshes/{cube_id}").status_code == 204
    third = orbit(browser)
    meshes = held(url)
    assert len(meshes) == 1 and meshes[0]["faces"] == 12 and meshes[0]["id"] != cube_id
    assert third["mesh_id"] == meshes[0]["id"]
    assert len(sent(browser, "/v1/meshes")) == 2
    assert [r["mesh_id"] for r in sent(browser, "/v1/render")][-2:] == [cube_id, third["mesh_id"]]
    shown = page_bytes(browser, "window.designer.lastRender.bytes")
    assert shown == rendered_by_upload(url, CUBE_OBJ.encode(), third["params"])
    assert "ray_cast" in browser.find_element(By.ID, "render-timings").text
    shot("stored")

    # another file: the cube's copy is deleted before the new one is stored
    tetrahedron = tmp_path / "tetrahedron.obj"
    tetrahedron.write_text(TETRAHEDRON_OBJ)
    fourth = choose(browser, tetrahedron)
    meshes = held(url)
    assert len(meshes) == 1 and meshes[0]["faces"] == 4
    assert fourth["mesh_id"] == meshes[0]["id"]
    assert len(sent(browser, f"/v1/meshes/{third['mesh_id']}", "DELETE")) == 1


def test_a_full_share_renders_by_upload(browser, small_share, tmp_path):
    """A key whose share of stored meshes is full (429 meshes-full): the page uploads the
    file with each render, as without stored meshes, and says nothing about it."""
    url = small_share
    empty_share(url)
    theirs = []
    for k in range(2):
        r = httpx.post(url + "/v1/meshes", files={"mesh": (f"t{k}.obj", TETRAHEDRON_OBJ.encode())})
        assert r.status_code == 201
        theirs.append(r.json()["id"])
    full = httpx.post(url + "/v1/meshes", files={"mesh": ("t.obj", TETRAHEDRON_OBJ.encode())})
    assert full.status_code == 429 and full.json()["type"].endswith("/meshes-full")
    open_page(browser, url + "/ui/")
    settled(browser, "render", 0)
    assert last_render(browser)["mesh_id"] is None  # the sphere, uploaded
    assert browser.find_element(By.ID, "render-status").text == ""
    browser.execute_script(SPY)
    cube = tmp_path / "cube.obj"
    cube.write_text(CUBE_OBJ)
    first = choose(browser, cube)
    second = orbit(browser)
    assert first["mesh_id"] is None and second["mesh_id"] is None
    assert len(sent(browser, "/v1/meshes")) == 1  # refused once, not asked again
    renders = sent(browser, "/v1/render")
    assert len(renders) >= 2 and all(r["form"] and r["mesh_id"] is None for r in renders)
    assert browser.find_element(By.ID, "render-view").get_attribute("data-state") == "ok"
    assert "ray_cast" in browser.find_element(By.ID, "render-timings").text
    shown = page_bytes(browser, "window.designer.lastRender.bytes")
    assert shown == rendered_by_upload(url, CUBE_OBJ.encode(), second["params"])
    assert sorted(m["id"] for m in held(url)) == sorted(theirs)
