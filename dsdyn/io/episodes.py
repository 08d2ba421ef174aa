"""DynBench episodes as MCAP files, and datasets as folders of them.

One file per episode. Channels (all timestamps are control-step times, step / 30 s):
  /camera/<name>    foxglove.CompressedImage (PNG by default, so later stages see exact pixels)
  /robot/state      JSON: step, qpos, qtarget, gripper, gripper_cmd, ee_pos, ee_quat
  /action           JSON: step, action (8 floats, see dsdyn.dynbench.spec)
  /object/state     JSON: step, privileged object state, success, named diagnostic terms
  /episode/meta     JSON, once at the start: task, instruction, seed, parameters, schema
  /episode/summary  JSON, once at the end: steps, success, and why the episode ended

Step t holds the observation at t and the action taken from it. A file without its summary
message and MCAP summary section is incomplete (a killed writer) and is refused on reading.
Files open in Foxglove and read back with the plain `mcap` reader.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from zstandard import ZstdError

from dsdyn.errors import DsdynError
from dsdyn.io.artifacts import load_manifest, temp_sibling, verify_file

UNREADABLE = (McapError, ValueError, EOFError, KeyError, OSError, ZstdError, DecodeError)
"""What reading a damaged MCAP raises (a bad record, a corrupt zstd chunk, a garbled protobuf message)."""
SCHEMA = "dsdyn.episode/1"
PROFILE = "dsdyn"
STATE_KEYS = ("qpos", "qtarget", "gripper", "gripper_cmd", "ee_pos", "ee_quat")
_NS = 1_000_000_000
_REGENERATE = "regenerate it with --resume"
_ARRAY = {"type": "array", "items": {"type": "number"}}
_JSON_SCHEMAS = {
    "/robot/state": {
        "type": "object",
        "properties": {"step": {"type": "integer"}, **{k: _ARRAY for k in STATE_KEYS}},
    },
    "/action": {"type": "object", "properties": {"step": {"type": "integer"}, "action": _ARRAY}},
    "/object/state": {
        "type": "object",
        "properties": {
            "step": {"type": "integer"},
            "privileged": _ARRAY,
            "success": {"type": "boolean"},
            "diagnostics": {"type": "object", "additionalProperties": {"type": "number"}},
        },
    },
    "/episode/meta": {
        "type": "object",
        "properties": {
            "task": {"type": "string"},
            "seed": {"type": "integer"},
            "instruction": {"type": "string"},
        },
    },
    "/episode/summary": {
        "type": "object",
        "properties": {
            "steps": {"type": "integer"},
            "success": {"type": "boolean"},
            "ended_by": {"type": "string"},
        },
    },
}


class EpisodeError(DsdynError):
    """An episode file that is missing, truncated, corrupted or not a dsdyn episode."""


class EpisodeWriter:
    """Writes one episode; the file appears at `path` only when `finish` succeeds."""

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        cameras: tuple[str, ...],
        image_format: str = "png",
        control_hz: int = 30,
    ):
        if image_format not in ("png", "jpeg"):
            raise DsdynError(f"image format must be png or jpeg, not {image_format!r}")
        self.path, self.meta, self.cameras = Path(path), meta, cameras
        self.image_format, self.control_hz = image_format, control_hz
        self._tmp = temp_sibling(self.path)
        self._file = open(self._tmp, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"dsdyn {SCHEMA}")
        image_schema = register_schema(self._writer, CompressedImage)
        self._channels = {
            f"/camera/{cam}": self._writer.register_channel(f"/camera/{cam}", "protobuf", image_schema)
            for cam in cameras
        }
        for topic, schema in _JSON_SCHEMAS.items():
            sid = self._writer.register_schema(
                topic.strip("/").replace("/", "."), "jsonschema", json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        self._steps = 0
        self._json("/episode/meta", 0, {"schema": SCHEMA, **meta})

    def _time(self, step: int) -> int:
        return step * _NS // self.control_hz

    def _json(self, topic: str, step: int, payload: dict[str, Any]) -> None:
        t = self._time(step)
        self._writer.add_message(
            self._channels[topic], log_time=t, publish_time=t, data=json.dumps(payload).encode()
        )

    def add_step(
        self, obs: dict[str, Any], action: np.ndarray, success: bool, diagnostics: dict[str, float]
    ) -> None:
        """Record the observation at this step and the action taken from it."""
        step, t = self._steps, self._time(self._steps)
        for cam in self.cameras:
            msg = CompressedImage(
                frame_id=cam, format=self.image_format, data=encode_image(obs[cam], self.image_format)
            )
            msg.timestamp.FromNanoseconds(t)
            self._writer.add_message(
                self._channels[f"/camera/{cam}"], log_time=t, publish_time=t, data=msg.SerializeToString()
            )
        self._json(
            "/robot/state", step, {"step": step, **{k: np.asarray(obs[k]).tolist() for k in STATE_KEYS}}
        )
        self._json("/action", step, {"step": step, "action": np.asarray(action).tolist()})
        self._json(
            "/object/state",
            step,
            {
                "step": step,
                "privileged": np.asarray(obs["privileged"]).tolist(),
                "success": bool(success),
                "diagnostics": diagnostics,
            },
        )
        self._steps += 1

    def finish(self, summary: dict[str, Any]) -> None:
        """Write the summary, close the file and move it into place."""
        self._json("/episode/summary", self._steps, {"steps": self._steps, **summary})
        self._writer.finish()
        self._file.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop a partly written episode."""
        self._file.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not self._file.closed:
            self.abort()


def encode_image(rgb: np.ndarray, image_format: str = "png", png_level: int = 3) -> bytes:
    """PNG (lossless; `png_level` 0-9 trades size for speed) or JPEG bytes of an RGB image."""
    ext = ".png" if image_format == "png" else ".jpg"
    params = [cv2.IMWRITE_PNG_COMPRESSION, png_level] if image_format == "png" else []
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(rgb[..., ::-1]), params)
    if not ok:
        raise DsdynError(f"could not encode a {rgb.shape} image as {image_format}")
    return buf.tobytes()


def decode_image(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB, contiguous: the codec writes RGB itself (no BGR array and reversed view to
    copy again when frames are stacked)."""
    rgb = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    if rgb is None:
        raise ValueError("undecodable image")
    return rgb


@dataclass
class Episode:
    """One episode read back: per-step arrays, aligned on the step index."""

    path: Path
    meta: dict[str, Any]
    summary: dict[str, Any]
    images: dict[str, np.ndarray]
    """Camera name -> (T, H, W, 3) uint8 RGB."""
    state: dict[str, np.ndarray]
    """qpos, qtarget (T, 7), gripper, gripper_cmd (T, 1), ee_pos (T, 3), ee_quat (T, 4); float32."""
    actions: np.ndarray
    """(T, 8) float32."""
    privileged: np.ndarray
    success_per_step: np.ndarray
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    flow: dict[str, np.ndarray] = field(default_factory=dict)
    """Camera name -> (T, H, W, 2) float32 flow, when read through a flow dataset."""
    flow_meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def task(self) -> str:
        return self.meta["task"]

    @property
    def instruction(self) -> str:
        return self.meta["instruction"]

    @property
    def success(self) -> bool:
        return bool(self.summary["success"])

    def diagnostics_at(self, t: int) -> dict[str, float]:
        """The task's diagnostic terms at step t, as the environment's info gives them."""
        return {k: float(v[t]) for k, v in self.diagnostics.items()}


def _open_reader(path: Path, profile: str = PROFILE):
    path = Path(path)
    if not path.is_file():
        raise EpisodeError(f"{path}: no such episode file; check the path or run `dsdyn generate-demos`")
    f = open(path, "rb")
    try:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    except UNREADABLE as exc:
        f.close()
        raise EpisodeError(
            f"{path}: not a readable MCAP file ({exc}); regenerate it (--resume redoes bad files)"
        ) from exc
    if header.profile != profile:
        f.close()
        raise EpisodeError(f"{path}: an MCAP file but not a {profile} episode (profile {header.profile!r})")
    if summary is None:
        f.close()
        raise EpisodeError(
            f"{path}: truncated episode (no MCAP summary section); regenerate it with --resume"
        )
    return f, reader


class FileMessages(NamedTuple):
    """What one pass over a dsdyn MCAP file read: its checked meta and summary, the data of every
    message on the topics asked for (topic -> in file order) and each channel's metadata."""

    meta: dict[str, Any]
    summary: dict[str, Any]
    data: dict[str, list[bytes]]
    channel_metadata: dict[str, dict[str, str]]


def read_messages(
    path: Path, profile: str, prefix: str, schema: str, fix: str, topics: list[str] | None = ()
) -> FileMessages:
    """The JSON `<prefix>/meta` and `<prefix>/summary` messages of a file, checked (a missing meta or
    wrong schema is a foreign file, a missing summary a truncated one; `fix` says what to run), with the
    messages of `topics` (None: every topic), all in one pass: a file is usually one chunk, so each
    further pass would decompress and walk the whole of it again."""
    wanted = None if topics is None else [f"{prefix}/meta", f"{prefix}/summary", *topics]
    data: dict[str, list[bytes]] = {t: [] for t in wanted or ()}
    f, reader = _open_reader(path, profile)
    with f:
        try:
            # File order is step order for each topic (the writers append step by step); skipping the
            # time sort saves a third of the read time.
            for _, channel, message in reader.iter_messages(topics=wanted, log_time_order=False):
                data.setdefault(channel.topic, []).append(message.data)
            metadata = {ch.topic: dict(ch.metadata) for ch in reader.get_summary().channels.values()}
            meta, summary = (data.pop(f"{prefix}/{k}", None) for k in ("meta", "summary"))
            meta, summary = (json.loads(m[0]) if m else None for m in (meta, summary))
        except UNREADABLE as exc:
            raise EpisodeError(f"{path}: corrupted file ({exc}); {fix}") from exc
    if meta is None or meta.get("schema") != schema:
        raise EpisodeError(f"{path}: not a {schema} file (no or wrong {prefix}/meta)")
    if summary is None:
        raise EpisodeError(f"{path}: truncated file (no {prefix}/summary); {fix}")
    return FileMessages(meta, summary, data, metadata)


def read_meta_and_summary(
    path: Path, profile: str, prefix: str, schema: str, fix: str
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The checked meta and summary of a file alone (`read_messages`)."""
    found = read_messages(path, profile, prefix, schema, fix)
    return found.meta, found.summary


def read_summary(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Episode metadata and summary only, without decoding frames (a validity check)."""
    return read_meta_and_summary(path, PROFILE, "/episode", SCHEMA, _REGENERATE)


def topic_counts(path: Path) -> dict[str, int]:
    """Message count per channel, from the MCAP summary section."""
    f, reader = _open_reader(path)
    with f:
        summary = reader.get_summary()
        stats = summary.statistics
        counts = stats.channel_message_counts if stats else {}
        return {ch.topic: counts.get(cid, 0) for cid, ch in sorted(summary.channels.items())}


def _camera_frames(
    path: Path, found: FileMessages, cameras: tuple[str, ...], decode: bool = True
) -> dict[str, list[np.ndarray]]:
    """The decoded images of `cameras` from one read of an episode (none where not `decode`), refused
    when the episode lacks one of them or is damaged."""
    have = found.meta.get("cameras", ())
    missing = [c for c in cameras if c not in have]
    if missing:
        raise EpisodeError(f"{path}: no camera {', '.join(missing)} (it has {', '.join(have)})")
    try:
        return {
            c: [decode_image(CompressedImage.FromString(m).data) for m in found.data.get(f"/camera/{c}", ())]
            for c in (cameras if decode else ())
        }
    except UNREADABLE as exc:
        raise EpisodeError(f"{path}: corrupted episode ({exc}); {_REGENERATE}") from exc


def read_frames(path: Path, cameras: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Only the camera images of an episode, camera -> (T, H, W, 3) uint8 (what flow needs)."""
    found = read_messages(path, PROFILE, "/episode", SCHEMA, _REGENERATE, [f"/camera/{c}" for c in cameras])
    frames = _camera_frames(path, found, tuple(cameras))
    if any(len(v) != found.summary["steps"] for v in frames.values()):
        raise EpisodeError(f"{path}: camera frames do not match the summary; regenerate it")
    return {c: np.stack(v) for c, v in frames.items()}


def read_episode(path: Path, cameras: tuple[str, ...] | None = None, images: bool = True) -> Episode:
    """Read and decode one episode, in one pass over the file; a missing, truncated or foreign file
    raises EpisodeError. cameras: None for every camera of the episode."""
    state_topics = ["/robot/state", "/action", "/object/state"]
    if images and cameras is None:
        topics = None  # every camera, whichever the episode has
    else:
        topics = state_topics + ([f"/camera/{c}" for c in cameras] if images else [])
    found = read_messages(path, PROFILE, "/episode", SCHEMA, _REGENERATE, topics)
    cams = tuple(found.meta.get("cameras", ())) if cameras is None else tuple(cameras)
    frames = _camera_frames(path, found, cams, decode=images)
    try:
        states, actions, objects = ([json.loads(m) for m in found.data.get(t, ())] for t in state_topics)
    except UNREADABLE as exc:
        raise EpisodeError(f"{path}: corrupted episode ({exc}); {_REGENERATE}") from exc
    n = found.summary["steps"]
    lengths = {"state": len(states), "action": len(actions), "object": len(objects)}
    lengths.update({f"camera {c}": len(v) for c, v in frames.items()})
    if any(v != n for v in lengths.values()):
        raise EpisodeError(f"{path}: inconsistent episode ({lengths}, summary says {n} steps); regenerate it")
    diag_keys = objects[0]["diagnostics"].keys() if objects else ()
    return Episode(
        path=Path(path),
        meta=found.meta,
        summary=found.summary,
        images={c: np.stack(v) if v else np.zeros((0, 0, 0, 3), np.uint8) for c, v in frames.items()},
        state={k: np.array([s[k] for s in states], np.float32).reshape(n, -1) for k in STATE_KEYS},
        actions=np.array([a["action"] for a in actions], np.float32).reshape(n, -1),
        privileged=np.array([o["privileged"] for o in objects], np.float32).reshape(n, -1),
        success_per_step=np.array([o["success"] for o in objects], bool),
        diagnostics={k: np.array([o["diagnostics"][k] for o in objects], np.float32) for k in diag_keys},
    )


def load_dataset_manifest(root: Path) -> dict[str, Any]:
    """The manifest of a dataset folder written by generate-demos."""
    return load_manifest(root, "dsdyn.demos/1", "demonstration dataset", "dsdyn generate-demos")


def trainable(entry: dict[str, Any], include_failed: bool = False) -> bool:
    """Whether training reads a dataset's episode: one the expert drove to success, or any a policy
    drove (DAgger: the expert labelled every step, whether the policy got there or not), or any at all
    with `include_failed`."""
    return entry["success"] or include_failed or entry.get("driver") == "policy"


def listed_episodes(
    root: Path, include_failed: bool = False, tasks: tuple[str, ...] | None = None
) -> Iterator[tuple[dict[str, Any], Path]]:
    """(manifest entry, path) of a dataset's episodes in manifest order, each file checked against
    its recorded sha256 as it comes; failed expert episodes are left out by default."""
    manifest = load_dataset_manifest(root)
    for entry in manifest["episodes"]:
        if trainable(entry, include_failed) and (tasks is None or entry["task"] in tasks):
            path = Path(root) / entry["file"]
            verify_file(
                path, entry.get("sha256"), f"redo it with `dsdyn generate-demos --out {root} --resume`"
            )
            yield entry, path


def iter_episodes(
    root: Path, include_failed: bool = False, tasks: tuple[str, ...] | None = None, **read_kwargs
) -> Iterator[Episode]:
    """Episodes of a dataset in manifest order (`listed_episodes`), read with `read_kwargs`."""
    for _, path in listed_episodes(root, include_failed, tasks):
        yield read_episode(path, **read_kwargs)
