"""Flow datasets: one MCAP per source episode, holding flow only and naming its source by hash.

Channels:
  /flow/<camera>          raw flow, float16 little-endian (H, W, 2) = (dx, dy) pixels per stride,
                          message encoding `dsdyn.f16`; shape in the channel metadata
  /flow/<camera>/preview  foxglove.CompressedImage (JPEG), the polar-mapped flow, to watch in Foxglove
  /flow/meta              JSON, once: source file and sha256, flow spec, cameras
  /flow/summary           JSON, once at the end: frames, mean flow magnitude per camera

Camera images are not copied: `read_flow_episode` reads them from the source episode after checking
its sha256, so a flow file whose source changed is refused rather than silently mismatched.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from dsdyn.io.artifacts import file_sha256, load_manifest, temp_sibling, verify_file
from dsdyn.io.episodes import (
    Episode,
    EpisodeError,
    encode_image,
    read_episode,
    read_messages,
    read_meta_and_summary,
    trainable,
)

FLOW_SCHEMA = "dsdyn.flow/1"
FLOW_PROFILE = "dsdyn.flow"
RAW_ENCODING = "dsdyn.f16"
_NS = 1_000_000_000
_RERUN = "re-run extract-flow --resume"


def write_flow_episode(
    path: Path,
    meta: dict[str, Any],
    flows: dict[str, np.ndarray],
    previews: dict[str, list[bytes]],
    summary: dict[str, Any],
    control_hz: int = 30,
) -> None:
    """Write one flow episode atomically. flows: camera -> (T, H, W, 2); previews: camera -> T JPEGs,
    or empty for an episode without previews; summary: frames and mean magnitude per camera."""
    tmp = temp_sibling(Path(path))
    try:
        with open(tmp, "wb") as f:
            # LZ4, not zstd: flow is written once per extraction and read every training epoch
            # build; LZ4 is several times faster both ways for about 1.3x the size.
            writer = Writer(f, compression=CompressionType.LZ4)
            writer.start(profile=FLOW_PROFILE, library=f"dsdyn {FLOW_SCHEMA}")
            json_schema = writer.register_schema("dsdyn.flow.meta", "jsonschema", b'{"type": "object"}')
            image_schema = register_schema(writer, CompressedImage)
            meta_ch = writer.register_channel("/flow/meta", "json", json_schema)
            summary_ch = writer.register_channel("/flow/summary", "json", json_schema)
            writer.add_message(meta_ch, 0, json.dumps({"schema": FLOW_SCHEMA, **meta}).encode(), 0)
            for cam, flow in flows.items():
                raw = writer.register_channel(
                    f"/flow/{cam}", RAW_ENCODING, 0, metadata={"shape": ",".join(map(str, flow.shape[1:]))}
                )
                shown = previews.get(cam)
                if shown:
                    prev = writer.register_channel(f"/flow/{cam}/preview", "protobuf", image_schema)
                # the bytes of flow.astype("<f2") (x86 and ARM are little-endian), in half the time
                half = torch.from_numpy(np.ascontiguousarray(flow, np.float32)).half().numpy()
                for t in range(len(flow)):
                    stamp = t * _NS // control_hz
                    writer.add_message(raw, stamp, half[t].tobytes(), stamp)
                    if shown:
                        msg = CompressedImage(frame_id=cam, format="jpeg", data=shown[t])
                        msg.timestamp.FromNanoseconds(stamp)
                        writer.add_message(prev, stamp, msg.SerializeToString(), stamp)
            end = summary["frames"] * _NS // control_hz
            writer.add_message(summary_ch, end, json.dumps(summary).encode(), 0)
            writer.finish()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def preview_images(flow: np.ndarray, max_speed: float) -> list[bytes]:
    """Polar-mapped previews of a (T, H, W, 2) flow clip, as JPEG: they are for eyes (the raw flow
    channel is what training reads), and JPEG encodes several times faster than PNG."""
    from dsdyn.flow.encode import polar_rgb_uint8

    return [encode_image(rgb, "jpeg") for rgb in polar_rgb_uint8(flow, max_speed)]


def read_flow_meta(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Metadata and summary of a flow episode (raises EpisodeError for a bad file)."""
    return read_meta_and_summary(path, FLOW_PROFILE, "/flow", FLOW_SCHEMA, _RERUN)


def _read_flow(path: Path, cameras: tuple[str, ...] | None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A flow episode's meta and raw flow per camera, (T, H, W, 2) float32, in one pass over the file."""
    # None: every camera's flow, which the meta names (read whole; the previews are few)
    topics = None if cameras is None else [f"/flow/{c}" for c in cameras]
    meta, summary, data, metadata = read_messages(path, FLOW_PROFILE, "/flow", FLOW_SCHEMA, _RERUN, topics)
    cams = tuple(meta["cameras"]) if cameras is None else tuple(cameras)
    missing = [c for c in cams if c not in meta["cameras"]]
    if missing:
        raise EpisodeError(
            f"{path}: no flow for camera {', '.join(missing)} (it has {', '.join(meta['cameras'])})"
        )
    out = {}
    for c in cams:
        try:  # a channel without its shape, or messages that do not fill whole frames of it
            shape = tuple(int(s) for s in metadata[f"/flow/{c}"]["shape"].split(","))
            out[c] = np.frombuffer(b"".join(data[f"/flow/{c}"]), "<f2").reshape(-1, *shape).astype(np.float32)
        except (KeyError, ValueError) as exc:
            raise EpisodeError(f"{path}: corrupted flow episode ({exc}); {_RERUN}") from exc
    if any(len(v) != summary["frames"] for v in out.values()):
        raise EpisodeError(f"{path}: flow frames do not match the summary; {_RERUN}")
    return meta, out


def read_flow(path: Path, cameras: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """Raw flow per camera as (T, H, W, 2) float32."""
    return _read_flow(path, cameras)[1]


def read_flow_episode(
    path: Path, source_root: Path, cameras: tuple[str, ...] | None = None, images: bool = True
) -> Episode:
    """The source episode (images, states, actions) with `.flow[camera]` attached, checked by sha256."""
    meta, flow = _read_flow(path, cameras)
    source = Path(source_root) / meta["source_file"]
    if not source.is_file():
        raise EpisodeError(
            f"{path}: its source episode {source} is missing; re-run extract-flow on that dataset"
        )
    if file_sha256(source) != meta["source_sha256"]:
        raise EpisodeError(
            f"{path}: its source episode {source} changed since the flow was extracted; "
            "re-run extract-flow (--overwrite)"
        )
    episode = read_episode(source, cameras=cameras, images=images)
    episode.flow = flow
    episode.flow_meta = meta
    if any(len(v) != len(episode) for v in episode.flow.values()):
        raise EpisodeError(f"{path}: flow has other length than {source}; re-run extract-flow --overwrite")
    return episode


def load_flow_manifest(root: Path) -> dict[str, Any]:
    """The manifest of a flow dataset written by extract-flow."""
    return load_manifest(root, "dsdyn.flowset/1", "flow dataset", "dsdyn extract-flow")


def redo_flow(root: Path) -> str:
    """What to run when a flow dataset's episode is damaged or unlike its manifest."""
    return f"redo it with `dsdyn extract-flow --out {root} --resume`"


def read_listed_flow_episode(root: Path, entry: dict[str, Any], source_root: Path, **kwargs) -> Episode:
    """The episode of a flow dataset's manifest entry (`read_flow_episode`), refused as damaged when
    its sha256 is not the manifest's."""
    path = Path(root) / entry["file"]
    verify_file(path, entry.get("sha256"), redo_flow(root))
    return read_flow_episode(path, source_root, **kwargs)


def iter_flow_episodes(root: Path, include_failed: bool = False, **kwargs) -> Iterator[Episode]:
    """Episodes of a flow dataset with images and flow, in manifest order (failed ones left out)."""
    manifest = load_flow_manifest(root)
    source_root = Path(manifest["source"]["path"])
    for entry in manifest["episodes"]:
        if trainable(entry, include_failed):
            yield read_listed_flow_episode(root, entry, source_root, **kwargs)
