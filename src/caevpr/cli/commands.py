"""`caevpr`: the user-facing commands, one subcommand each.

    caevpr config configs/paper.yaml                                      # check a configuration, make it params.yaml
    caevpr config --restore                                               # put the committed default run back
    caevpr publish <checkout> <name>                                      # a finished run into docs/results/<name>/
    caevpr longrun start|save runs/<name>                                 # a run longer than a session, in pieces
    caevpr describe --model data/models/<config> IMAGES... --out FILE   # .npy (+ .txt), .h5 (hloc) or .faiss
    caevpr match --database FILE --queries FILE [--top 5] [--out pairs.txt] [--pair db__query]
    caevpr info --model data/models/<config>
    caevpr export --model data/models/<config> --onnx FILE.onnx            # the whole descriptor, one ONNX graph

`python -m caevpr ...` is the same. Every failure names the file or option at fault and exits with status 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def cmd_describe(args) -> None:
    from ..release import describer, descriptor_files

    images = describer.gather(args.images)
    names = describer.names_of(images, args.root)
    out = Path(args.out)
    descriptor_files.check_suffix(out)
    model = describer.Describer(args.model, args.method, args.baselines, args.device, args.weights)
    partial = out.with_name(f".{out.name}.partial")
    vectors = model.describe(images, partial, chunk=args.chunk, batch_size=args.batch_size,
                                 workers=args.workers, image_format=args.format)
    descriptor_files.save(out, descriptor_files.DescriptorSet(names, vectors))
    import shutil

    shutil.rmtree(partial, ignore_errors=True)
    extra = f" and {descriptor_files.list_file(out)}" if out.suffix != ".h5" else ""
    print(f"{out}{extra}: {len(names)} descriptors of {vectors.shape[1]} dimensions ({model.method}, "
          f"{model.card.config})")


def _resolve(names: list[str], images: list[str], what: str) -> np.ndarray:
    """For each image path of the split, the row of the descriptor file that names it (the names are paths
    relative to some folder, so a name matches the path it ends with); -1 where the file has none."""
    row = {n: i for i, n in enumerate(names)}
    out = np.full(len(images), -1)
    for j, img in enumerate(images):
        parts = Path(img).as_posix().split("/")
        hits = [row[s] for s in ("/".join(parts[k:]) for k in range(len(parts))) if s in row]
        if len(set(hits)) > 1:
            raise ValueError(f"{what}: several descriptor names match {img}")
        if hits:
            out[j] = hits[0]
    return out


def truth(path: str | Path, n_queries: int, n_database: int) -> list[np.ndarray]:
    """VPR-Bench's ground truth (`ground_truth_*.npy`, read by vpr_bench.vpr_bench_rows; indices in the order
    of the image lists, as `describe` lists a folder), as each query row's positives; indices beyond the
    database (VPR-Bench pads windows at the ends) are dropped."""
    from ..datasets.vpr_bench import vpr_bench_rows

    rows = vpr_bench_rows(Path(path))
    out = [np.zeros(0, np.int64)] * n_queries
    for i, pos in rows:
        if not 0 <= i < n_queries:
            raise ValueError(f"{path}: query index {i}, but the query file holds {n_queries} descriptors; "
                             f"describe the ground truth's query images, all of them")
        out[i] = pos[(pos >= 0) & (pos < n_database)]
    if missing := n_queries - len({i for i, _ in rows}):
        raise ValueError(f"{path}: no ground truth for {missing} of the {n_queries} queries in the query file")
    return out


def _print_recall(what: str, nn, positives: list[np.ndarray], k: int) -> None:
    """Recall@1/5/10/20 (those within the k neighbours found) on stderr, after `what`."""
    from ..retrieval import metrics

    recall = metrics.recall_at_n(nn, positives, [n for n in (1, 5, 10, 20) if n <= k])
    print(f"{what}: " + ", ".join(f"R@{n} {r:.4f}" for n, r in recall.items()), file=sys.stderr)


def cmd_match(args) -> None:
    from ..release import descriptor_files
    from ..retrieval import search

    db, q = descriptor_files.load(args.database), descriptor_files.load(args.queries)
    if db.dim != q.dim:
        raise ValueError(f"{args.queries}: {q.dim}-d descriptors, but {args.database} holds {db.dim}-d ones; "
                         f"describe both with the same model and method")
    k = min(args.top, len(db.names))
    nn = search.top_k(search.InMemory(q.vectors), search.InMemory(db.vectors), k, chunk=args.chunk)
    lines = [f"{q.names[i]} {db.names[j]}" for i in range(len(q.names)) for j in nn.index[i]]
    if args.out:
        from ..run.atomic import atomic_write

        with atomic_write(args.out) as tmp:
            Path(tmp).write_text("".join(f"{ln}\n" for ln in lines))
        print(f"{args.out}: {len(lines)} pairs (top {k} of {len(db.names)} database images for {len(q.names)} queries)")
    else:
        for i in range(len(q.names)):
            for j, s in zip(nn.index[i], nn.similarity[i]):
                print(f"{q.names[i]} {db.names[j]} {s:.6f}")
    if args.truth:
        _print_recall(f"{args.truth} ({len(q.names)} queries)", nn, truth(args.truth, len(q.names), len(db.names)), k)
    if args.pair:
        from ..datasets import split

        database, query = args.pair.split("__")
        p = split.load(args.split).pair(database, query, "test")
        qrow = _resolve(q.names, p.query.images, args.queries)
        drow = _resolve(db.names, p.database.images, args.database)
        if (drow < 0).any():
            raise ValueError(f"{args.database}: {int((drow < 0).sum())} of the pair's {len(drow)} database images "
                             f"are not in it, e.g. {p.database.images[int(np.argmax(drow < 0))]}")
        keep = np.flatnonzero(qrow >= 0)
        if not len(keep):
            raise ValueError(f"{args.queries}: none of the test queries of pair {args.pair} is in it")
        positives = [drow[p.positives[i]] for i in keep]
        found = search.Neighbours(nn.index[qrow[keep]], nn.similarity[qrow[keep]])
        _print_recall(f"pair {args.pair} ({len(keep)} of its {p.n_queries} test queries)", found, positives, k)


def cmd_info(args) -> None:
    from ..release import modelcard
    from ..release.compact import TEST_METRICS

    card = modelcard.read(args.model)
    shown = json.loads(card.to_json())
    published = Path(args.model) / TEST_METRICS  # a published model folder carries its run's test metrics
    shown["test"] = (modelcard.test_metrics(card, args.eval)
                     or (json.loads(published.read_text()) if published.is_file() else None)
                     or f"no saved evaluation of {card.method} under {args.eval}")
    print(json.dumps(shown, indent=1))


def cmd_export(args) -> None:
    from ..release.onnx import export

    out = export(args.model, args.onnx, args.weights)
    print(f"{out.path}: RGB float32 (N, 3, {out.height}, {out.width}) in 0..255 -> descriptor (N, {out.dim}); "
          f"ONNX Runtime against PyTorch on a probe batch: cosine >= {out.min_cosine:.6f}")


# subcommands whose module parses its own arguments: `caevpr NAME ARGS...` is that module's main(ARGS)
DELEGATED = {
    "config": ("caevpr.config.command", "check a configuration's datasets and weights and make it params.yaml, "
                                              "or --restore the committed default run"),
    "publish": ("caevpr.release.publish", "publish a finished run into docs/results/<name>/"),
    "longrun": ("caevpr.run.longrun", "a run longer than a session in resumable pieces: start or save runs/<name>"),
}


def parser() -> argparse.ArgumentParser:
    from ..methods import registry  # the methods `describe --method` offers

    ap = argparse.ArgumentParser(prog="caevpr", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for name, (_, what) in DELEGATED.items():
        sub.add_parser(name, help=what, add_help=False)
    d = sub.add_parser("describe", help="descriptors of images with a trained model")
    d.add_argument("images", nargs="+", help="image files, folders, glob patterns or .txt lists of images")
    d.add_argument("--model", required=True, help="a trained model folder, e.g. data/models/<config>")
    d.add_argument("--out", required=True, help="descriptor file: .npy (+ .txt list), .h5 (hloc) or .faiss (+ .txt)")
    d.add_argument("--method", default="cae", help=f"one of {registry.option_help()} (default: cae)")
    d.add_argument("--baselines", default="data/baselines", help="where the baselines stage saved its PCAs")
    d.add_argument("--weights", help="the backbone's weights file, where the model's are not at hand")
    d.add_argument("--format", help="image format (rgb, or a Bayer pattern such as bayer_gbrg); default: the model's training images'")
    d.add_argument("--root", help="image names are relative to this folder (default: the images' common folder)")
    d.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    d.add_argument("--batch-size", type=int, default=16)
    d.add_argument("--workers", type=int, default=0, help="processes decoding images")
    d.add_argument("--chunk", type=int, default=256, help="images per saved chunk (a killed run resumes from the last one)")
    d.set_defaults(fn=cmd_describe)
    m = sub.add_parser("match", help="nearest database images of every query")
    m.add_argument("--database", required=True)
    m.add_argument("--queries", required=True)
    m.add_argument("--top", type=int, default=5)
    m.add_argument("--out", help="write hloc-style pairs (`query database` per line) here instead of printing scores")
    m.add_argument("--chunk", type=int, default=1024, help="query rows per block of the search (bounds its memory)")
    m.add_argument("--pair", help="also score Recall@N against this test pair of the split, e.g. summer__winter")
    m.add_argument("--split", default="data/split")
    m.add_argument("--truth", help="also score Recall@N against VPR-Bench ground truth (ground_truth_*.npy): "
                                   "query and database rows in the order of the image lists")
    m.set_defaults(fn=cmd_match)
    i = sub.add_parser("info", help="the model card of a trained model, with its test metrics where saved")
    i.add_argument("--model", required=True)
    i.add_argument("--eval", default="reports/eval", help="the evaluation's saved results")
    i.set_defaults(fn=cmd_info)
    e = sub.add_parser("export", help="the whole descriptor (pixels to L2-normalised code) as one ONNX graph")
    e.add_argument("--model", required=True, help="a trained model folder, e.g. data/models/<config>")
    e.add_argument("--onnx", required=True, help="the graph file to write, ending in .onnx")
    e.add_argument("--weights", help="the backbone's weights file, where the model's are not at hand")
    e.set_defaults(fn=cmd_export)
    return ap


def main(argv: list[str] | None = None) -> int:
    from ..datasets.images import UnreadableImageError
    from ..release.modelcard import ModelError
    from ..run.atomic import DiskFull

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in DELEGATED:
        import importlib

        return importlib.import_module(DELEGATED[argv[0]][0]).main(argv[1:])
    args = parser().parse_args(argv)
    try:
        args.fn(args)
    except (ModelError, UnreadableImageError, FileNotFoundError, ValueError, KeyError, DiskFull) as err:
        print(f"caevpr {args.command}: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
