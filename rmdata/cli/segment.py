"""The ``rmdata segment`` commands (the support database, training, evaluation, prediction) and ``rmdata scene``
(an RGB-D frame or a ROS bag to the scene table): thin layers over ``rmdata.segment``, imported only when run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rmdata.cli.help import MAX_LISTED
from rmdata.errors import EXIT_FAIL, EXIT_OK


def _segment_db(args: argparse.Namespace) -> int:
    from rmdata.segment.database import add_pair, load_database, validate_database
    from rmdata.segment.retrieval import find_part

    root = Path(args.db)
    if args.db_command == "build":
        from rmdata.segment.build import BuildConfig, build_database

        cfg = BuildConfig(out=root, tasks=tuple(t for t in args.tasks.split(",") if t), seeds=args.seeds,
                          first_seed=args.seed, image_size=args.image_size,
                          views=tuple(v for v in args.view.split(",") if v), min_pixels=args.min_pixels,
                          hover=not args.no_hover, query_seeds=args.query_seeds,
                          held_out_parts=tuple(p.strip() for p in args.held_out.split(",") if p.strip()),
                          image_format=args.image_format, append=args.append, progress=not args.no_progress)
        print("\n".join(build_database(cfg).lines()))
        return EXIT_OK
    if args.db_command == "add":
        pair = add_pair(root, args.part, Path(args.image), Path(args.mask), synonyms=tuple(args.synonym))
        print(f"added {pair.image} + {pair.mask} ({pair.width}x{pair.height}) to {args.part!r} in {root}")
        return EXIT_OK
    if args.db_command == "check":
        problems = validate_database(root)
        for problem in problems[:MAX_LISTED]:
            print(f"{root}: {problem}")
        if not problems:
            db = load_database(root)
            print(f"{root}: {len(db)} parts, {db.n_pairs} support pairs, no problem")
        return EXIT_FAIL if problems else EXIT_OK
    entry = find_part(load_database(root), args.query, strategy=args.strategy)
    print(f"{entry.description}: {len(entry.pairs)} support pairs in {entry.folder}"
          + (f" (synonyms: {', '.join(entry.synonyms)})" if entry.synonyms else ""))
    return EXIT_OK
  # problems of an export listed one by one


def _segment_train(args: argparse.Namespace) -> int:
    from rmdata.segment.train import TrainConfig, train

    cfg = TrainConfig(database=Path(args.db), out=Path(args.out), backbone=args.backbone,
                      pretrained=False if args.random_init else None,
                      weights=Path(args.weights) if args.weights else None, shots=args.shots,
                      n_keep=args.n_keep, steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed,
                      held_out_parts=_names(args.held_out), flip=not args.no_flip, save_every=args.save_every,
                      resume=args.resume,
                      threads=args.threads, progress=not args.no_progress)
    print(train(cfg).line())
    return EXIT_OK


def _segment_eval(args: argparse.Namespace) -> int:
    import numpy as np

    from rmdata.segment.evaluate import evaluate, grid_png, render_queries
    from rmdata.segment.segmenter import Segmenter
    from rmdata.segment.train import held_out_parts

    seg = Segmenter.load(args.checkpoint, args.db, pool=args.pool, n_keep=args.n_keep)
    frames = render_queries(args.db, per_view=args.per_view, tasks=_names(args.tasks), progress=not args.no_progress)
    report = evaluate(seg, frames, held_out_parts(args.db))
    if args.json:
        rows = {name: {"held_out": p.held_out, "queries": p.queries, "iou": p.iou,
                       "axis_deg": float(np.mean(p.axis_deg)) if p.axis_deg else None,
                       "centre_m": float(np.mean(p.centre_m)) if p.centre_m else None}
                for name, p in report.parts.items()}
        print(json.dumps({"miou_seen": report.miou(False), "miou_held_out": report.miou(True),
                          "fb_iou_seen": report.fb_iou(False), "fb_iou_held_out": report.fb_iou(True),
                          "axis_seen": report.axis(False), "truth_vs_exact_seen": report.axis(False, truth=True),
                          "seconds_per_query": report.seconds_per_query,
                          "parts": rows}, indent=2))
    else:
        print(report.table())
        print(f"\n{report.seconds_per_query * 1000:.0f} ms per query (supports cached, {seg.n_keep} kept of "
              f"{seg.pool})")
    if args.png:
        print(f"written: {grid_png(report, args.png)}")
    return EXIT_OK


def _segment_predict(args: argparse.Namespace) -> int:
    from rmdata.errors import ConfigError
    from rmdata.segment.images import encode_png, read_rgb
    from rmdata.segment.segmenter import Segmenter

    rgb, problems = read_rgb(Path(args.image))
    if problems:
        raise ConfigError(f"{args.image}: {'; '.join(problems)}")
    seg = Segmenter.load(args.checkpoint, args.db, pool=args.pool, n_keep=args.n_keep)
    mask = seg.predict(rgb, args.part, threshold=args.threshold)
    entry = seg.supports(args.part).entry
    Path(args.out).write_bytes(encode_png(mask.astype("uint8") * 255))
    print(f"{entry.description}: {int(mask.sum())} of {mask.size} pixels -> {args.out}")
    return EXIT_OK


def _scene(args: argparse.Namespace) -> int:
    import sys

    from rmdata.errors import ConfigError
    from rmdata.segment import rgbd_io
    from rmdata.segment.images import encode_png
    from rmdata.segment.rgbd import scene_from_rgbd, scene_text
    from rmdata.segment.segmenter import Segmenter

    parts = _names(args.parts)
    if not parts:
        raise ConfigError("--parts names no part; e.g. --parts \"drawer handle,cabinet\"")
    if bool(args.bag) == bool(args.rgb):
        raise ConfigError("give either --rgb/--depth/--intrinsics (files) or --bag (a ROS bag)")
    extrinsic = rgbd_io.load_extrinsics(args.extrinsics) if args.extrinsics else None
    if args.bag:
        frame = rgbd_io.read_bag_frame(args.bag, args.color_topic, args.depth_topic, args.info_topic,
                                       index=args.index, depth_scale=args.depth_scale, extrinsic=extrinsic)
    else:
        if not (args.depth and args.intrinsics):
            raise ConfigError("--rgb needs --depth and --intrinsics too")
        frame = rgbd_io.load_frame_files(args.rgb, args.depth, args.intrinsics, args.extrinsics,
                                         depth_scale=args.depth_scale)
    seg = Segmenter.load(args.checkpoint, args.db, pool=args.pool, n_keep=args.n_keep)
    masks = {name: seg.predict(frame.rgb, name) for name in parts}
    if args.masks_out:
        out = Path(args.masks_out)
        out.mkdir(parents=True, exist_ok=True)
        for name, mask in masks.items():
            png = encode_png(mask.astype("uint8") * 255)
            (out / f"{name.replace(' ', '_').replace('/', '_')}.png").write_bytes(png)
    result = scene_from_rgbd(frame, masks)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2, ensure_ascii=False))
    else:
        print(scene_text(result, args.instruction or None, args.representation))
    for note in (*frame.notes, *result.notes, *(f"{n.name}: {n.error}" for n in result.failed)):
        print(f"note: {note}", file=sys.stderr)
    return EXIT_FAIL if result.failed else EXIT_OK


def _names(text: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in text.split(",") if p.strip())


def _add_segmenter_options(p: argparse.ArgumentParser) -> None:
    from rmdata.segment.defaults import DEFAULT_CHECKPOINT, DEFAULT_DATABASE

    p.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                   help="a trained segmenter folder (default: the bundled one, datasets/segmenter)")
    p.add_argument("--db", default=str(DEFAULT_DATABASE),
                   help="the support database (default: the bundled one, datasets/support_db)")
    p.add_argument("--pool", type=int, default=16, help="support pairs taken from the part (default %(default)s)")
    p.add_argument("--n-keep", type=int, default=5,
                   help="N': supports the network keeps by pruning (default %(default)s)")


def add_segment_parsers(sub) -> None:
    """``segment`` and its subcommands on the CLI's subparsers."""
    sg = sub.add_parser("segment", help="part segmentation for real cameras: support database, network, recipes")
    sgs = sg.add_subparsers(dest="segment_command", metavar="WHAT", required=True)
    dbp = sgs.add_parser("db", help="the support database: part descriptions -> support images with masks")
    dbs = dbp.add_subparsers(dest="db_command", metavar="ACTION", required=True)
    da = dbs.add_parser("add", help="add an image and its mask (grey, thresholded at 127) as a support of a part")
    da.add_argument("db", help="the database folder (created when new)")
    da.add_argument("--part", required=True, help='the part\'s description, e.g. "drawer handle"')
    da.add_argument("--image", required=True, help="the RGB image file")
    da.add_argument("--mask", required=True, help="the mask file: the part white on black, the image's size")
    da.add_argument("--synonym", action="append", default=[], help="another name of the part (repeatable)")
    dc = dbs.add_parser("check", help="check every pair (files, sizes, binary non-empty masks, names); exit 1 on "
                                      "problems")
    dc.add_argument("db", help="the database folder")
    df = dbs.add_parser("find", help="which part a description retrieves (exit 1 and the nearest ones on a miss)")
    df.add_argument("db", help="the database folder")
    df.add_argument("query", help='a part description, e.g. "the handle of the drawer"')
    df.add_argument("--strategy", choices=("tokens", "naive"), default="tokens",
                    help="tokens: normalised words, synonyms, ranked (default); naive: the paper's key that hits "
                         "the query the most")
    dbb = dbs.add_parser("build", help="render the tasks' parts with their true masks into a support database, and "
                                        "list held-out query scenes (queries.json)")
    dbb.add_argument("db", help="the database folder (new, or --append)")
    dbb.add_argument("--tasks", default="", help="comma-separated tasks (default: all)")
    dbb.add_argument("--seeds", type=int, default=4, help="reset seeds per task and view (default %(default)s)")
    dbb.add_argument("--seed", type=int, default=0, help="first support seed (queries start 10000 later)")
    dbb.add_argument("--image-size", type=int, default=256, help="camera resolution (default %(default)s)")
    dbb.add_argument("--image-format", choices=("jpeg", "png"), default="jpeg",
                     help="how support images are stored (default %(default)s: a quarter of PNG's size; masks are PNG)")
    dbb.add_argument("--view", default="", help="camera views, comma-separated (default: every view of a task)")
    dbb.add_argument("--min-pixels", type=int, default=64,
                     help="a part covering fewer pixels in a frame gets no support from it (default %(default)s)")
    dbb.add_argument("--no-hover", action="store_true",
                     help="only the reset frames (default: also one with the gripper above the manipulated part)")
    dbb.add_argument("--query-seeds", type=int, default=4, help="held-out query seeds per task and view")
    dbb.add_argument("--held-out", default="", help="part names training leaves out (evaluated as unseen parts; their "
                     "supports stay, as a few-shot test hands them)")
    dbb.add_argument("--append", action="store_true", help="add to an existing database")
    dbb.add_argument("--no-progress", action="store_true", help="no progress lines")
    for q in (da, dc, df, dbb):
        q.set_defaults(func=_segment_db)

    from rmdata.segment.defaults import DEFAULT_DATABASE

    st = sgs.add_parser("train", help="train the segmenter's heads on a support database (episodic few-shot)")
    st.add_argument("--db", default=str(DEFAULT_DATABASE), help="the support database (default: datasets/support_db)")
    st.add_argument("--out", required=True, help="the checkpoint folder (new, or --resume)")
    st.add_argument("--backbone", default="efficientnet-lite0",
                    help="efficientnet-lite0 (default; ImageNet weights shipped), resnet50, resnet101, swin_b")
    st.add_argument("--weights", default="", help="a local backbone weights file (.safetensors)")
    st.add_argument("--random-init", action="store_true", help="do not load the backbone's shipped weights")
    st.add_argument("--shots", type=int, default=5, help="supports per episode (default %(default)s)")
    st.add_argument("--n-keep", type=int, default=None, help="N' kept by pruning (default: every support)")
    st.add_argument("--steps", type=int, default=2000, help="training steps (default %(default)s)")
    st.add_argument("--batch", type=int, default=8, help="episodes per step (default %(default)s)")
    st.add_argument("--lr", type=float, default=1e-3, help="learning rate (default %(default)s)")
    st.add_argument("--seed", type=int, default=0, help="the sampler's and the heads' seed")
    st.add_argument("--held-out", default="", help="parts left out besides queries.json's held-out parts")
    st.add_argument("--no-flip", action="store_true", help="do not add the pairs mirrored left-right")
    st.add_argument("--save-every", type=int, default=250, help="steps between checkpoints (default %(default)s)")
    st.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    st.add_argument("--threads", type=int, default=None, help="CPU threads for torch (default: torch's choice)")
    st.add_argument("--no-progress", action="store_true", help="no progress bar")
    st.set_defaults(func=_segment_train)
    se = sgs.add_parser("eval", help="mIoU and FB-IoU on the database's held-out scenes (seen and held-out parts), "
                                     "and the scene table's axis and centre error")
    _add_segmenter_options(se)
    se.add_argument("--per-view", type=int, default=None, help="at most this many scenes per task and view")
    se.add_argument("--tasks", default="", help="only these tasks (comma-separated)")
    se.add_argument("--png", default="", help="write a grid of query / predicted / true masks here")
    se.add_argument("--json", action="store_true", help="print the scores as JSON")
    se.add_argument("--no-progress", action="store_true", help="no progress lines")
    se.set_defaults(func=_segment_eval)
    sp = sgs.add_parser("predict", help="segment a described part in an image: the mask as a PNG")
    _add_segmenter_options(sp)
    sp.add_argument("--image", required=True, help="the RGB image")
    sp.add_argument("--part", required=True, help='the part\'s description, e.g. "drawer handle"')
    sp.add_argument("--out", required=True, help="the mask PNG to write (white = the part)")
    sp.add_argument("--threshold", type=float, default=0.5, help="probability above which a pixel is the part")
    sp.set_defaults(func=_segment_predict)


def add_scene_parser(sub) -> None:
    """``scene``: an RGB-D frame (files or a ROS bag) -> masks -> points -> the scene table the model reads."""
    from rmdata.segment.defaults import COLOR_TOPIC, DEPTH_SCALE, DEPTH_TOPIC, INFO_TOPIC

    sc = sub.add_parser("scene", help="a real camera's RGB-D frame (files or a ROS bag) to the scene table / prompt",
                        description="Segments each named part with the support-query segmenter, back-projects its "
                                    "mask with the depth, cleans the cloud (mask edges, depth holes, outliers) and "
                                    "fits the part's box and axes as the simulators do. Prints the scene table (or, "
                                    "with --instruction, the round-1 prompt; --json for records). Exit 1 when a part "
                                    "gave no row (why: on stderr).")
    sc.add_argument("--parts", required=True, help='comma-separated part descriptions, e.g. "drawer handle,cabinet"')
    sc.add_argument("--rgb", default="", help="the colour image")
    sc.add_argument("--depth", default="", help="the depth aligned to it: 16-bit PNG (units of --depth-scale) or .npy")
    sc.add_argument("--intrinsics", default="", help='JSON: {"K": 3x3} or {"fx","fy","cx","cy"} or camera_info "k"')
    sc.add_argument("--extrinsics", default="", help='JSON: {"T_world_camera": 4x4} or {"T_camera_world": 4x4} '
                                                     "(default: the camera frame is the world)")
    sc.add_argument("--depth-scale", type=float, default=DEPTH_SCALE, help="metres per depth unit (default 0.001)")
    sc.add_argument("--bag", default="", help="a ROS 1 .bag or ROS 2 bag folder instead of the files")
    sc.add_argument("--color-topic", default=COLOR_TOPIC, help="default %(default)s (Image or CompressedImage)")
    sc.add_argument("--depth-topic", default=DEPTH_TOPIC, help="default %(default)s (16UC1 mm or 32FC1 m)")
    sc.add_argument("--info-topic", default=INFO_TOPIC, help="default %(default)s")
    sc.add_argument("--index", type=int, default=0, help="which colour frame of the bag (negative: from the end)")
    sc.add_argument("--instruction", default="", help="print the round-1 prompt for this task instruction")
    sc.add_argument("--representation", choices=("axis", "euler"), default="axis")
    sc.add_argument("--masks-out", default="", help="also write each part's predicted mask into this folder")
    sc.add_argument("--json", action="store_true", help="print the scene records and per-part notes as JSON")
    _add_segmenter_options(sc)
    sc.set_defaults(func=_scene)
