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
once. :class:`Viewer` is the testable core; :func:`serve` runs it until Ctrl-C.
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
from re0.outputs import instance_names, read_result
from re0.pictures import instance_colors, label_colors
from re0.scene.ply import read_ply
from re0.scene.types import SceneError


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
    """Rendered point size, metres (about the 2 cm spacing of ScanNet and fused clouds)."""

    top: int = 3
    """Instances a query highlights (the most similar ones)."""

    max_buttons: int = 300
    """Instances listed as buttons, highest score first (every instance stays clickable
    in the cloud and selectable by query)."""

    dim: float = 0.25
    """Brightness left to points outside the highlighted instances (0 black, 1 unchanged).
    Range: in [0, 1]."""

    def __post_init__(self) -> None:
        try:
            check_ranges(self, {"port": "in [1, 65535]", "point_size": "> 0", "top": ">= 1",
                                "max_buttons": ">= 0", "dim": "in [0, 1]"})  # fmt: skip
        except ValueError as err:
            raise SceneError(f"re0 view: {err}") from err


@dataclass
class ViewData:
    """A result folder, loaded.

    Attributes
    ----------
    scene : str
    points : (N, 3) float32
    point_instance : (N,) int32
        1..K, 0 = none.
    scores : (K,) float32
    labels : (K,) int64
        Class id per instance (0 = unknown).
    label_names : list of str
        Name of each instance's label ("" when unknown).
    rgb : (N, 3) uint8 or None
        The scan's own colours, when the cloud they belong to is at hand.
    features : (K, D) float32 or None
        L2-normalised instance embeddings, None before semantics.
    embedder : str or None
        Embedder spec recorded in ``summary.json``.
    """

    scene: str
    points: np.ndarray
    point_instance: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    label_names: list[str]
    rgb: np.ndarray | None
    features: np.ndarray | None
    embedder: str | None

    @property
    def n_instances(self) -> int:
        return int(self.scores.shape[0])


def load_result(out: Path | str) -> ViewData:
    """:func:`re0.outputs.read_result` plus the positions of the instance PLY and, where
    the cloud they belong to is at hand, the scan's own colours.

    Raises
    ------
    SceneError
        One line naming the missing or broken file.
    """
    out = Path(out)
    res = read_result(out)
    scene = res.summary.scene
    # Positions: the cloud the outputs index. The instance PLY always has them; the
    # fused PLY (mesh-free scans) or the scan's own cloud adds the scan colours.
    ply = out / f"{scene}_instances.ply"
    points, _ = read_ply(ply)
    if points.shape[0] != res.point_instance.shape[0]:
        raise SceneError(
            f"{ply}: {points.shape[0]} points, instances.npz has {res.point_instance.shape[0]}"
        )
    rgb = None
    for cand in (out / f"{scene}_fused.ply", Path(res.summary.point_cloud)):
        if cand.name and cand.is_file():
            try:
                p, c = read_ply(cand)
            except SceneError:
                continue
            if p.shape == points.shape:
                rgb = c
                break
    labels = res.labels.astype(np.int64)
    return ViewData(
        scene=scene,
        points=points.astype(np.float32),
        point_instance=res.point_instance.astype(np.int32),
        scores=res.scores.astype(np.float32),
        labels=labels,
        label_names=instance_names(labels, res.summary.instances),
        rgb=rgb,
        features=None if res.features is None else res.features.astype(np.float32),
        embedder=res.summary.embedder,
    )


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
    """

    def __init__(
        self,
        data: ViewData,
        config: ViewConfig | None = None,
        embedder: TextEmbedder | Callable[[], TextEmbedder] | None = None,
    ) -> None:
        import viser

        self.data = data
        self.config = cfg = config or ViewConfig()
        self._embedder_arg = embedder
        self._embedder: TextEmbedder | None = None
        self._lock = threading.Lock()
        self.highlighted: tuple[int, ...] = ()
        self.queries = 0
        self.server = viser.ViserServer(host="127.0.0.1", port=cfg.port, verbose=False)
        self.port = int(self.server.get_port())
        k = data.n_instances
        self._instance_rgb = instance_colors(k)[data.point_instance]
        point_label = np.r_[0, data.labels][data.point_instance]
        self._modes: dict[str, np.ndarray] = {
            "instance": self._instance_rgb,
            "label": label_colors(point_label),
        }
        if data.rgb is not None:
            self._modes["scan colours"] = data.rgb
        self._mode = "instance"
        self._build_scene()
        self._build_gui()

    # ------------------------------------------------------------------ scene

    def _build_scene(self) -> None:
        d, srv = self.data, self.server
        srv.scene.set_up_direction("+z")  # ScanNet and the package: z up
        lo, hi = d.points.min(axis=0), d.points.max(axis=0)
        centre = (lo + hi) / 2
        extent = float(np.linalg.norm(hi - lo))
        # Look down at the room from a raised corner, like the top-down quick look.
        srv.initial_camera.look_at = tuple(centre.tolist())
        srv.initial_camera.position = tuple(
            (centre + np.array([0.3, -0.42, 0.5]) * max(extent, 1.0)).tolist()
        )
        self.cloud = srv.scene.add_point_cloud(
            "/scene",
            points=d.points,
            colors=self._colors(),
            point_size=self.config.point_size,
            precision="float32",
            point_shading="flat",
        )

        @srv.scene.on_click()
        def _(event: Any) -> None:
            idx = ray_pick(
                d.points, event.ray_origin, event.ray_direction, 1.5 * self.config.point_size
            )
            inst = int(d.point_instance[idx]) if idx >= 0 else 0
            self.highlight((inst,) if inst > 0 else ())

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
        """Highlight these instances (1-based ids; empty: show all)."""
        with self._lock:
            self.highlighted = tuple(int(i) for i in ids)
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

    def _build_gui(self) -> None:
        d, gui, cfg = self.data, self.server.gui, self.config
        self._counts = np.bincount(d.point_instance, minlength=d.n_instances + 1)
        semantics = "with features" if d.features is not None else "no semantics"
        gui.add_markdown(
            f"**{d.scene}**: {d.n_instances} instances, {d.points.shape[0]:,} points ({semantics})"
        )
        mode = gui.add_dropdown("Colour by", tuple(self._modes), initial_value=self._mode)

        @mode.on_update
        def _(_: Any) -> None:
            self._mode = str(mode.value)
            self.highlight(self.highlighted)

        self._selection = gui.add_markdown(self._selection_text())
        show_all = gui.add_button("Show all")
        show_all.on_click(lambda _: self.highlight(()))

        with gui.add_folder("Query"):
            self.query_box = gui.add_text(
                "Query", "", disabled=d.features is None, hint="e.g. office chair; Enter to search"
            )
            self.search = gui.add_button("Search", disabled=d.features is None)
            self.top = gui.add_slider("Top", 1, max(1, min(20, d.n_instances)), 1,
                                      min(cfg.top, max(1, d.n_instances)))  # fmt: skip
            self.answer = gui.add_markdown(
                "Type a text and press Search."
                if d.features is not None
                else "**Semantics missing**: instances.npz has no `features`; segment "
                "with `--embedder packaged` (or `clip`) to query by text."
            )

        @self.query_box.on_update
        def _(_: Any) -> None:
            if self.query_box.value.strip():
                self.run_query(self.query_box.value)

        @self.search.on_click
        def _(_: Any) -> None:
            self.run_query(self.query_box.value)

        with gui.add_folder("Instances"):
            self.buttons = []
            for k in range(1, min(d.n_instances, cfg.max_buttons) + 1):
                b = gui.add_button(self._instance_title(k))
                b.on_click(self._select(k))
                self.buttons.append(b)
            if d.n_instances > cfg.max_buttons:
                gui.add_markdown(
                    f"... and {d.n_instances - cfg.max_buttons} more (click them in the cloud)"
                )

    def _select(self, k: int) -> Callable[[Any], None]:
        def cb(_: Any) -> None:
            self.highlight((k,))

        return cb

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
        if self.data.features is None or not text:
            return []
        try:
            vec = np.asarray(self._get_embedder().embed_texts([text]), np.float32)[0]
        except SceneError as err:
            self.answer.content = f"**Query failed**: {err}"
            return []
        if vec.shape[0] != self.data.features.shape[1]:
            self.answer.content = (
                f"**Query failed**: the text embedding has {vec.shape[0]} dimensions, "
                f"the instance features {self.data.features.shape[1]}"
            )
            return []
        ids, sims = rank(self.data.features, vec, int(self.top.value))
        hits = list(zip(ids.tolist(), sims.tolist(), strict=True))
        self.queries += 1
        self.answer.content = f"**{text}**:\n\n" + "\n".join(
            f"{i + 1}. {self._instance_title(k)} (similarity {s:.3f})"
            for i, (k, s) in enumerate(hits)
        )
        self.highlight(ids.tolist())
        return hits

    def close(self) -> None:
        self.server.stop()


def serve(
    out: Path | str,
    config: ViewConfig | None = None,
    embedder: TextEmbedder | None = None,
    ready: Callable[[Viewer], None] | None = None,
) -> None:
    """Load ``out``, start the viewer, call ``ready(viewer)``, and serve until Ctrl-C."""
    viewer = Viewer(load_result(out), config, embedder)
    if ready is not None:
        ready(viewer)
    try:
        while True:
            time.sleep(1.0)
    finally:
        viewer.close()
