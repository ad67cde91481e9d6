"""``re0 view OUT``: look at a segmentation in the browser (viser), with live text queries.

The server binds to 127.0.0.1 only (a result folder is private data); open the printed
address in a browser on the same machine (or forward the port over ssh). The page shows
the scene's point cloud coloured by instance and a panel with

- one button per instance (``#k label · score · points``): clicking it, or clicking a
  point of the cloud, highlights that instance (the others are dimmed);
- a colour mode (instance, label, the scan's own colours when known);
- a query box: the text is embedded with the embedder the scene was segmented with
  (``summary.json``) and compared with each instance's ``features`` (cosine); the top
  hits are highlighted and listed with their similarity. Without ``features`` in
  ``instances.npz`` the box says that semantics are missing.

Everything heavy (loading the embedder) happens on first use, so the page comes up at
once. With ``--follow`` (:attr:`ViewConfig.follow`) the page follows the folder: each
refresh (``re0 live``, a rerun of ``re0 segment``) replaces the cloud and the panel's
instances while the camera stays where the user put it (:mod:`re0.view_follow`).
:class:`Viewer` is the testable core; :func:`serve` runs it until Ctrl-C.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from re0.checks import check_ranges
from re0.pictures import instance_colors, label_colors
from re0.scene.types import SceneError
from re0.view_follow import Follower, Stamp, ViewData, load_result

__all__ = ["TextEmbedder", "ViewConfig", "ViewData", "Viewer", "load_result", "open_viewer",
           "rank", "ray_pick", "serve"]  # fmt: skip


class TextEmbedder(Protocol):
    """What the query needs of an embedder (see :mod:`re0.semantics.embedders`)."""

    def embed_texts(self, texts: Sequence[str]) -> np.ndarray: ...


@dataclass
class ViewConfig:
    """Settings of ``re0 view``."""

    port: int = 8080
    """Port on 127.0.0.1; when taken, the next free one is used (the address is printed).
    Range: in [1, 65535]."""

    point_size: float = 0.02
    """Rendered point size, metres (about the 2 cm spacing of ScanNet and fused clouds).
    Range: > 0."""

    top: int = 3
    """Instances a query highlights (the most similar ones). Range: >= 1."""

    max_buttons: int = 300
    """Instances listed as buttons, highest score first (every instance stays clickable
    in the cloud and selectable by query). Range: >= 0."""

    dim: float = 0.25
    """Brightness left to points outside the highlighted instances (0 black, 1 unchanged).
    Range: in [0, 1]."""

    follow: bool = False
    """Reload the cloud and the instances whenever OUT is refreshed (re0 live, a rerun of
    re0 segment), leaving the camera where it is; waits for OUT/summary.json when there
    is none yet."""

    poll: float = 0.5
    """Seconds between two looks at OUT/summary.json when following. Range: in [0.05, 60]."""

    def __post_init__(self) -> None:
        try:
            check_ranges(self, {"port": "in [1, 65535]", "point_size": "> 0", "top": ">= 1",
                                "max_buttons": ">= 0", "dim": "in [0, 1]",
                                "poll": "in [0.05, 60]"})  # fmt: skip
        except ValueError as err:
            raise SceneError(f"re0 view: {err}") from err


def rank(features: np.ndarray, text: np.ndarray, top: int) -> tuple[np.ndarray, np.ndarray]:
    """Instance ids (1-based) and cosine similarities of the ``top`` best matches
    (:func:`re0.semantics.labels.rank_features`, which ``re0 query`` ranks by too)."""
    from re0.semantics.labels import rank_features

    if top <= 0:  # the viewer's "no hits" (rank_features reads 0 as "all")
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    rows, sims = rank_features(features, text, top)
    return rows + 1, sims


def ray_pick(
    points: np.ndarray, origin: Sequence[float], direction: Sequence[float], radius: float
) -> int:
    """Index of the point nearest the camera among those within ``radius`` of the ray,
    -1 if none (vectorised over all points)."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / max(float(np.linalg.norm(d)), 1e-12)
    rel = points.astype(np.float64) - o
    along = rel @ d
    off = np.linalg.norm(rel - along[:, None] * d, axis=1)
    ok = (along > 0) & (off <= radius)
    if not ok.any():
        return -1
    cand = np.flatnonzero(ok)
    return int(cand[np.argmin(along[cand])])


class Viewer:
    """A viser server showing one result folder.

    Parameters
    ----------
    data : ViewData
    config : ViewConfig, optional
    embedder : TextEmbedder or callable returning one, optional
        What embeds query texts; default: ``make_embedder(data.embedder)`` on first use.

    Attributes
    ----------
    highlighted : tuple of int
        Instance ids highlighted now (empty: all shown in their colours).
    port : int
        The port actually bound.
    refreshes : int
        Results shown after the first one (:meth:`update`).
    loaded_at : float
        When the result shown was loaded (``time.time()``).
    """

    def __init__(
        self,
        data: ViewData,
        config: ViewConfig | None = None,
        embedder: TextEmbedder | Callable[[], TextEmbedder] | None = None,
    ) -> None:
        import viser

        self.config = cfg = config or ViewConfig()
        self._embedder_arg = embedder
        self._embedder: TextEmbedder | None = None
        # Reentrant: a refresh re-applies the highlight and the query through the same
        # methods the page's callbacks call, on the follower's thread.
        self._lock = threading.RLock()
        self.highlighted: tuple[int, ...] = ()
        self._query: str | None = None  # the query whose hits are highlighted, if any
        self.queries = 0
        self.refreshes = 0
        self.loaded_at = time.time()
        self._follower: Follower[ViewData] | None = None
        self._top_wanted = cfg.top
        self.server = viser.ViserServer(host="127.0.0.1", port=cfg.port, verbose=False)
        self.port = int(self.server.get_port())
        self._mode = "instance"
        self._set_data(data)
        self._build_scene()
        self._build_gui()

    def _set_data(self, data: ViewData) -> None:
        self.data = data
        self._instance_rgb = instance_colors(data.n_instances)[data.point_instance]
        point_label = np.r_[0, data.labels][data.point_instance]
        self._modes: dict[str, np.ndarray] = {
            "instance": self._instance_rgb,
            "label": label_colors(point_label),
        }
        if data.rgb is not None:
            self._modes["scan colours"] = data.rgb
        if self._mode not in self._modes:
            self._mode = "instance"
        self._counts = np.bincount(data.point_instance, minlength=data.n_instances + 1)

    # ------------------------------------------------------------------ scene

    def _build_scene(self) -> None:
        d, srv = self.data, self.server
        srv.scene.set_up_direction("+z")  # ScanNet and the package: z up
        lo, hi = d.points.min(axis=0), d.points.max(axis=0)
        centre = (lo + hi) / 2
        extent = float(np.linalg.norm(hi - lo))
        # Look down at the room from a raised corner, like the top-down quick look. Set
        # once: a refresh leaves the camera (and this "Reset View" target) alone.
        srv.initial_camera.look_at = tuple(centre.tolist())
        srv.initial_camera.position = tuple(
            (centre + np.array([0.3, -0.42, 0.5]) * max(extent, 1.0)).tolist()
        )
        self._add_cloud()

        @srv.scene.on_click()
        def _(event: Any) -> None:
            with self._lock:  # the data of one result, even while a refresh swaps it
                d = self.data
                idx = ray_pick(
                    d.points, event.ray_origin, event.ray_direction, 1.5 * self.config.point_size
                )
                inst = int(d.point_instance[idx]) if idx >= 0 else 0
                self.highlight((inst,) if inst > 0 else ())

    def _add_cloud(self) -> None:
        # The same name replaces the node in one message (points and colours of one
        # result together); the camera is the browser's and is not touched.
        self.cloud: Any = self.server.scene.add_point_cloud(
            "/scene",
            points=self.data.points,
            colors=self._colors(),
            point_size=self.config.point_size,
            precision="float32",
            point_shading="flat",
        )

    def _colors(self) -> np.ndarray:
        base = self._modes[self._mode]
        if not self.highlighted:
            return base
        on = np.isin(self.data.point_instance, np.asarray(self.highlighted, np.int32))
        dimmed = (base.astype(np.float32) * self.config.dim + 255 * 0.15).astype(np.uint8)
        # Highlighted points always in their instance colour: a label or scan colour
        # would not stand out.
        return np.where(on[:, None], self._instance_rgb, dimmed)

    def highlight(self, ids: Sequence[int]) -> None:
        """Highlight these instances (1-based ids; empty: show all; ids beyond the
        result's instances are left out)."""
        with self._lock:
            self._query = None
            self._show(ids)

    def _show(self, ids: Sequence[int]) -> None:
        k = self.data.n_instances
        # A click or query may have been computed on the result a refresh just replaced.
        self.highlighted = tuple(int(i) for i in ids if 1 <= int(i) <= k)
        if self.cloud is not None:  # None while a refresh builds the new one
            self.cloud.colors = self._colors()
        self._selection.content = self._selection_text()

    # ------------------------------------------------------------------ GUI

    def _instance_title(self, k: int) -> str:
        d = self.data
        name = d.label_names[k - 1] or "unlabelled"
        n = int(self._counts[k])
        return f"#{k} {name} · {d.scores[k - 1]:.2f} · {n} pts"

    def _selection_text(self) -> str:
        if not self.highlighted:
            return "**Highlighted:** none (all instances shown)"
        return "**Highlighted:** " + ", ".join(self._instance_title(k) for k in self.highlighted)

    def _header_text(self) -> str:
        d = self.data
        semantics = "with features" if d.features is not None else "no semantics"
        frames = "" if d.frames is None else f", {d.frames} frames"
        text = (
            f"**{d.scene}**: {d.n_instances} instances, {d.points.shape[0]:,} points{frames} "
            f"({semantics})"
        )
        if self._follower is not None:
            when = time.strftime("%H:%M:%S", time.localtime(self.loaded_at))
            text += f"\n\nFollowing `{self._follower.out}`: " + (
                f"refreshed at {when} ({self.refreshes} refresh{'es' * (self.refreshes > 1)})"
                if self.refreshes
                else f"loaded at {when}, no refresh yet"
            )
        return text

    def _build_gui(self) -> None:
        gui = self.server.gui
        self._header = gui.add_markdown(self._header_text())
        self._mode_box: Any = gui.add_dropdown(
            "Colour by", tuple(self._modes), initial_value=self._mode
        )
        mode = self._mode_box

        @mode.on_update
        def _(_: Any) -> None:
            with self._lock:
                self._mode = str(mode.value) if mode.value in self._modes else "instance"
                self._show(self.highlighted)

        self._selection = gui.add_markdown(self._selection_text())
        show_all = gui.add_button("Show all")
        show_all.on_click(lambda _: self.highlight(()))

        with gui.add_folder("Query"):
            self.query_box = gui.add_text("Query", "", hint="e.g. office chair; Enter to search")
            self.search = gui.add_button("Search")
            self.top: Any = gui.add_slider("Top", 1, 1, 1, 1)  # range, value: _update_gui
            self.answer = gui.add_markdown("")

        @self.query_box.on_update
        def _(_: Any) -> None:
            if self.query_box.value.strip():
                self.run_query(self.query_box.value)

        @self.search.on_click
        def _(_: Any) -> None:
            self.run_query(self.query_box.value)

        @self.top.on_update
        def _(event: Any) -> None:
            if event.client is not None:  # the user's choice, kept across refreshes
                self._top_wanted = int(self.top.value)

        self._instances = gui.add_folder("Instances")
        self.buttons: list[Any] = []
        self._more: Any = None
        self._update_gui()

    def _update_gui(self) -> None:
        """Bring the panel to ``self.data`` (built once; a refresh changes it in place,
        so the page keeps its layout and open folders)."""
        d, gui, cfg = self.data, self.server.gui, self.config
        self._header.content = self._header_text()
        self._mode_box.options = tuple(self._modes)
        self._mode_box.value = self._mode
        self.query_box.disabled = self.search.disabled = d.features is None
        top_max = max(1, min(20, d.n_instances))
        self.top.max = top_max
        self.top.value = min(self._top_wanted, top_max)
        self.answer.content = (
            "Type a text and press Search."
            if d.features is not None
            else "**Semantics missing**: instances.npz has no `features`; segment "
            "with `--embedder packaged` (or `clip`) to query by text."
        )
        # Button k is instance k's, whichever result: relabel those kept, add or remove
        # the difference (the click callbacks stay bound to their k).
        shown = min(d.n_instances, cfg.max_buttons)
        for b in self.buttons[shown:]:
            b.remove()
        del self.buttons[shown:]
        for k, b in enumerate(self.buttons, 1):
            b.label = self._instance_title(k)
        if self._more is not None:
            self._more.remove()
            self._more = None
        with self._instances:
            for k in range(len(self.buttons) + 1, shown + 1):
                b = gui.add_button(self._instance_title(k))
                b.on_click(self._select(k))
                self.buttons.append(b)
            if d.n_instances > cfg.max_buttons:
                self._more = gui.add_markdown(
                    f"... and {d.n_instances - cfg.max_buttons} more (click them in the cloud)"
                )

    def _select(self, k: int) -> Callable[[Any], None]:
        def cb(_: Any) -> None:
            self.highlight((k,))

        return cb

    # ------------------------------------------------------------------ refresh

    def update(self, data: ViewData) -> None:
        """Show ``data`` instead (a refreshed folder): the cloud and the panel follow it,
        the camera stays. An active query is run again on the new instances; a highlight
        stays if its ids all still exist, else it is cleared."""
        with self._lock:
            if data.embedder != self.data.embedder and self._embedder_arg is None:
                self._embedder = None  # features of another embedder: made on next use
            query, ids = self._query, self.highlighted
            self.cloud = None  # replaced below, with the colours of the final highlight
            self._set_data(data)
            self.refreshes += 1
            self.loaded_at = time.time()
            try:
                self._update_gui()
                if not (query is not None and self.run_query(query)):
                    keep = query is None and all(k <= data.n_instances for k in ids)
                    self.highlight(ids if keep else ())
            finally:  # whatever failed in the panel, the page shows the new cloud
                self._add_cloud()

    def follow(self, out: Path | str, since: Stamp | None = None) -> Follower[ViewData]:
        """Show each refresh of ``out`` (:meth:`update`), polled every ``config.poll``
        seconds on a background thread; ``since``: the ``summary.json`` stamp of the
        result shown (None: read ``out`` again at the first poll)."""
        if self._follower is not None:
            self._follower.stop()
        self._follower = Follower(
            Path(out), load_result, self.update, interval=self.config.poll, since=since
        )
        with self._lock:
            self._header.content = self._header_text()
        return self._follower.start()

    # ------------------------------------------------------------------ query

    def _get_embedder(self) -> TextEmbedder:
        if self._embedder is None:
            arg = self._embedder_arg
            if arg is None:
                if self.data.embedder is None:
                    raise SceneError("summary.json does not say which embedder made the features")
                from re0.semantics.embedders import make_embedder

                made = make_embedder(self.data.embedder)
                if made is None:
                    raise SceneError(f"embedder {self.data.embedder!r} cannot embed texts")
                self._embedder = made
            elif hasattr(arg, "embed_texts"):
                self._embedder = arg
            else:
                self._embedder = arg()
        assert self._embedder is not None
        return self._embedder

    def run_query(self, text: str) -> list[tuple[int, float]]:
        """Embed ``text``, highlight the top instances, and list them in the panel.

        Returns
        -------
        list of (instance id, cosine similarity), best first; empty when semantics are
        missing or the text is empty.
        """
        text = text.strip()
        with self._lock:  # rank and highlight on one result, even while refreshed
            features = self.data.features
            if features is None or not text:
                return []
            try:
                vec = np.asarray(self._get_embedder().embed_texts([text]), np.float32)[0]
            except SceneError as err:
                self.answer.content = f"**Query failed**: {err}"
                return []
            if vec.shape[0] != features.shape[1]:
                self.answer.content = (
                    f"**Query failed**: the text embedding has {vec.shape[0]} dimensions, "
                    f"the instance features {features.shape[1]}"
                )
                return []
            ids, sims = rank(features, vec, int(self.top.value))
            hits = list(zip(ids.tolist(), sims.tolist(), strict=True))
            self.queries += 1
            self.answer.content = f"**{text}**:\n\n" + "\n".join(
                f"{i + 1}. {self._instance_title(k)} (similarity {s:.3f})"
                for i, (k, s) in enumerate(hits)
            )
            self._show(ids.tolist())
            self._query = text
            return hits

    def close(self) -> None:
        if self._follower is not None:
            self._follower.stop()
        self.server.stop()


def open_viewer(
    out: Path | str,
    config: ViewConfig | None = None,
    embedder: TextEmbedder | None = None,
    stop: threading.Event | None = None,
) -> Viewer | None:
    """A :class:`Viewer` of ``out``. With ``config.follow`` it waits for the folder's
    first complete result (None when ``stop`` is set first) and follows its refreshes;
    without, a missing or broken folder is the one-line SceneError of :func:`load_result`."""
    cfg = config or ViewConfig()
    out = Path(out)
    if not cfg.follow:
        return Viewer(load_result(out), cfg, embedder)
    first: list[ViewData] = []
    waiter = Follower(out, load_result, first.append, interval=cfg.poll)
    if not waiter.wait_first(stop):
        return None
    viewer = Viewer(first[0], cfg, embedder)
    viewer.follow(out, since=waiter.since).warned.update(waiter.warned)
    return viewer


def serve(
    out: Path | str,
    config: ViewConfig | None = None,
    embedder: TextEmbedder | None = None,
    ready: Callable[[Viewer], None] | None = None,
    stop: threading.Event | None = None,
) -> None:
    """:func:`open_viewer`, call ``ready(viewer)``, and serve until Ctrl-C (or ``stop``)."""
    stop = stop or threading.Event()
    viewer = open_viewer(out, config, embedder, stop)
    if viewer is None:
        return
    try:
        if ready is not None:
            ready(viewer)
        while not stop.wait(1.0):
            pass
    finally:
        viewer.close()
