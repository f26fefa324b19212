"""On-disk dataset format: shards of memory-mapped ``.npy`` arrays plus a checksummed manifest.

Layout of one dataset folder (one per source/platform)::

    <dataset>/manifest.json            schema version, sources, shards, label statistics, split
    <dataset>/shards/<name>/shard.json per-shard metadata (source file identity, file checksums)
    <dataset>/shards/<name>/*.npy      per-frame arrays (see SHARD_ARRAYS)
    <dataset>/.verified.json           size+mtime of files whose sha256 was verified (fast re-open)
    <dataset>/splits/*.json            train/val splits for seeds other than the manifest's

Everything is written into a temporary name first and renamed into place.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
SHARD_META = "shard.json"
VERIFIED_STAMP = ".verified.json"

#: array name -> (dtype, trailing shape description); ``n`` = frames, ``P`` = points in the shard
SHARD_ARRAYS: dict[str, str] = {
    "t_ns": "int64 [n] sample time",
    "run_id": "int32 [n] continuous run id, -1 = not usable (reversing, pose unknown)",
    "rgb": "uint8 [n,S,S,3] (only when the source has RGB)",
    "thermal": "uint8 [n,S,S,1] (only when the source has thermal)",
    "depth": "uint8 [n,S,S,1] (only with a depth topic or depth model)",
    "points": "float32 [P,4] x,y,z,intensity, cropped, all frames back to back",
    "point_offsets": "int64 [n+1] frame i owns points[offsets[i]:offsets[i+1]]",
    "velocity": "float32 [n] norm of the odometry twist, m/s",
    "available": "bool [n,4] rgb, thermal, lidar, velocity present and valid",
    "depth_available": "bool [n]",
    "waypoints": "float32 [n,N,2] future positions in the robot frame, m",
    "waypoint_valid": "bool [n]",
    "cost_raw": "float32 [n,N] band power per waypoint (NaN = unknown), normalised at load time",
}


class DatasetIntegrityError(RuntimeError):
    """A dataset file is missing, truncated or does not match its checksum; the message names it."""


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    """Hex sha256 of a file (streamed; large files never sit in memory)."""
    with open(path, "rb") as fh:
        if hasattr(hashlib, "file_digest"):  # Python >= 3.11: reads into one reused buffer
            return hashlib.file_digest(fh, "sha256").hexdigest()
        h = hashlib.sha256()
        while block := fh.read(chunk):
            h.update(block)
        return h.hexdigest()


def atomic_write_json(path: Path, data: Any) -> None:
    """Write JSON to a temporary file in the same folder, fsync, then rename over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=1, sort_keys=True)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_array(path: Path, array: np.ndarray) -> None:
    """Write an array as a standard ``.npy`` file (read back with ``np.load(mmap_mode="r")``)."""
    with open(path, "wb") as fh:
        np.lib.format.write_array(fh, np.ascontiguousarray(array), allow_pickle=False)


def file_entry(path: Path) -> dict[str, Any]:
    """Checksum record of one file."""
    return {"sha256": sha256_file(path), "size": path.stat().st_size}


def finish_shard(tmp_dir: Path, final_dir: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Checksum every array in ``tmp_dir``, write ``shard.json`` and rename the folder to ``final_dir``."""
    files = {p.name: file_entry(p) for p in sorted(tmp_dir.glob("*.npy"))}
    meta = dict(meta, files=files, schema_version=SCHEMA_VERSION, name=final_dir.name)
    atomic_write_json(tmp_dir / SHARD_META, meta)
    if final_dir.exists():
        shutil.rmtree(final_dir)
    os.replace(tmp_dir, final_dir)
    return meta


def read_shard_meta(shard_dir: Path) -> dict[str, Any] | None:
    """``shard.json`` of a finished shard, or None if missing/unreadable."""
    try:
        return json.loads((shard_dir / SHARD_META).read_text())
    except (OSError, ValueError):
        return None


def verify_files(root: Path, files: Mapping[str, Mapping[str, Any]], stamp: dict[str, Any] | None = None) -> list[str]:
    """Check sizes and sha256 of ``files`` (relative to ``root``); raise naming the first bad file.

    ``stamp`` maps relative paths to ``[size, mtime_ns, sha256]`` of earlier successful checks; a file
    whose size, mtime and expected checksum are unchanged is not hashed again (fast path). Returns the
    relative paths that were hashed now.
    """
    hashed = []
    for rel, entry in files.items():
        p = root / rel
        if not p.is_file():
            raise DatasetIntegrityError(f"{p}: file listed in the manifest is missing")
        st = p.stat()
        if st.st_size != entry["size"]:
            raise DatasetIntegrityError(
                f"{p}: size {st.st_size} bytes, manifest says {entry['size']} (truncated or modified)"
            )
        if stamp is not None and stamp.get(rel) == [st.st_size, st.st_mtime_ns, entry["sha256"]]:
            continue
        if sha256_file(p) != entry["sha256"]:
            raise DatasetIntegrityError(f"{p}: sha256 does not match the manifest (file changed or corrupt)")
        hashed.append(rel)
    return hashed


def verify_shard_dir(shard_dir: Path) -> dict[str, Any]:
    """Full checksum verification of one shard against its ``shard.json``; returns the metadata."""
    meta = read_shard_meta(shard_dir)
    if meta is None:
        raise DatasetIntegrityError(f"{shard_dir}: {SHARD_META} is missing or unreadable")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DatasetIntegrityError(f"{shard_dir}: schema version {meta.get('schema_version')} != {SCHEMA_VERSION}")
    verify_files(shard_dir, meta["files"])
    return meta


# ----------------------------------------------------------------------------------------- reading
@dataclass
class Shard:
    """One shard's arrays, memory-mapped lazily (per process, so DataLoader workers share pages)."""

    root: Path
    meta: dict[str, Any]
    _arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def num_frames(self) -> int:
        return int(self.meta["num_frames"])

    def has(self, name: str) -> bool:
        return f"{name}.npy" in self.meta["files"]

    def array(self, name: str) -> np.ndarray:
        """Read-only memmap of ``name`` (opened on first use)."""
        arr = self._arrays.get(name)
        if arr is None:
            # a plain ndarray view of the memmap: indexing it skips np.memmap's per-access overhead
            arr = np.load(self.root / f"{name}.npy", mmap_mode="r").view(np.ndarray)
            self._arrays[name] = arr
        return arr

    def __getstate__(self) -> dict[str, Any]:
        # never pickle memmaps (spawned workers would receive full copies); reopen in the child
        return {"root": self.root, "meta": self.meta, "_arrays": {}}


@dataclass
class StoredDataset:
    """An opened, verified dataset folder."""

    root: Path
    manifest: dict[str, Any]
    shards: list[Shard]

    @property
    def name(self) -> str:
        return str(self.manifest.get("source", {}).get("name", self.root.name))

    @property
    def num_frames(self) -> int:
        return sum(s.num_frames for s in self.shards)


def _load_stamp(root: Path) -> dict[str, Any]:
    try:
        return json.loads((root / VERIFIED_STAMP).read_text())
    except (OSError, ValueError):
        return {}


def _manifest_files(manifest: Mapping[str, Any]) -> dict[str, Any]:
    return {f"shards/{sm['name']}/{fname}": entry for sm in manifest["shards"] for fname, entry in sm["files"].items()}


def write_verified_stamp(root: Path, manifest: Mapping[str, Any]) -> None:
    """Record size+mtime of every manifest file as verified (call only right after hashing them)."""
    stamp = {}
    for rel, entry in _manifest_files(manifest).items():
        st = (root / rel).stat()
        stamp[rel] = [st.st_size, st.st_mtime_ns, entry["sha256"]]
    try:
        atomic_write_json(root / VERIFIED_STAMP, stamp)
    except OSError:
        pass  # read-only datasets are still usable; they are just hashed on every open


def open_dataset(root: Path | str, verify: bool = True) -> StoredDataset:
    """Open a dataset folder, checking every listed file (sha256, with a size+mtime fast path)."""
    root = Path(root)
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise DatasetIntegrityError(f"{root}: no {MANIFEST}; preprocess bags into this folder first")
    try:
        manifest = json.loads(mpath.read_text())
    except ValueError as err:
        raise DatasetIntegrityError(f"{mpath}: invalid JSON ({err})") from None
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DatasetIntegrityError(
            f"{mpath}: schema version {manifest.get('schema_version')}, this code reads {SCHEMA_VERSION}"
        )
    shards = [Shard(root / "shards" / sm["name"], sm) for sm in manifest["shards"]]
    if verify and verify_files(root, _manifest_files(manifest), _load_stamp(root)):
        write_verified_stamp(root, manifest)
    return StoredDataset(root, manifest, shards)


# ----------------------------------------------------------------------------------------- split
def compute_split(anchors_per_shard: Iterable[np.ndarray], seed: int, val_fraction: float,
                  block_frames: int) -> list[list[int]]:
    """Validation blocks ``[[shard, block], ...]``: contiguous ``block_frames`` chunks drawn by ``seed``.

    ``anchors_per_shard`` holds, per shard, a bool array of the frames that can anchor a sample.
    Blocks (not single frames) keep neighbouring, nearly identical frames on one side. Blocks are
    visited in a seeded random order and taken while they bring validation closer to ``val_fraction``
    of all anchors; each side gets at least one block whenever two or more blocks have anchors.
    """
    blocks, weights = [], []
    for s, mask in enumerate(anchors_per_shard):
        mask = np.asarray(mask, bool)
        for b in range(int(np.ceil(len(mask) / block_frames))):
            n = int(mask[b * block_frames:(b + 1) * block_frames].sum())
            if n:
                blocks.append([s, b])
                weights.append(n)
    if len(blocks) < 2 or val_fraction <= 0:
        return []
    order = np.random.default_rng(seed).permutation(len(blocks))
    target = val_fraction * sum(weights)
    chosen, total = [], 0
    for i in order[:-1]:  # the last block in the order always stays in training
        # take a block when it brings the validation share closer to the target (always the first)
        if not chosen or abs(total + weights[i] - target) < abs(total - target):
            chosen.append(blocks[i])
            total += weights[i]
    return sorted(chosen)


def split_masks(ds: StoredDataset, val_blocks: list[list[int]], block_frames: int) -> list[np.ndarray]:
    """Per shard, a bool array that is True for validation frames."""
    masks = [np.zeros(s.num_frames, bool) for s in ds.shards]
    for s, b in val_blocks:
        if s < len(masks):
            masks[s][b * block_frames:(b + 1) * block_frames] = True
    return masks


def compute_shard_split(anchors_per_shard: Iterable[np.ndarray], seed: int, val_fraction: float,
                        block_frames: int) -> list[list[int]]:
    """Whole shards (bags: unseen worlds or drives) held out for validation, as the ``[[shard, block], ...]``
    list that :func:`compute_split` returns: shards are drawn like blocks (weighted by their anchors, at least
    one shard on each side when there are two), then every block of a chosen shard is listed."""
    masks = [np.asarray(m, bool) for m in anchors_per_shard]
    whole = max((len(m) for m in masks), default=1)
    chosen = {s for s, _ in compute_split(masks, seed, val_fraction, max(whole, 1))}
    return [[s, b] for s in sorted(chosen) for b in range(int(np.ceil(len(masks[s]) / block_frames)))]


SPLIT_UNITS = ("block", "shard")


def load_or_make_split(ds: StoredDataset, seed: int, val_fraction: float, unit: str = "block") -> list[list[int]]:
    """The stored split for (seed, val_fraction, unit): the manifest's, a file in ``splits/``, or a new one
    (written atomically to ``splits/`` so every later run uses the same frames).

    ``unit="block"`` holds out contiguous blocks of every bag (the paper's 80/20 split); ``unit="shard"``
    holds out whole bags, so validation measures generalisation to worlds (or drives) never trained on."""
    if unit not in SPLIT_UNITS:
        raise ValueError(f"data.split_unit={unit!r}; allowed {list(SPLIT_UNITS)}")
    sp = ds.manifest.get("split") or {}
    block = int(sp.get("block_frames", 40))
    if unit == "block" and sp.get("seed") == seed and abs(float(sp.get("val_fraction", -1)) - val_fraction) < 1e-9:
        return sp["val_blocks"]
    path = ds.root / "splits" / (f"seed{seed}_val{val_fraction:g}.json" if unit == "block"
                                 else f"seed{seed}_val{val_fraction:g}_{unit}.json")
    if path.is_file():
        return json.loads(path.read_text())["val_blocks"]
    make = compute_split if unit == "block" else compute_shard_split
    val = make([np.asarray(s.array("waypoint_valid")) for s in ds.shards], seed, val_fraction, block)
    try:
        atomic_write_json(path, {"seed": seed, "val_fraction": val_fraction, "block_frames": block, "unit": unit,
                                 "val_blocks": val})
    except OSError:
        pass
    return val
