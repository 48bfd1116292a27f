"""The 3D view (editmp.view): one self-contained HTML file that holds the meshes and plays the
certified samples; checked by decoding the embedded meshcat commands, and in headless Chromium."""

import base64
import json
import os
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import umsgpack

import editmp
from editmp.model import example_scene_path
from editmp.view import PlanView, closest_approach, demos_html
from safety import CollisionChecker, InvalidInputError, get_tool, tcp_positions
from safety.robot import visual_meshes


@pytest.fixture(scope="module")
def small_plan():
    return editmp.plan(editmp.Scene.from_json(example_scene_path("avoid")))


@pytest.fixture(scope="module")
def page(small_plan, tmp_path_factory):
    path = small_plan.to_html(tmp_path_factory.mktemp("view") / "plan.html")
    return path, path.read_text(encoding="utf-8")


def commands(text: str) -> list[dict]:
    """The meshcat commands embedded in a page, decoded."""
    block = re.search(r"var commands = \[\n(.*?)\n  \];", text, re.S)
    assert block, "no embedded commands"
    return [umsgpack.unpackb(base64.b64decode(s)) for s in json.loads("[" + block.group(1) + "]")]


def by_path(cmds, kind):
    return {c["path"]: c for c in cmds if c["type"] == kind}


def translation(cmd) -> np.ndarray:
    return np.asarray(cmd["matrix"], float)[12:15]  # column-major 4x4


class _Refs(HTMLParser):
    """Tags and attributes outside the scripts' text (HTMLParser keeps script bodies as data)."""

    def __init__(self):
        super().__init__()
        self.tags, self.refs = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.refs += [(tag, k, v) for k, v in attrs if k in ("src", "href", "srcset", "poster", "data", "action")]


def test_page_is_self_contained(page):
    """Nothing to fetch: no element refers to a file or URL, no stylesheet or frame, and the only
    URLs anywhere in the text are XML namespace names (strings in three.js, never loaded)."""
    _, text = page
    parser = _Refs()
    parser.feed(text)
    assert parser.refs == []
    assert not {"link", "img", "iframe", "object", "embed", "audio", "video", "source"} & set(parser.tags)
    assert parser.tags.count("script") == 4 and all("src" not in t for t in re.findall(r"<script[^>]*>", text))
    import meshcat

    viewer = (Path(meshcat.viewer_assets_path()) / "dist" / "main.min.js").read_text()
    assert viewer in text  # meshcat's viewer, inlined whole
    url = r"(?:https?|wss?|ftp)://[^\s\"'<>)]*"
    # in the viewer: an XML namespace name and the websocket address of Viewer.connect(), which the page never calls
    assert set(re.findall(url, viewer)) <= {"http://www.w3.org/1999/xhtml", "ws://${location.host}`"}
    ours = text.replace(viewer, "")
    assert re.findall(url, ours) == [] and ".connect(" not in ours and "fetch(" not in ours
    assert "@import" not in text and not re.search(r"url\(\s*['\"]?(?!data:)", text)


def test_page_holds_the_meshes_the_scene_and_the_animation(small_plan, page):
    _, text = page
    cmds = commands(text)
    objs, moves = by_path(cmds, "set_object"), by_path(cmds, "set_transform")
    # every visual mesh, whole: its vertices as float32, its normals in 8 bits, its triangles as indices
    parts: dict = {}
    for vm in visual_meshes():
        k = parts[vm.name] = parts.get(vm.name, -1) + 1
        path = f"/meshcat/robot/j{vm.joint}/{vm.name}/{k}"
        geom = objs[path]["object"]["geometries"][0]["data"]
        pos = np.frombuffer(geom["attributes"]["position"]["array"].data, np.float32).reshape(-1, 3)
        assert np.allclose(pos, vm.vertices, atol=1e-6)
        nrm = np.frombuffer(geom["attributes"]["normal"]["array"].data, np.int8).reshape(-1, 3) / 127
        assert np.allclose(nrm, vm.normals, atol=0.5 / 127 * 1.01)
        idx = np.frombuffer(geom["index"]["array"].data, np.uint16 if geom["index"]["type"] == "Uint16Array"
                            else np.uint32).reshape(-1, 3)
        assert np.array_equal(idx, vm.faces)
        assert np.allclose(np.asarray(moves[path]["matrix"]).reshape(4, 4).T, vm.placement)
    assert sum(len(vm.faces) for vm in visual_meshes()) > 90_000  # the UR5's real meshes, not their hulls
    scene = small_plan.scene
    for box in scene.obstacles:
        assert np.allclose(translation(moves[f"/meshcat/scene/{box.name}"]), box.center)
        assert objs[f"/meshcat/scene/{box.name}"]["object"]["geometries"][0]["type"] == "BoxGeometry"
    assert "/meshcat/scene/table" in objs
    assert np.allclose(translation(moves["/meshcat/scene/target"]), scene.target)
    for shape in get_tool(scene.tool).shapes:
        assert f"/meshcat/robot/j6/tool/{shape.name}" in objs
    # the waypoints' TCPs, the TCP path through every sample
    W = tcp_positions(small_plan.waypoints, get_tool(scene.tool).tcp)
    for i, w in enumerate(W):
        assert np.allclose(translation(moves[f"/meshcat/paths/waypoints/{i}"]), w)
    line = objs["/meshcat/paths/tcp"]["object"]["geometries"][0]["data"]["attributes"]["position"]
    P = np.frombuffer(line["array"].data, np.float32).reshape(-1, 3)
    assert np.allclose(P, tcp_positions(small_plan.trajectory.q, get_tool(scene.tool).tcp), atol=1e-6)
    # the animation: every joint frame at every certified sample, at its time
    anim = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anim) == 1
    clips = {a["path"]: a["clip"] for a in anim[0]["animations"]}
    assert set(clips) == {f"/meshcat/robot/j{j}" for j in range(1, 7)}
    tr = small_plan.trajectory
    F = CollisionChecker(scene).frames(tr.q)
    for j in range(1, 7):
        tracks = {t["name"]: t for t in clips[f"/meshcat/robot/j{j}"]["tracks"]}
        times = np.frombuffer(tracks[".position"]["times"].data, np.float32) / clips[f"/meshcat/robot/j{j}"]["fps"]
        assert np.allclose(times, tr.t - tr.t[0], atol=1e-5) and len(times) == tr.n_samples
        pos = np.frombuffer(tracks[".position"]["values"].data, np.float32).reshape(-1, 3)
        assert np.allclose(pos, F[:, j, :3, 3], atol=1e-6)
        quat = np.frombuffer(tracks[".quaternion"]["values"].data, np.float32).reshape(-1, 4)
        assert np.allclose(np.linalg.norm(quat, axis=1), 1, atol=1e-6)
        x, y, z, w = quat.T.astype(float)  # the rotation the quaternion stands for is the frame's
        R00, R10, R21 = 1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (y * z + x * w)
        assert np.allclose(np.stack([R00, R10, R21], 1), F[:, j, [0, 1, 2], [0, 0, 1]], atol=1e-5)
        assert np.all(np.einsum("ij,ij->i", quat[1:], quat[:-1]) > 0)  # no sign flips: no spins between keys


def test_header_and_closest_approach(small_plan, page):
    _, text = page
    cert = small_plan.certificate
    assert f"clearance &ge; {cert.min_clearance * 1e3:.2f} mm" in text
    assert f"{cert.clearance_where[1][0]} &ndash; {cert.clearance_where[1][1]}" in text
    assert f"velocity {cert.velocity_ratio:.3f}, acceleration {cert.acceleration_ratio:.3f}, jerk " \
           f"{cert.jerk_ratio:.3f}" in text
    for c in cert.task:
        assert c["name"] in text
    ca = closest_approach(CollisionChecker(small_plan.scene), small_plan.trajectory.q, small_plan.trajectory.t)
    assert ca.distance >= cert.min_clearance - 1e-9  # the certificate bounds every sample from below
    moves = by_path(commands(text), "set_transform")
    assert np.allclose(translation(moves["/meshcat/closest/a"]), ca.points[0])
    assert np.allclose(translation(moves["/meshcat/closest/b"]), ca.points[1])
    assert f'"closest": {ca.time}' in text and f"closest approach ({ca.time:.3f} s)" in text


def test_closest_approach_is_the_smallest_clearance_over_the_samples(small_plan, rng):
    """Branch and bound over samples finds what evaluating every sample finds (seeded subsets)."""
    checker = CollisionChecker(small_plan.scene)
    q = small_plan.trajectory.q
    for _ in range(3):
        sub = np.sort(rng.choice(len(q), 40, replace=False))
        Q = q[sub] + rng.normal(0, 0.02, (40, 6))
        d = np.array([checker.min_clearance(x).distance for x in Q])
        ca = closest_approach(checker, Q)
        assert ca.distance == pytest.approx(d.min(), abs=1e-12) and ca.index == int(np.argmin(d))
        assert ca.pair == checker.min_clearance(Q[ca.index]).pair
        clear = closest_approach(checker, q[sub])  # certified samples: apart, the witnesses that far apart
        assert clear.distance >= small_plan.certificate.min_clearance - 1e-9
        assert np.linalg.norm(clear.points[0] - clear.points[1]) == pytest.approx(clear.distance, abs=1e-6)


def test_view_from_trajectory_json_is_the_plan_view(small_plan, page, tmp_path):
    """editmp show out/trajectory.json rebuilds the same page; a file from before the waypoints were
    exported still gives a page (without them, saying so)."""
    path, _ = page
    js = small_plan.to_json(tmp_path / "trajectory.json")
    again = PlanView.from_json(js).write_html(tmp_path / "again.html")
    assert again.read_bytes() == path.read_bytes()
    doc = json.loads(js.read_text())
    del doc["header"]["waypoints"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(doc))
    html_old = PlanView.from_json(old).html()
    assert "waypoints: not in this file" in html_old and "/meshcat/paths/waypoints/0" not in {
        c["path"] for c in commands(html_old)}


def test_bad_input_is_a_typed_error(tmp_path, small_plan):
    with pytest.raises(InvalidInputError, match="path"):
        PlanView.from_json(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InvalidInputError, match="not JSON"):
        PlanView.from_json(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something/1"}))
    with pytest.raises(InvalidInputError, match="format"):
        PlanView.from_json(tmp_path / "other.json")
    (tmp_path / "noscene.json").write_text(json.dumps({"format": "editmp.trajectory/1", "header": {}}))
    with pytest.raises(InvalidInputError, match="header.scene"):
        PlanView.from_json(tmp_path / "noscene.json")
    tr = small_plan.trajectory
    with pytest.raises(InvalidInputError, match="trajectory"):
        PlanView(small_plan.scene, tr.t, tr.q[:, :5])
    with pytest.raises(InvalidInputError, match="increasing"):
        PlanView(small_plan.scene, tr.t[::-1], tr.q)
    with pytest.raises(InvalidInputError, match="index"):
        demos_html(np.zeros((3, 8, 6)), None, index=3)


def test_demos_page(seeded_demos):
    scenes = [s for s, _ in seeded_demos if s.task == "chair"]
    joints = np.array([tau for s, tau in seeded_demos if s.task == "chair"])
    text = demos_html(joints, scenes, index=1)
    cmds = commands(text)
    objs, moves = by_path(cmds, "set_object"), by_path(cmds, "set_transform")
    for box in scenes[1].obstacles:
        assert np.allclose(translation(moves[f"/meshcat/scene/{box.name}"]), box.center)
    W = tcp_positions(joints[1], get_tool(scenes[1].tool).tcp)
    for i, w in enumerate(W):
        assert np.allclose(translation(moves[f"/meshcat/paths/waypoints/{i}"]), w)
    others = objs["/meshcat/paths/others"]["object"]["geometries"][0]["data"]["attributes"]["position"]
    assert np.frombuffer(others["array"].data, np.float32).size == 3 * 2 * 84 * (len(joints) - 1)
    assert "demonstration #1 of 2" in text


# ---------------------------------------------------------------------------------------------
# in a real browser
# ---------------------------------------------------------------------------------------------


def _chromium():
    for name in (os.environ.get("EDITMP_CHROMIUM"), "chromium", "chromium-browser"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


CHROMIUM = _chromium()
needs_browser = pytest.mark.skipif(CHROMIUM is None, reason="no chromium installed (Debian: apt-get install "
                                                            "chromium; or set EDITMP_CHROMIUM)")


class Chromium:
    """Headless Chromium driven over the DevTools protocol (``--remote-debugging-pipe``: JSON messages
    ending in NUL on file descriptors 3 and 4), offline: every request it would make goes to a proxy
    on a closed local port. Records every event (network requests, console calls, exceptions)."""

    def __init__(self, width=1000, height=700):
        self.profile = tempfile.mkdtemp(prefix="editmp-chromium-")
        cmd_r, cmd_w = os.pipe()  # we write commands, the browser reads fd 3
        out_r, out_w = os.pipe()  # the browser writes fd 4, we read

        def fds():  # in the child: the pipe ends on fds 3 and 4 (moved above 10 first, so none is overwritten)
            import fcntl

            a, b = fcntl.fcntl(cmd_r, fcntl.F_DUPFD, 10), fcntl.fcntl(out_w, fcntl.F_DUPFD, 10)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--disable-extensions", f"--user-data-dir={self.profile}", "--proxy-server=127.0.0.1:9",
             "--proxy-bypass-list=<-loopback>", f"--window-size={width},{height}", "--remote-debugging-pipe",
             "about:blank"],
            preexec_fn=fds, close_fds=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(cmd_r)
        os.close(out_w)
        self.w, self.r = cmd_w, out_r
        self.buf, self.next_id, self.events = b"", 0, []
        page = next(t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
        self.session = self.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Network", "Log"):
            self.call(f"{domain}.enable", session=True)

    def _read(self, deadline: float) -> dict:
        import select
        import time

        while b"\0" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.r], [], [], left)[0]:
                raise TimeoutError("no answer from chromium")
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the pipe")
            self.buf += chunk
        msg, self.buf = self.buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, session: bool = False, timeout: float = 60, **params) -> dict:
        import time

        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            m = self._read(deadline)
            if m.get("id") == self.next_id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", session=True, expression=expression, awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(r["exceptionDetails"])
        return r["result"].get("value")

    def open(self, url: str, timeout: float = 60) -> dict:
        """Load ``url`` and wait until the page says it is ready; its status element's data."""
        import time

        self.evaluate("window.EDITMP_STALE = true")  # the page before: never taken for the new one
        self.call("Page.navigate", session=True, url=url)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.evaluate("(function () { var s = document.getElementById('editmp-status');"
                               " return s && !window.EDITMP_STALE ? Object.assign({}, s.dataset) : null; })()")
            if st and st.get("state") == "ready":
                return st
            time.sleep(0.2)
        raise TimeoutError(f"{url} did not get ready")

    def seek(self, fragment: str) -> dict:
        """Set the URL fragment (the page seeks), wait two frames; the status element's data."""
        return self.evaluate(f"new Promise(function (done) {{ location.hash = {json.dumps(fragment)};"
                             " requestAnimationFrame(function () { requestAnimationFrame(function () {"
                             " done(Object.assign({}, document.getElementById('editmp-status').dataset)); }); }); })")

    def screenshot(self) -> np.ndarray:
        import io

        import matplotlib.image

        png = base64.b64decode(self.call("Page.captureScreenshot", session=True, format="png")["data"])
        return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]

    def requests(self, since: int = 0) -> list[str]:
        """URLs of every request the pages asked for (events from index ``since`` on)."""
        return [e["params"]["request"]["url"] for e in self.events[since:]
                if e.get("method") == "Network.requestWillBeSent"]

    def errors(self, since: int = 0) -> list:
        """Exceptions, console errors and log errors (events from index ``since`` on)."""
        ev = self.events[since:]
        return ([e for e in ev if e.get("method") == "Runtime.exceptionThrown"]
                + [e for e in ev if e.get("method") == "Runtime.consoleAPICalled"
                   and e["params"]["type"] in ("error", "assert")]
                + [e for e in ev if e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error"])

    def close(self):
        try:
            self.call("Browser.close", timeout=10)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self.w)
        os.close(self.r)
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def browser():
    b = Chromium()
    yield b
    b.close()


def view_region(img: np.ndarray) -> np.ndarray:
    return img[190:640]  # the 3D view between the header and the controls (1000 x 700 window)


@needs_browser
@pytest.mark.slow
def test_page_in_headless_chromium(small_plan, page, browser):
    """The page loads offline without a script error or a request but its own file, seeks from its
    URL, and draws the scene: not blank, the boxes in their colour, the arm somewhere else at the end
    than at the start."""
    path, _ = page
    ca = closest_approach(CollisionChecker(small_plan.scene), small_plan.trajectory.q, small_plan.trajectory.t)
    start = len(browser.events)
    st = browser.open(f"{path.as_uri()}#t={ca.time}")
    assert st["errors"] == "0" and st["requests"] == "0"
    assert float(st["time"]) == pytest.approx(ca.time, abs=1e-4)
    a = view_region(browser.screenshot())
    st = browser.seek(f"t={small_plan.trajectory.duration}")
    assert float(st["time"]) == pytest.approx(small_plan.trajectory.duration, abs=1e-4)
    b = view_region(browser.screenshot())
    assert [u for u in browser.requests(start) if not u.startswith(("file:", "data:"))] == []
    assert browser.errors(start) == []
    for img in (a, b):
        assert img.std() > 0.05  # not one colour
        red = (img[..., 0] > 0.45) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)  # box A
        gold = (img[..., 0] > 0.55) & (img[..., 1] > 0.4) & (img[..., 2] < 0.2)  # box B
        assert red.mean() > 1e-4 and gold.mean() > 1e-4
    moved = np.abs(a - b).max(axis=-1) > 0.1
    assert moved.mean() > 1e-3  # the arm is drawn where the samples put it


@needs_browser
@pytest.mark.slow
def test_the_browser_check_catches_errors_and_requests(page, browser, tmp_path):
    """The checks above can fail: the same page with a script error and an image from the network
    reports both, in the page and in the protocol's events (the request goes to the closed local
    proxy and fails there)."""
    _, text = page
    bad = tmp_path / "bad.html"
    bad.write_text(text.replace("</body>", '<img src="http://192.0.2.1/x.png">'
                                           "<script>setTimeout(function () { null.f(); }, 0);</script></body>"),
                   encoding="utf-8")
    start = len(browser.events)
    browser.open(bad.as_uri())
    st = browser.seek("t=0")
    assert int(st["errors"]) >= 1
    assert "http://192.0.2.1/x.png" in browser.requests(start)
    assert browser.errors(start)
