"""``re0 view``: loading a result folder, ranking, picking, and the page itself in a real
headless browser (Debian's chromium driven by Playwright; no browser download).

The browser test writes a result folder of four box-shaped instances with synthetic
``features`` (one axis each) and a toy text embedder that maps a word to its axis, so
it needs no model: the page must load, the cloud must render (the screenshot is not
blank), a click on an instance's button highlights it, and a query highlights another.

``--follow``: a folder rewritten the way ``re0.outputs`` commits (staged, summary.json
last) is shown anew with the highlight or the query applied again; a refresh whose read
fails keeps the old result and says so once; a missing folder is waited for; in the
browser, a refresh leaves the camera where it was.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest

from re0.outputs import Summary, write_segmentation
from re0.scene.types import SceneError
from re0.view import ViewConfig, Viewer, load_result, rank, ray_pick, serve
from re0.view_follow import summary_stamp

CHROMIUM = Path("/usr/bin/chromium")
WORDS = ("chair", "table", "door", "cabinet")


class ToyEmbedder:
    """A word -> its axis in R^4 (unknown words: the mean direction)."""

    def embed_texts(self, texts: Sequence[str]) -> np.ndarray:
        out = np.full((len(texts), len(WORDS)), 0.5, np.float32)
        for i, t in enumerate(texts):
            for j, w in enumerate(WORDS):
                if w in t.lower():
                    out[i] = np.eye(len(WORDS), dtype=np.float32)[j]
        return out


def _boxes(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Four 1 m boxes of points on a floor (instance 1..4) and the floor (no instance)."""
    pts, inst = [], []
    for k, (x, y) in enumerate([(0, 0), (2, 0), (0, 2), (2, 2)], 1):
        p = rng.uniform(0, 1, (3000, 3)) + [x, y, 0]
        pts.append(p)
        inst.append(np.full(3000, k))
    floor = np.c_[rng.uniform(-0.5, 3.5, (4000, 2)), np.zeros(4000)]
    pts.append(floor)
    inst.append(np.zeros(4000, int))
    return np.concatenate(pts).astype(np.float32), np.concatenate(inst).astype(np.int32)


def write_result(out: Path, features: bool = True, n: int = 4) -> Path:
    """The boxes as a result folder, the first ``n`` of them instances (the others part
    of the floor), written (or rewritten) as ``re0 segment`` writes it."""
    points, inst = _boxes(np.random.default_rng(0))
    inst[inst > n] = 0
    arrays = {"frame_ids": np.arange(3 + n, dtype=np.int32)}
    if features:
        arrays["features"] = np.eye(4, dtype=np.float32)[:n]
    counts = {"instances": n, "frames": 3 + n}
    summary = Summary(scene="boxes", semantics={"embedder": "toy"}, counts=counts)
    write_segmentation(out, "boxes", points, inst, np.array([0.9, 0.8, 0.7, 0.6][:n]),
                       np.array([2, 4, 5, 7][:n]), arrays, summary)  # fmt: skip
    return out


def test_load_result_rank_and_pick(tmp_path: Path) -> None:
    d = load_result(write_result(tmp_path / "out"))
    assert d.scene == "boxes" and d.n_instances == 4 and d.embedder == "toy"
    assert d.label_names == ["chair", "table", "door", "cabinet"]
    assert d.features is not None and d.rgb is None
    ids, sims = rank(d.features, ToyEmbedder().embed_texts(["a door"])[0], 2)
    assert ids[0] == 3 and sims[0] == pytest.approx(1.0)
    # A ray straight down onto box 2 picks one of its points (the top-most).
    idx = ray_pick(d.points, (2.5, 0.5, 5.0), (0, 0, -1), 0.05)
    assert d.point_instance[idx] == 2
    assert ray_pick(d.points, (9, 9, 5), (0, 0, 1), 0.05) == -1


def test_label_names_from_the_semantics_summary(tmp_path: Path) -> None:
    out = write_result(tmp_path / "out")
    summary = json.loads((out / "summary.json").read_text())
    summary["semantics"] = {"embedder": "clip:tiny"}
    summary["instances"] = [{"id": i, "name": n} for i, n in enumerate("abcd", 1)]
    (out / "summary.json").write_text(json.dumps(summary))
    d = load_result(out)
    assert d.label_names == ["a", "b", "c", "d"] and d.embedder == "clip:tiny"


def test_load_result_errors(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="summary.json: missing"):
        load_result(tmp_path)
    out = write_result(tmp_path / "out")
    (out / "boxes_instances.ply").unlink()
    with pytest.raises(SceneError, match="boxes_instances.ply"):
        load_result(out)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_viewer_without_features_says_semantics_missing(tmp_path: Path) -> None:
    v = Viewer(load_result(write_result(tmp_path / "out", features=False)),
               ViewConfig(port=_free_port()))  # fmt: skip
    try:
        assert v.query_box.disabled and "Semantics missing" in v.answer.content
        assert v.run_query("chair") == []
        v.highlight((2,))
        assert v.highlighted == (2,) and "#2 table" in v._selection.content
    finally:
        v.close()


def test_view_cli_rejects_a_non_result(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from re0.cli import main

    assert main(["view", str(tmp_path), "--port", str(_free_port())]) == 2
    assert "summary.json: missing" in capsys.readouterr().err
    assert main(["view", str(tmp_path), "--follow", "--poll", "0"]) == 2
    assert "poll = 0.0: must be in [0.05, 60]" in capsys.readouterr().err


def test_view_cli_passes_follow(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import re0.view
    from re0.cli import main

    seen: list[ViewConfig] = []
    monkeypatch.setattr(re0.view, "serve", lambda out, config, ready: seen.append(config))
    assert main(["view", str(tmp_path), "--follow", "--poll", "0.2"]) == 0
    assert seen[0].follow and seen[0].poll == 0.2


# --------------------------------------------------------------------------------------
# --follow


def _refreshed(v: Viewer, n: int) -> bool:
    """Wait until ``v`` has counted ``n`` refreshes and applied the last in full (an
    update holds the viewer's lock from its count to its new cloud)."""
    seen = _wait(lambda: v.refreshes >= n, 30)
    with v._lock:
        return seen and v.refreshes == n


def test_viewer_follows_a_rewritten_folder(tmp_path: Path) -> None:
    out = write_result(tmp_path / "out")
    v = Viewer(load_result(out), ViewConfig(port=_free_port(), top=1, poll=0.05),
               embedder=ToyEmbedder())  # fmt: skip
    try:
        v.follow(out, since=summary_stamp(out))
        assert "no refresh yet" in v._header.content and "7 frames" in v._header.content
        v.highlight((2,))
        # A highlight whose instance is still there stays.
        write_result(out, n=3)
        assert _refreshed(v, 1), "the refresh was not noticed"
        assert v.data.n_instances == 3 and len(v.buttons) == 3 and v.highlighted == (2,)
        assert "3 instances" in v._header.content and "6 frames" in v._header.content
        assert "refreshed at" in v._header.content and v.cloud.points.shape == (16000, 3)
        # An active query runs again on the next result (its best hit changed).
        assert v.run_query("a door") == [(3, pytest.approx(1.0))]
        write_result(out, n=2)
        assert _refreshed(v, 2)
        assert v.queries == 2 and v.highlighted == (1,) and len(v.buttons) == 2
        # A highlight of an instance the next result lacks is cleared.
        v.highlight((2,))
        write_result(out, n=1, features=False)
        assert _refreshed(v, 3)
        assert v.highlighted == () and v.query_box.disabled and v.top.max == 1
        assert v.buttons[0].label.startswith("#1 chair")
    finally:
        v.close()


def test_a_failed_read_keeps_the_old_result_then_takes_the_next(tmp_path: Path) -> None:
    out = write_result(tmp_path / "out")
    nxt = write_result(tmp_path / "next", n=2)
    v = Viewer(load_result(out), ViewConfig(port=_free_port(), poll=0.05))
    try:
        warned: list[str] = []
        follower = v.follow(out, since=summary_stamp(out))
        follower.warn = warned.append
        # A refresh whose instances.npz is cut short (a damaged file): the old result stays,
        # one warning says why, however many polls fail on it.
        good = (nxt / "instances.npz").read_bytes()
        (out / "instances.npz").write_bytes(good[: len(good) // 2])
        shutil.copy(nxt / "summary.json", out / "summary.tmp")
        os.replace(out / "summary.tmp", out / "summary.json")
        assert _wait(lambda: len(warned) == 1, 30), "the failed read was not reported"
        assert "instances.npz" in warned[0] and "showing the previous result" in warned[0]
        time.sleep(0.5)  # ten more polls on the damaged file
        assert v.data.n_instances == 4 and v.refreshes == 0 and len(warned) == 1
        # Fixed: the next poll takes it, without a refresh of summary.json.
        (out / "instances.npz").write_bytes(good)
        assert _refreshed(v, 1) and v.data.n_instances == 2 and len(warned) == 1
    finally:
        v.close()


def test_follow_waits_for_a_missing_folder(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "later" / "out"
    cfg = ViewConfig(port=_free_port(), follow=True, poll=0.05)
    stop, ready = threading.Event(), threading.Event()
    viewers: list[Viewer] = []

    def on_ready(v: Viewer) -> None:
        viewers.append(v)
        ready.set()

    t = threading.Thread(target=serve, args=(out, cfg), kwargs={"ready": on_ready, "stop": stop})
    t.start()
    try:
        err = ""

        def waiting() -> bool:
            nonlocal err
            err += capsys.readouterr().err
            return "waiting for" in err

        assert _wait(waiting, 30), err
        time.sleep(0.3)  # polls on the missing folder say nothing more
        write_result(out, n=3)
        assert ready.wait(30), "the folder's first result was not loaded"
        assert viewers[0].data.n_instances == 3
        write_result(out, n=2)  # and it follows on from there
        assert _wait(lambda: viewers[0].data.n_instances == 2, 30)
    finally:
        stop.set()
        t.join(30)
    err += capsys.readouterr().err
    assert err == f"re0 view: waiting for {out / 'summary.json'} ...\n", err
    assert not t.is_alive()


# --------------------------------------------------------------------------------------
# The page in headless chromium


@pytest.fixture
def page_of() -> Iterator[Callable[[int], object]]:
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium missing (apt-get install chromium; see README)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM),
            headless=True,
            # Software WebGL: headless chromium has no GPU here.
            args=[
                "--no-sandbox",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                "--ignore-gpu-blocklist",
                "--disable-background-networking",
                "--disable-component-update",
                "--no-first-run",
            ],  # fmt: skip
        )

        def open_page(port: int) -> object:
            page = browser.new_page(viewport={"width": 1000, "height": 700})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("canvas", timeout=90_000)
            return page

        try:
            yield open_page
        finally:
            browser.close()


def _canvas(page: object) -> np.ndarray:
    """The 3D view (left of the panel, below the toasts) of a screenshot, as RGB."""
    from PIL import Image

    png = page.screenshot()  # type: ignore[attr-defined]
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)
    return img[220:680, 20:640]


def _colourful(img: np.ndarray) -> float:
    """Fraction of saturated pixels (instance colours; background and UI are grey)."""
    return float(((img.max(axis=2) - img.min(axis=2)) > 60).mean())


def _keep(page: object, name: str) -> None:
    """Save a full screenshot to $RE0_VIEW_SHOTS/<name>.png, when set (to look at)."""
    if folder := os.environ.get("RE0_VIEW_SHOTS"):
        page.screenshot(path=str(Path(folder) / f"{name}.png"))  # type: ignore[attr-defined]


def _wait(cond: Callable[[], bool], timeout: float = 90.0) -> bool:
    """Poll ``cond`` until it holds; the bound is generous (software rendering on two
    loaded cores can take tens of seconds), a passing test returns at once."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        time.sleep(0.2)
    return cond()


def _settled(page: object) -> np.ndarray:
    """The canvas once two screenshots in a row agree (the cloud may arrive in chunks)."""
    last = [_canvas(page)]

    def same() -> bool:
        now = _canvas(page)
        done = bool(np.abs(now - last[0]).mean() < 0.5)
        last[0] = now
        return done

    assert _wait(same), "the view never stopped changing"
    return last[0]


def test_browser_renders_highlights_and_queries(
    tmp_path: Path, page_of: Callable[[int], object]
) -> None:
    viewer = Viewer(load_result(write_result(tmp_path / "out")),
                    ViewConfig(port=_free_port(), top=1, point_size=0.05),
                    embedder=ToyEmbedder())  # fmt: skip
    try:
        page = page_of(viewer.port)
        # The cloud arrives over the websocket after the page: wait until it is drawn.
        assert _wait(lambda: _colourful(_canvas(page)) > 0.02), "point cloud not rendered"
        shot_all = _settled(page)
        assert shot_all.std() > 20  # not blank
        _keep(page, "all")

        # Click the panel entry of instance 2: it, and only it, is highlighted.
        page.get_by_role("button", name="#2 table").click()  # type: ignore[attr-defined]
        assert _wait(lambda: viewer.highlighted == (2,))
        assert _wait(lambda: _colourful(_canvas(page)) < 0.8 * _colourful(shot_all))
        shot_two = _settled(page)
        _keep(page, "clicked")

        # A query for "door" highlights instance 3 instead.
        # viser's label "for" points at no element: find the input in the label's row.
        row = "xpath=//label[normalize-space()='Query']/ancestor::div[.//input][1]//input"
        box = page.locator(row)  # type: ignore[attr-defined]
        box.fill("a door")
        page.get_by_role("button", name="Search").click()  # type: ignore[attr-defined]
        assert _wait(lambda: viewer.highlighted == (3,)), viewer.highlighted
        assert _wait(lambda: np.abs(_canvas(page) - shot_two).mean() > 1.0)
        assert _wait(lambda: page.get_by_text("similarity 1.000").count() > 0)  # type: ignore[attr-defined]
        _keep(page, "query")
        summary = json.loads((tmp_path / "out" / "summary.json").read_text())
        assert summary["scene"] == "boxes"
    finally:
        viewer.close()


def test_browser_keeps_the_camera_through_a_refresh(
    tmp_path: Path, page_of: Callable[[int], object]
) -> None:
    out = write_result(tmp_path / "out")
    viewer = Viewer(load_result(out), ViewConfig(port=_free_port(), point_size=0.05, poll=0.1))
    try:
        viewer.follow(out, since=summary_stamp(out))
        page = page_of(viewer.port)
        assert _wait(lambda: _colourful(_canvas(page)) > 0.02), "point cloud not rendered"
        assert _wait(lambda: len(viewer.server.get_clients()) == 1)
        client = next(iter(viewer.server.get_clients().values()))

        def position() -> np.ndarray | None:
            try:  # viser asserts until the browser has reported its camera
                return np.array(client.camera.position)
            except AssertionError:
                return None

        assert _wait(lambda: position() is not None), "the page never reported its camera"
        reports: list[np.ndarray] = []
        client.camera.on_update(lambda cam: reports.append(np.array(cam.position)))
        # The user pans away from the initial view (set from here, as a drag would).
        moved = np.array(client.camera.position) + [0.8, 0.6, 0.0]
        client.camera.position = moved
        assert _wait(lambda: any(np.allclose(r, moved, atol=1e-3) for r in reports))
        before = _settled(page)
        _keep(page, "follow_before")
        n_reports = len(reports)

        write_result(out, n=2)  # boxes 3 and 4 become floor: the picture changes
        assert _wait(lambda: viewer.refreshes == 1), "the refresh was not noticed"
        assert _wait(lambda: np.abs(_canvas(page) - before).mean() > 1.0), "not redrawn"
        _settled(page)
        _keep(page, "follow_after")
        assert np.allclose(client.camera.position, moved, atol=1e-3), client.camera.position
        assert all(np.allclose(r, moved, atol=1e-3) for r in reports[n_reports:])
    finally:
        viewer.close()
