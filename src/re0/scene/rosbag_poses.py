"""Camera poses from a ROS bag, at the depth images' stamps: the tf tree (``/tf`` and
``/tf_static``) from a world frame down to the camera frame, or a pose topic
(``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``...) linked to the camera by tf.

A :class:`Track` is one timed transform ``parent_T_child`` (a tf edge, or a pose topic);
:func:`track_poses` looks it up at many times at once, and a chain of tracks composes
root to leaf into camera-to-world.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

NS = 1_000_000_000


@dataclass
class Track:
    """Samples of ``parent_T_child``: times (ns, sorted), positions and xyzw quaternions.
    A static track (``/tf_static``) holds at every time."""

    parent: str
    child: str
    t: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    static: bool = False

    @property
    def name(self) -> str:
        return f"{self.parent or '?'} -> {self.child or '?'}"


@dataclass
class Samples:
    """The samples of one transform as they are read, in bag order."""

    parent: str
    child: str
    static: bool = False
    t: list[int] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)

    def add(self, t_ns: int, xyz: Iterable[float], quat: Iterable[float]) -> None:
        self.t.append(t_ns)
        self.rows.append((*xyz, *quat))

    def track(self) -> Track:
        """The samples sorted by time (a static transform keeps its last)."""
        t = np.asarray(self.t, np.int64)
        vals = np.asarray(self.rows, np.float64).reshape(-1, 7)
        order = np.argsort(t, kind="stable")
        t, vals = t[order], vals[order]
        if self.static:
            t, vals = t[-1:], vals[-1:]
        return Track(self.parent, self.child, t, vals[:, :3], vals[:, 3:], self.static)


class TrackBuilder:
    """The tf edges, keyed by child frame as tf keys them (one parent per child: a
    sample naming another parent than the first is dropped, as tf2 would be confused).
    A static transform holds for ever, so it replaces what /tf said of the edge."""

    def __init__(self) -> None:
        self._edges: dict[str, Samples] = {}

    def add(
        self,
        parent: str,
        child: str,
        t_ns: int,
        xyz: Iterable[float],
        quat: Iterable[float],
        static: bool,
    ) -> None:
        edge = self._edges.get(child)
        if edge is None or (static and not edge.static):
            edge = self._edges[child] = Samples(parent, child, static)
        elif edge.parent != parent or (edge.static and not static):
            return
        edge.add(t_ns, xyz, quat)

    def tracks(self) -> dict[str, Track]:
        return {child: edge.track() for child, edge in self._edges.items()}


def matrices(xyz: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(n, 4, 4) rigid transforms of positions and xyzw quaternions; a row whose
    quaternion is not finite or has no length gives a NaN matrix (no pose)."""
    n = xyz.shape[0]
    norm = np.linalg.norm(quat, axis=1)
    ok = np.isfinite(quat).all(axis=1) & np.isfinite(xyz).all(axis=1) & (norm > 1e-9)
    out = np.full((n, 4, 4), np.nan)
    if ok.any():
        m = np.zeros((int(ok.sum()), 4, 4))
        m[:, :3, :3] = Rotation.from_quat(quat[ok] / norm[ok, None]).as_matrix()
        m[:, :3, 3] = xyz[ok]
        m[:, 3, 3] = 1.0
        out[ok] = m
    return out


def track_poses(track: Track, t_ns: np.ndarray, gap: float, tolerance: float) -> np.ndarray:
    """``parent_T_child`` at times ``t_ns`` (n,) int64, (n, 4, 4) with NaN where none.

    A static track holds at every time. Otherwise the pose is interpolated (linear
    position, spherical rotation) between the two samples around t when they are at
    most ``gap`` seconds apart (tf2 interpolates across any gap; a long one is a lost
    track, not motion), else it is the nearest sample within ``tolerance`` seconds (an
    exact hit, or a stamp just past the ends), else there is none.
    """
    n = t_ns.size
    if track.static:
        return np.broadcast_to(matrices(track.xyz, track.quat)[0], (n, 4, 4)).copy()
    ts = track.t
    base = int(ts[0])
    # Seconds from the first sample: float64 keeps nanoseconds over days.
    s = (ts - base).astype(np.float64) / NS
    q = (t_ns - base).astype(np.float64) / NS
    hi = np.clip(np.searchsorted(s, q), 0, s.size - 1)
    lo = np.clip(hi - 1, 0, s.size - 1)
    near = np.where(np.abs(s[lo] - q) <= np.abs(s[hi] - q), lo, hi)
    found = np.abs(s[near] - q) <= tolerance
    between = (s[lo] <= q) & (q <= s[hi]) & (s[hi] - s[lo] <= gap) & (hi > lo)
    lo = np.where(between, lo, near)
    hi = np.where(between, hi, near)
    ok = found | between
    span = s[hi] - s[lo]
    alpha = np.where(span > 0, (q - s[lo]) / np.where(span > 0, span, 1.0), 0.0)
    m0 = matrices(track.xyz[lo], track.quat[lo])
    m1 = matrices(track.xyz[hi], track.quat[hi])
    ok &= np.isfinite(m0).all(axis=(1, 2)) & np.isfinite(m1).all(axis=(1, 2))
    out = np.full((n, 4, 4), np.nan)
    if ok.any():
        r0 = Rotation.from_matrix(m0[ok, :3, :3])
        r1 = Rotation.from_matrix(m1[ok, :3, :3])
        a = alpha[ok]
        rot = r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * a[:, None])
        m = np.zeros((int(ok.sum()), 4, 4))
        m[:, :3, :3] = rot.as_matrix()
        m[:, :3, 3] = m0[ok, :3, 3] * (1 - a[:, None]) + m1[ok, :3, 3] * a[:, None]
        m[:, 3, 3] = 1.0
        out[ok] = m
    return out


def chain(tracks: dict[str, Track], frame: str, top: str | None) -> tuple[list[Track], str]:
    """The tf edges from the root above ``frame`` (or from ``top``, when it is an
    ancestor) down to ``frame``, root first, and the frame they start from.

    Raises
    ------
    ValueError
        ``top`` is not an ancestor of ``frame``, or the parents loop.
    """
    edges: list[Track] = []
    seen = {frame}
    node = frame
    while node != top and node in tracks:
        edge = tracks[node]
        edges.append(edge)
        node = edge.parent
        if node in seen:
            raise ValueError(f"the tf parents of {frame!r} loop at {node!r}")
        seen.add(node)
    if top is not None and node != top:
        raise ValueError(f"{top!r} is not above {frame!r} in the tf tree (its root is {node!r})")
    return edges[::-1], node


def compose(
    edges: list[Track], t_ns: np.ndarray, gap: float, tolerance: float
) -> tuple[np.ndarray, np.ndarray]:
    """The product of the edges' transforms at each time, root first: (n, 4, 4), NaN
    where an edge has no sample, and for each time the index of the first edge without
    one (-1 where all have one). One step per edge, vectorised over the times."""
    out = np.broadcast_to(np.eye(4), (t_ns.size, 4, 4)).copy()
    first_bad = np.full(t_ns.size, -1, np.int64)
    for k, edge in enumerate(edges):
        m = track_poses(edge, t_ns, gap, tolerance)
        first_bad[(first_bad < 0) & ~np.isfinite(m).all(axis=(1, 2))] = k
        out = out @ m
    return out, first_bad
