"""The one artefact schema: atomic outputs, zarr v3 frame stores, and readers with clear errors.

Every stage output is written into a temporary sibling (``.<name>.tmp-<pid>``) and renamed into
place when complete (:func:`atomic_dir`, :func:`atomic_file`), so a killed stage never leaves a
half-written output that looks complete; stale temporaries are removed by the next run.

Frame stores (stereo, features, ground truth, predictions) are zarr v3 groups holding arrays
shaped ``(frame, channel, y, x)`` (or ``(frame, y, x)``) with ``dimension_names``, one frame per
chunk, many frames per shard, and self-describing attributes (channel names, units, A, scale,
intrinsics, poses, source, params). They open with plain ``zarr`` and ``xarray.open_zarr``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from meshedup.core.errors import InputError

DIMS_FCYX = ("frame", "channel", "y", "x")
DIMS_FYX = ("frame", "y", "x")

# Storage codec of every frame array: Blosc lz4 (byte shuffle) measured ~4.5x faster to write
# than zstd-3 here for ~20 % larger shards; a format choice, not a tunable.
CODEC = {"cname": "lz4", "clevel": 5}


class StoreError(InputError):
    """A store or file that is missing, corrupt or of the wrong schema; the message names it."""


# ----------------------------------------------------------------------------- atomic outputs
def _tmp_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def clean_stale(path: Path) -> None:
    """Remove temporaries left by killed runs of the stage that writes ``path``."""
    for stale in Path(path).parent.glob(f".{Path(path).name}.tmp-*"):
        _remove(stale)


@contextlib.contextmanager
def atomic_dir(path: Path | str) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` only if the block completes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    tmp = _tmp_sibling(path)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if path.exists():
        _remove(path)
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_file(path: Path | str) -> Iterator[Path]:
    """Yield a temporary file path that replaces ``path`` only if the block completes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    tmp = _tmp_sibling(path)
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    os.replace(tmp, path)


def write_json(path: Path | str, obj: Any) -> None:
    """Write JSON atomically (sorted keys, so reruns are byte-identical)."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def jsonable(obj: Any) -> Any:
    """Round-trip through JSON so numpy values become plain attribute types."""
    return json.loads(json.dumps(obj, default=_json_default))


# ----------------------------------------------------------------------------- frame stores
class FrameWriter:
    """Streams frames into one zarr array, a shard at a time (memory: one shard of frames).

    Args:
        group: an open zarr group (writable).
        name: array name.
        n_frames: total frames.
        frame_shape: shape of one frame, ``(C, H, W)`` or ``(H, W)``.
        shard_frames: frames per shard (chunk = one frame).
        attributes: array attributes (e.g. ``channels``, ``units``).
        dtype: element type (``float32`` rasters, ``int32`` ids, ``uint8`` masks).
        dims: dimension names (default ``DIMS_FCYX`` / ``DIMS_FYX`` by rank); an array whose
            channel axis differs in length from another array's needs its own name.
        fill_value: value of never-written elements.
    """

    def __init__(self, group: Any, name: str, n_frames: int, frame_shape: Sequence[int],
                 shard_frames: int, attributes: dict[str, Any] | None = None,
                 dtype: str = "float32", dims: Sequence[str] | None = None,
                 fill_value: float = 0) -> None:
        import zarr
        from zarr.codecs import BloscCodec

        frame_shape = tuple(int(s) for s in frame_shape)
        dims = tuple(dims) if dims else (DIMS_FCYX if len(frame_shape) == 3 else DIMS_FYX)
        if len(dims) != len(frame_shape) + 1:
            raise ValueError(f"{name}: {len(dims)} dimension names for {len(frame_shape) + 1} axes")
        shard = max(1, min(int(shard_frames), n_frames))
        self.array = zarr.create_array(
            group.store_path.store, name=f"{group.path}/{name}".strip("/"),
            shape=(n_frames, *frame_shape), dtype=dtype, chunks=(1, *frame_shape),
            shards=(shard, *frame_shape), compressors=BloscCodec(**CODEC),
            dimension_names=dims, attributes=jsonable(attributes or {}), fill_value=fill_value,
        )
        self.n_frames, self.shard, self.frame_shape = n_frames, shard, frame_shape
        # one shard of frames, allocated at the first frame and reused for every shard: a fresh
        # block per shard is fresh memory pages to fault in (hundreds of MB per sequence)
        self._block: np.ndarray | None = None
        self._fill = 0
        self._start = 0

    def append(self, frame: np.ndarray) -> None:
        frame = np.asarray(frame)
        if tuple(frame.shape) != self.frame_shape:
            raise ValueError(f"{self.array.name}: frame shape {frame.shape} != {self.frame_shape}")
        if self._block is None:
            self._block = np.empty((self.shard, *self.frame_shape), dtype=self.array.dtype)
        self._block[self._fill] = frame
        self._fill += 1
        if self._fill == self.shard:
            self.flush()

    def flush(self) -> None:
        if self._fill:
            stop = self._start + self._fill
            self.array[self._start:stop] = self._block[:self._fill]
            self._start, self._fill = stop, 0

    def close(self) -> None:
        self.flush()
        if self._start != self.n_frames:
            raise StoreError(f"{self.array.name}: wrote {self._start} of {self.n_frames} frames")


def create_group(path: Path, attributes: dict[str, Any] | None = None, group: str | None = None) -> Any:
    """Create (or open for writing) a zarr v3 group at ``path`` (optionally a sub-group)."""
    import zarr

    root = zarr.open_group(str(path), mode="a", zarr_format=3)
    g = root.require_group(group) if group else root
    if attributes:
        g.attrs.update(jsonable(attributes))
    return g


def open_group(path: Path | str, group: str | None = None) -> Any:
    """Open a store (read-only) or sub-group; StoreError naming the path if it is not one."""
    import zarr

    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise StoreError(f"{path}: not a zarr v3 store (missing zarr.json)")
    try:
        root = zarr.open_group(str(path), mode="r", zarr_format=3)
        node = root[group] if group else root
        # read every member's metadata now, so corrupt metadata is a StoreError naming the
        # store here rather than a JSONDecodeError wherever a member is first touched
        node.members(max_depth=None)
        return node
    except KeyError as exc:
        raise StoreError(f"{path}: no group '{group}' (has {sorted(root.group_keys())})") from exc
    except Exception as exc:  # zarr raises several types for corrupt metadata
        raise StoreError(f"{path}: cannot open store ({type(exc).__name__}: {exc})") from exc


def open_array(group: Any, name: str, store_path: Path | str) -> Any:
    """``group[name]``; StoreError naming the file when it is missing or its metadata corrupt."""
    where = f"{store_path}/{group.path}" if group.path else str(store_path)
    try:
        return group[name]
    except KeyError as exc:
        raise StoreError(f"{where}: missing array '{name}'") from exc
    except Exception as exc:  # zarr raises several types for corrupt metadata
        raise StoreError(f"{where}/{name}: cannot open array ({type(exc).__name__}: {exc})") from exc


def read_frames(array: Any, index: Any, store_path: Path | str) -> np.ndarray:
    """``array[index]`` with corrupt or truncated shards reported by file name."""
    try:
        return np.asarray(array[index])
    except Exception as exc:
        raise StoreError(
            f"{store_path}/{array.path}: cannot read frames {index} "
            f"(corrupt or truncated shard? {type(exc).__name__}: {exc})") from exc


def channel_index(array: Any, names: Sequence[str], store_path: Path | str) -> list[int]:
    """Indices of channel ``names`` in an array's ``channels`` attribute; StoreError if absent."""
    channels = list(array.attrs.get("channels", []))
    missing = [n for n in names if n not in channels]
    if missing:
        raise StoreError(f"{store_path}/{array.path}: no channel(s) {missing} (has {channels})")
    return [channels.index(n) for n in names]


def scale_group(scale: float) -> str:
    """Group name of a scale: 0.25 -> ``s0.25``."""
    return f"s{float(scale):g}"
