"""``mammoth-data``: inspect bags, preprocess them into datasets, import GNM data, verify datasets."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from mammoth.data.bags.draft import DraftError
from mammoth.data.bags.reader import BagReadError, find_bags, summarise_bag
from mammoth.data.preprocess import EXPECTED_TYPES, PreprocessConfig, PreprocessError, preprocess_bags
from mammoth.data.sources import SourceConfigError, load_source
from mammoth.data.storage import DatasetIntegrityError, open_dataset
from mammoth.resources import config_dir

#: preprocessing defaults mirrored in YAML (``--config`` overrides any subset of them)
DEFAULT_PREPROCESS_YAML = config_dir() / "data" / "preprocess" / "default.yaml"


def _inspect(args: argparse.Namespace) -> int:
    """Print each bag's topics; exit 1 when any bag failed or holds no messages, listing those bags last."""
    source = load_source(args.source) if args.source else None
    bags = find_bags(args.paths)
    if not bags:
        print(f"ERROR no bags found in {' '.join(args.paths)}", file=sys.stderr)
        return 1
    failed: list[str] = []
    for bag in bags:
        try:
            s = summarise_bag(bag)
        except BagReadError as err:
            print(f"ERROR {err}", file=sys.stderr)
            failed.append(f"{bag} (cannot be read)")
            continue
        for note in s.notes:
            print(f"WARNING {note}", file=sys.stderr)
        if s.start_ns is None or s.end_ns is None:
            print(f"{bag}  (ROS{s.ros_version}, no messages; {len(s.topics)} topic(s) declared)")
            failed.append(f"{bag} (no messages)")
        else:
            print(f"{bag}  (ROS{s.ros_version}, {s.duration_s:.1f} s from {s.start_ns * 1e-9:.3f} to "
                  f"{s.end_ns * 1e-9:.3f} s epoch, bag time)")
        print(f"  {'topic':<44} {'type':<36} {'count':>7} {'rate Hz':>8} {'span s':>8}")
        for t in sorted(s.topics.values(), key=lambda t: t.topic):
            span = (t.last_ns - t.first_ns) * 1e-9 if t.first_ns is not None and t.last_ns is not None else 0.0
            flag = f"  ({t.out_of_order} out of order)" if t.out_of_order else ""
            if not t.header_stamps and t.count:
                flag += "  (no header: bag time)"
            print(f"  {t.topic:<44} {t.msgtype:<36} {t.count:>7} {t.rate_hz:>8.2f} {span:>8.1f}{flag}")
        if source is not None:
            print(f"  modalities for source '{source.name}':")
            for modality, topic in source.topics.items():
                if topic is None:
                    verdict = "not on this platform"
                elif topic not in s.topics:
                    verdict = f"MISSING ({topic})"
                elif s.topics[topic].msgtype not in EXPECTED_TYPES[modality]:
                    verdict = f"WRONG TYPE {s.topics[topic].msgtype} ({topic})"
                elif s.topics[topic].count == 0:
                    verdict = f"EMPTY ({topic})"
                else:
                    verdict = f"found {topic} ({s.topics[topic].count} msgs, {s.topics[topic].rate_hz:.1f} Hz)"
                print(f"    {modality:<8} {verdict}")
    if failed:
        print(f"{len(failed)} of {len(bags)} bag(s) unusable:", file=sys.stderr)
        for line in failed:
            print(f"  {line}", file=sys.stderr)
        return 1
    return 0


def _recover(args: argparse.Namespace) -> int:
    from mammoth.data.bags.recover import recover_ros1

    bag, out = Path(args.bag), Path(args.out)
    if bag.suffix != ".bag" or not bag.is_file():
        print(f"ERROR {bag}: recover reads ROS1 .bag files", file=sys.stderr)
        return 1
    rec = recover_ros1(bag, out if not args.dry_run else None)
    print(f"{bag}: {rec.describe()}")
    if rec.num_messages == 0:
        print(f"ERROR {bag}: nothing to recover", file=sys.stderr)
        if not args.dry_run:
            out.unlink(missing_ok=True)
        return 1
    if not args.dry_run:
        print(f"wrote {out}")
    return 0


def _load_preprocess_config(path: str | None, overrides: dict) -> PreprocessConfig:
    """Defaults YAML, then ``--config``, then CLI flags, each merged onto the :class:`PreprocessConfig` schema
    (``OmegaConf.structured``): an unknown key or a wrongly typed value fails naming the file and the key,
    and the YAML cannot grow keys the dataclass lacks (tests/data/test_preprocess_schema.py keeps the
    defaults equal)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    merged = OmegaConf.structured(PreprocessConfig)
    layers = [(str(p), OmegaConf.load(p)) for p in (DEFAULT_PREPROCESS_YAML, Path(path) if path else None)
              if p is not None and p.is_file()]
    layers.append(("command-line flags", OmegaConf.create({k: v for k, v in overrides.items() if v is not None})))
    for where, layer in layers:
        try:
            merged = OmegaConf.merge(merged, layer)
        except OmegaConfBaseException as err:
            raise PreprocessError(f"{where}: {err}") from None
    return PreprocessConfig.from_dict(OmegaConf.to_container(merged, resolve=True))


def _preprocess(args: argparse.Namespace) -> int:
    bags = find_bags(args.bags)
    if not bags:
        print("ERROR no bags found", file=sys.stderr)
        return 1
    cfg = _load_preprocess_config(args.config, {"rate_hz": args.rate_hz, "depth_model": args.depth_model})
    try:
        out = preprocess_bags(bags, args.source, Path(args.out), cfg=cfg, workers=args.workers)
    except PreprocessError as err:
        if str(err).startswith("no bag could be preprocessed"):
            # each bag's error was logged as it happened: say so instead of printing them twice
            print(f"ERROR no bag could be preprocessed ({len(bags)} failed, errors above):", file=sys.stderr)
            for bag in bags:
                print(f"  {bag}", file=sys.stderr)
            return 1
        raise
    manifest = json.loads((out / "manifest.json").read_text())
    print(f"wrote {out}: {manifest['num_frames']} frames from {len(manifest['shards'])} bag(s)")
    if manifest["errors"]:
        ok = {Path(f["path"]) for f in manifest["source_files"]}
        print(f"{len(manifest['errors'])} of {len(bags)} bag(s) failed (errors above, and under 'errors' in "
              f"{out / 'manifest.json'}):", file=sys.stderr)
        for bag in bags:
            if bag.resolve() not in ok:
                print(f"  {bag}", file=sys.stderr)
    return 2 if manifest["errors"] else 0


def _init_source(args: argparse.Namespace) -> int:
    from mammoth.data.bags.draft import draft_source
    from mammoth.data.sources import SOURCE_DIR, parse_source

    draft = draft_source(args.bags, name=args.name)
    text = draft.to_yaml()
    parse_source(yaml.safe_load(text), where="<drafted topic map>")  # the draft must load as it is written
    out = Path(args.out) if args.out else SOURCE_DIR / f"{draft.name}.yaml"
    print(text, end="")
    if args.dry_run:
        return 0
    if out.exists() and not args.force:
        print(f"ERROR {out} exists; pass --force to overwrite or --out elsewhere", file=sys.stderr)
        return 1
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(text)
    tmp.replace(out)
    where = draft.name if out.resolve() == (SOURCE_DIR / f"{draft.name}.yaml").resolve() else str(out)
    print(f"wrote {out}; use it with --source {where}", file=sys.stderr)
    return 0


def _import_gnm(args: argparse.Namespace) -> int:
    from mammoth.data.gnm_import import import_gnm

    out = import_gnm(Path(args.root), Path(args.out), name=args.name, rate_hz=args.rate_hz,
                     waypoint_spacing=args.waypoint_spacing, yaw_offset=args.yaw_offset)
    manifest = json.loads((out / "manifest.json").read_text())
    print(f"wrote {out}: {manifest['num_frames']} frames from {len(manifest['shards'])} trajectories (RGB only)")
    return 2 if manifest["errors"] else 0


def _explain(args: argparse.Namespace) -> int:
    from mammoth.data.explain import explain_dataset
    from mammoth.data.storage import atomic_write_json

    try:
        res = explain_dataset(args.dataset, args.split_seed, args.val_fraction, args.split_unit)
    except ValueError as err:
        print(f"ERROR {err}", file=sys.stderr)
        return 1
    agree = "n/a (no held-out label turns)" if res["turn_agreement"] is None else f"{res['turn_agreement']:.3f}"
    corr = "n/a" if res["correlation"] is None else f"{res['correlation']:.3f}"
    print(f"{res['dataset']}: {res['train_samples']} training / {res['val_samples']} held-out samples "
          f"({res['split_unit']} split); {res['turn_share']:.1%} of held-out labels end more than "
          f"{res['settings']['turn_threshold_m']} m to the side")
    print(f"LiDAR obstacle-histogram probe on the held-out split: turn agreement {agree} "
          f"on {res['val_turning']} turning samples (0.5 = chance), correlation {corr}")
    if args.json:
        atomic_write_json(Path(args.json), res)
    return 0


def _verify(args: argparse.Namespace) -> int:
    ds = open_dataset(Path(args.dataset))
    print(f"{args.dataset}: OK ({ds.num_frames} frames, {len(ds.shards)} shards)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``mammoth-data``."""
    p = argparse.ArgumentParser(prog="mammoth-data", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)
    pi = sub.add_parser("inspect", help="topics, types, counts, rates, time span of bags")
    pi.add_argument("paths", nargs="+", help="bags or folders of bags")
    pi.add_argument("--source", help="topic map (name or YAML) to check which modalities the bags provide")
    pi.set_defaults(func=_inspect)
    pp = sub.add_parser("preprocess", help="bags -> memory-mapped dataset folder")
    pp.add_argument("bags", nargs="+", help="bags or folders of bags (one platform)")
    pp.add_argument("--source", required=True, help="topic map: tartandrive2, thermal_robot, sim or a YAML path")
    pp.add_argument("--out", required=True, help="dataset folder (resumable)")
    pp.add_argument("--workers", type=int, default=2, help="parallel processes")
    pp.add_argument("--config", help="YAML overriding conf/data/preprocess/default.yaml")
    pp.add_argument("--rate-hz", type=float, dest="rate_hz")
    pp.add_argument("--depth-model", dest="depth_model", help="depth model file (.pt2 torch.export or TorchScript) for the FlowNav prior")
    pp.set_defaults(func=_preprocess)
    pg = sub.add_parser("import-gnm", help="GNM/ViNT/NoMaD trajectory folders -> RGB-only dataset")
    pg.add_argument("root", help="folder of trajectories (each with 0.jpg... and traj_data.pkl)")
    pg.add_argument("--out", required=True)
    pg.add_argument("--name", default="gnm")
    pg.add_argument("--rate-hz", type=float, default=4.0, dest="rate_hz")
    pg.add_argument("--waypoint-spacing", type=int, default=1, dest="waypoint_spacing")
    pg.add_argument("--yaw-offset", type=float, default=0.0, dest="yaw_offset")
    pg.set_defaults(func=_import_gnm)
    pn = sub.add_parser("init-source", help="draft a topic map for a new robot from its bags (printed as YAML)")
    pn.add_argument("bags", nargs="+", help="bags or folders of bags of one robot")
    pn.add_argument("--name", help="platform name (default: from the first bag's name)")
    pn.add_argument("--out", help="YAML to write (default: conf/data/source/<name>.yaml, found by --source <name>)")
    pn.add_argument("--force", action="store_true", help="overwrite an existing file")
    pn.add_argument("--dry-run", action="store_true", dest="dry_run", help="only print the draft")
    pn.set_defaults(func=_init_source)
    pr = sub.add_parser("recover", help="copy the readable chunks of a truncated/unindexed ROS1 bag into a new bag")
    pr.add_argument("bag")
    pr.add_argument("--out", required=True, help="new .bag file (not overwritten)")
    pr.add_argument("--dry-run", action="store_true", dest="dry_run", help="only say how much can be recovered")
    pr.set_defaults(func=_recover)
    pe = sub.add_parser("explain", help="how much of a dataset's turning its LiDAR scans explain (held-out probe)")
    pe.add_argument("dataset")
    pe.add_argument("--split-unit", default="shard", choices=["shard", "block"], dest="split_unit",
                    help="held-out unit: whole bags (worlds) or 10 s blocks")
    pe.add_argument("--val-fraction", type=float, default=0.15, dest="val_fraction")
    pe.add_argument("--split-seed", type=int, default=0, dest="split_seed")
    pe.add_argument("--json", help="also write the result to this JSON file")
    pe.set_defaults(func=_explain)
    pv = sub.add_parser("verify", help="check a dataset folder's checksums")
    pv.add_argument("dataset")
    pv.set_defaults(func=_verify)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mammoth-data`` console script."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s")
    try:
        return int(args.func(args))
    except (BagReadError, PreprocessError, SourceConfigError, DatasetIntegrityError, FileNotFoundError,
            FileExistsError, DraftError) as err:
        print(f"ERROR {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
