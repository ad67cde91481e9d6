"""The settings of a live run (``re0 live``, :class:`re0.live.Segmenter`): the ``live``
section of :class:`re0.config.RunConfig`."""

from __future__ import annotations

from dataclasses import dataclass

from re0.checks import check_ranges


@dataclass
class LiveConfig:
    """How a live run (``re0 live``, :class:`Segmenter`) takes its frames and refreshes."""

    every_s: float = 5.0
    """``re0 live`` rewrites OUT (atomically, a snapshot without semantics) every this
    many seconds while frames arrive; 0: only at the end. Range: >= 0."""

    every_frames: int = 0
    """... and after every this many lifted frames; 0: by time only. Range: >= 0."""

    poll_s: float = 0.5
    """How often ``re0 live`` lists a growing folder for new frames, in seconds. A frame
    counts once its colour, depth and pose files all exist and kept their size and time
    over one poll (a file being written is never read). Range: > 0."""

    revisit: tuple[float, float] | None = None
    """(metres, degrees): skip a frame whose camera is within both of a frame already
    lifted. A robot circling one room then keeps a bounded number of frames (and so of
    observations in memory); None lifts every frame given. Range: > 0."""

    batch: bool = True
    """Group frames as the mask provider prefers (``sam`` tiles several frames into one
    encoder run): the same masks as the offline run, at the cost of a frame waiting for
    its batch-mates; False runs each frame alone, at once."""

    relift: bool = True
    """Without a cloud: :meth:`~re0.live.Segmenter.finish` lifts the kept frames again
    onto the final (offline-fused) cloud, reading each again, so the final outputs are
    ``re0 segment``'s on those frames; False finishes on the votes cast on the cloud as
    it grew (no second pass; snapshots always use those)."""

    def __post_init__(self) -> None:
        check_ranges(
            self, {"every_s": ">= 0", "every_frames": ">= 0", "poll_s": "> 0", "revisit": "> 0"}
        )
