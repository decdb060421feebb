"""Training one CAE configuration on the cached maps of the training region, resumably.

Batches stream from the feature stores (plain reads of the rows a batch needs), so memory is bounded by the
batch whatever the store size. Each epoch's order comes from a generator seeded by (seed, epoch) and a
checkpoint with model and optimiser state is written atomically after every epoch, so a killed run resumes
from its last epoch and ends with the same weights as an uninterrupted one. Adam, lr 1e-3, batch 128, MSE
to the layer-normalised map (the paper).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch
import torch.distributed as dist
import torch.nn.functional as F

from ..datasets.traversal import EvalPair
from ..models.cae import CAE, CAEConfig
from ..retrieval import metrics, search
from ..run.atomic import atomic_write
from ..run.machine import bf16_supported
from ..run.progress import note
from ..run.progress import progress as progress_bar
from ..store.checkpoints import BEST, LAST, RESUMING, STATE, save_checkpoint
from ..store.features import FeatureStore
from ..store.mapsets import JitterDraw, MapSet, jitter_draw, region_set
from ..config.params import TrainConfig

# part of a checkpoint's identity: bump it when a change to this module or cae.py alters the trained weights,
# so that a checkpoint made by older code is never resumed as if current
CODE_VERSION = 2  # 2: channels_last training
# the target is layer-normalised (unit variance per map), so an MSE this large means the run diverged
MAX_LOSS = 100.0


class TrainingDiverged(RuntimeError):
    """The loss became NaN/inf or exploded: the message names the configuration and the epoch."""


@dataclass(frozen=True)
class Ranks:
    """Where this process stands in a torchrun job: rank 0 of 1 on `device` when run alone."""

    rank: int = 0
    world: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @classmethod
    def current(cls, device: str = "auto") -> "Ranks":
        cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
        if not (dist.is_available() and dist.is_initialized()):
            return cls(device=torch.device("cuda" if cuda else "cpu"))
        local = int(os.environ.get("LOCAL_RANK", 0))
        return cls(dist.get_rank(), dist.get_world_size(), torch.device(f"cuda:{local}" if cuda else "cpu"))

    @property
    def lead(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def total(self, *values: float) -> list[float]:
        """Sums of `values` over all processes (the values themselves when alone)."""
        t = torch.tensor(values, dtype=torch.float64)
        if self.world > 1:
            dist.all_reduce(t)
        return t.tolist()


def epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    """The sample order of one epoch: depends only on (seed, epoch), so a resumed run repeats it."""
    return np.random.default_rng([seed, epoch]).permutation(n)


@torch.no_grad()
def describe(model: CAE, stores: dict[str, FeatureStore], traversal, batch_size: int = 256) -> np.ndarray:
    """CAE descriptors of a traversal's images, (N, dim) float32, L2-normalised."""
    model.eval()
    device = next(model.parameters()).device
    store = stores[traversal.name]
    rows = store.rows(traversal.images)
    out = [model.describe(torch.from_numpy(store.read(rows[a:a + batch_size])).float().to(device)).cpu().numpy()
           for a in range(0, len(rows), batch_size)]
    return np.concatenate(out)


def pair_recall(model: CAE, stores: dict[str, FeatureStore], pair: EvalPair, ns=(1, 5), cache: dict | None = None) -> dict[int, float]:
    """Recall@ns of the CAE's descriptors on a pair. `cache`: descriptors by (traversal, images), shared by the
    pairs of one validation round, so that a database two pairs share is described once."""
    cache = {} if cache is None else cache

    def described(t):
        key = (t.name, t.images)
        if key not in cache:
            cache[key] = describe(model, stores, t)
        return cache[key]

    db, q = search.InMemory(described(pair.database)), search.InMemory(described(pair.query))
    return metrics.recall_at_n(search.top_k(q, db, max(ns)), pair.positives, ns)


def raw_recall(stores: dict[str, FeatureStore], pair: EvalPair, ns=(1, 5)) -> dict[int, float]:
    """Recall of the raw backbone map (flattened, L2-normalised) on a pair: the baseline the CAE must beat."""
    db = search.RawMaps(stores[pair.database.name], stores[pair.database.name].rows(pair.database.images))
    q = search.RawMaps(stores[pair.query.name], stores[pair.query.name].rows(pair.query.images))
    return metrics.recall_at_n(search.top_k(q, db, max(ns), chunk=256), pair.positives, ns)


@torch.no_grad()
def reconstruction_loss(model: CAE, maps: MapSet, batch_size: int) -> float:
    model.eval()
    device = next(model.parameters()).device
    total = 0.0
    for a in range(0, len(maps), batch_size):
        recon, target = model(maps.read(np.arange(a, min(a + batch_size, len(maps)))).to(device))
        total += F.mse_loss(recon, target, reduction="sum").item() / target[0].numel()
    return total / len(maps)


@dataclass
class Result:
    """What a finished run leaves: its history, where the checkpoints are, and the summary metrics."""

    history: pd.DataFrame
    folder: Path
    summary: dict


def training_precision(fast: bool, device: torch.device) -> str:
    """`bf16-autocast` for `train.fast` where the hardware has bf16 (CUDA, or a CPU with AVX512-BF16 or
    AMX), else `fp32`: on a CPU without either, bf16 autocast is emulated and a training step ran 3x slower
    than in fp32 (bench/train.py on an Intel Xeon without native bf16)."""
    return "bf16-autocast" if fast and (device.type == "cuda" or bf16_supported()) else "fp32"


def shape_of(cfg: TrainConfig) -> dict:
    """The configuration without its seed (the seed has its own key in a checkpoint's identity), and without an
    empty recipe (as checkpoints made before recipes existed have it)."""
    return {k: v for k, v in asdict(cfg).items() if k != "seed" and not (k == "recipe" and not v)}


def train(
    cfg: TrainConfig,
    tp,
    train_set: MapSet | JitterDraw | DeferredJitter,
    val_set: MapSet,
    val_pairs: list[EvalPair],
    stores: dict[str, FeatureStore],
    folder: str | Path,
    progress: Callable[[dict], None] | None = None,
) -> Result:
    """Train (or resume, or just reload) configuration `cfg` with `train` params `tp`; checkpoints in `folder`.

    Every epoch: training loss and validation reconstruction loss; every `tp.eval_every` epochs (and at
    epoch 0, the untrained encoder) validation Recall@1/5, averaged over `val_pairs`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ranks = Ranks.current(getattr(tp, "device", "auto"))
    processes = getattr(tp, "processes", 1)
    precision = training_precision(tp.fast, ranks.device)
    identity = {
        "code_version": CODE_VERSION, "config": shape_of(cfg), "in_shape": list(train_set.shape), "batch_size": tp.batch_size, "lr": tp.lr,
        "seed": cfg.seed, "precision": precision, "train_maps": train_set.fingerprint(), "val_maps": val_set.fingerprint(),
    }
    if processes > 1:
        identity["processes"] = processes  # per-process BatchNorm statistics (on the CPU) change the weights
    torch.manual_seed(cfg.seed)
    model = CAE(CAEConfig(tuple(train_set.shape), cfg.d1, cfg.d2, cfg.d3, cfg.variant)).to(ranks.device)
    model = model.to(memory_format=torch.channels_last)  # ~13% faster convolutions on the CPU (bench/train.py)
    opt = torch.optim.Adam(model.parameters(), lr=tp.lr, betas=(0.9, 0.999), weight_decay=0.0)
    state_file = folder / STATE
    history, start, best = resume(state_file, identity, model, opt, tp.epochs, ranks, cfg.name)
    if start < tp.epochs and processes != ranks.world:
        raise RuntimeError(
            f"{cfg.name}: train.processes = {processes} but this is {ranks.world} process(es); run it with "
            f"`torchrun --nproc_per_node {processes} -m caevpr.stages.train ...` (the train stage does so itself)"
        )
    deferred = train_set if isinstance(train_set, DeferredJitter) else None
    if deferred is not None and start < tp.epochs:  # epochs left: make the copies (the lead process first)
        if ranks.lead:
            train_set = deferred.make()
        ranks.barrier()
        if not ranks.lead:
            train_set = deferred.make()  # the lead's complete stores, reused
    net = model
    if ranks.world > 1:
        if ranks.device.type == "cuda":
            net = torch.nn.SyncBatchNorm.convert_sync_batchnorm(net)
        net = torch.nn.parallel.DistributedDataParallel(net, device_ids=[ranks.device] if ranks.device.type == "cuda" else None)
        model = net.module

    def evaluate(epoch: int, train_loss: float, seconds: float) -> dict:
        row = {"epoch": epoch, "train_loss": train_loss, "val_loss": reconstruction_loss(model, val_set, tp.batch_size),
               "val_r1": math.nan, "val_r5": math.nan, "seconds": seconds}
        if epoch % tp.eval_every == 0 or epoch == tp.epochs:
            cache = {}  # one model, one round: each traversal described once
            r = [pair_recall(model, stores, p, cache=cache) for p in val_pairs]
            row["val_r1"] = float(np.mean([x[1] for x in r]))
            row["val_r5"] = float(np.mean([x[5] for x in r]))
        return row

    if start == 0 and not history and ranks.lead:
        history.append(evaluate(0, math.nan, 0.0))
    autocast = dict(device_type=ranks.device.type, dtype=torch.bfloat16, enabled=precision == "bf16-autocast")
    for epoch in range(start + 1, tp.epochs + 1):
        started = time.perf_counter()
        train_loss = train_epoch(net, opt, train_set.for_epoch(cfg.seed, epoch), cfg, epoch, tp, ranks, autocast)
        if ranks.lead:
            row = evaluate(epoch, train_loss, time.perf_counter() - started)
            history.append(row)
            if not math.isnan(row["val_r1"]) and (best is None or row["val_r1"] > best["val_r1"]):
                best = {"epoch": epoch, "val_r1": row["val_r1"], "val_r5": row["val_r5"]}
                save_checkpoint({"config": asdict(cfg), "epoch": epoch, "model": model.state_dict()}, folder / BEST)
            save_checkpoint({"identity": identity, "epoch": epoch, "model": model.state_dict(), "optimizer": opt.state_dict(),
                   "history": history, "best": best}, state_file)
            note(epoch_line(cfg.name, row, tp.epochs, [h["seconds"] for h in history[len(history) - (epoch - start):]]))
            if progress:
                progress(row)
        ranks.barrier()
    if not ranks.lead:
        return Result(history=pd.DataFrame(), folder=folder, summary={})
    save_checkpoint({"config": asdict(cfg), "epoch": tp.epochs, "model": model.state_dict()}, folder / LAST)
    if deferred is not None and deferred.folder.exists():  # trained: its copies are not needed again
        shutil.rmtree(deferred.folder)
    hist = pd.DataFrame(history)
    summary = summarise(cfg, hist, best, model.dim, len(train_set), precision, [raw_recall(stores, p) for p in val_pairs])
    return Result(history=hist, folder=folder, summary=summary)


def resume(state_file: Path, identity: dict, model, opt, epochs: int, ranks: Ranks, name: str) -> tuple[list, int, dict | None]:
    """(history, epochs done, best epoch) of a checkpoint made for exactly this `identity`, its model and optimiser
    state loaded; a fresh start ([], 0, None) when there is none or it is another setting's."""
    if not state_file.is_file():
        return [], 0, None
    state = torch.load(state_file, map_location=ranks.device, weights_only=True)
    if state["identity"] == identity and state["epoch"] <= epochs:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        if ranks.lead:
            print(RESUMING.format(name=name, epoch=state["epoch"], epochs=epochs))
        return state["history"], state["epoch"], state["best"]
    if ranks.lead:
        print(f"{state_file}: checkpoint of another setting (or more epochs); training from scratch")
    return [], 0, None


def train_epoch(net, opt, epoch_set, cfg: TrainConfig, epoch: int, tp, ranks: Ranks, autocast: dict) -> float:
    """One epoch over `epoch_set` in the (seed, epoch) order, each process its share of every global batch;
    the mean training loss over all processes. A loss that is not finite or above MAX_LOSS stops the run."""
    net.train()
    order = epoch_order(len(epoch_set), cfg.seed, epoch)
    total, count = 0.0, 0
    batches = range(0, len(order), tp.batch_size)
    for a in progress_bar(batches, desc=f"{cfg.name} epoch {epoch}/{tp.epochs}", leave=False, disable=not ranks.lead):
        idx = order[a:a + tp.batch_size][ranks.rank::ranks.world]  # this process's share of the global batch
        if len(order[a:a + tp.batch_size]) < ranks.world:
            continue  # a last batch too small to give every process a sample
        with torch.autocast(**autocast):
            recon, target = net(epoch_set.read(idx).to(ranks.device).contiguous(memory_format=torch.channels_last))
            loss = F.mse_loss(recon.float(), target)
        batch_sum, batch_n = ranks.total(loss.item() * len(idx), len(idx))
        if not math.isfinite(batch_sum) or batch_sum / batch_n > MAX_LOSS:
            raise TrainingDiverged(
                f"{cfg.name}: training loss became {batch_sum / batch_n:.4g} at epoch {epoch}, batch {a // tp.batch_size} "
                f"(limit {MAX_LOSS}); lower train.lr or check the feature store for bad values"
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total, count = total + batch_sum, count + int(batch_n)
    return total / count


def summarise(cfg: TrainConfig, hist: pd.DataFrame, best: dict | None, dim: int, train_images: int, precision: str,
              raw: list[dict[int, float]]) -> dict:
    """The training's summary (reports/metrics/train_<config>.json): the last epoch's losses and validation
    recall, the best epoch's, the untrained encoder's and the raw map's (`raw`: its recall per validation pair)."""
    last = hist.iloc[-1]
    evaluated = hist.dropna(subset=["val_r1"])
    return {
        "config": cfg.name, "backbone": cfg.backbone, "d1": cfg.d1, "d2": cfg.d2, "d3": cfg.d3, "variant": cfg.variant,
        "seed": cfg.seed,
        "dim": dim, "epochs": int(last["epoch"]), "train_images": train_images, "precision": precision,
        "train_loss": float(last["train_loss"]), "val_loss": float(last["val_loss"]),
        "val_r1": float(evaluated["val_r1"].iloc[-1]), "val_r5": float(evaluated["val_r5"].iloc[-1]),
        "untrained_val_r1": float(evaluated["val_r1"].iloc[0]),
        "raw_val_r1": float(np.mean([r[1] for r in raw])), "raw_val_r5": float(np.mean([r[5] for r in raw])),
        "best_epoch": best["epoch"] if best else 0, "best_val_r1": best["val_r1"] if best else float("nan"),
    }  # no timing here: the metrics of two identical runs are byte-identical (seconds per epoch: the history)


def epoch_line(name: str, row: dict, epochs: int, seconds: list[float]) -> str:
    """One finished epoch for the terminal: losses, validation Recall@1 when measured, seconds and the time
    left at the mean pace of the epochs this run has trained (`seconds`)."""
    left = (epochs - row["epoch"]) * float(np.mean(seconds)) if seconds else 0.0
    r1 = "" if math.isnan(row["val_r1"]) else f", val R@1 {row['val_r1']:.3f}"
    return (f"{name} epoch {row['epoch']}/{epochs}: train loss {row['train_loss']:.4f}, val loss {row['val_loss']:.4f}{r1}, "
            f"{row['seconds']:.0f} s, ETA {left / 60:.0f} min")


def write_reports(result: Result, metrics_file: str | Path, history_file: str | Path) -> None:
    """The run's summary as a metrics JSON (DVC metrics) and its per-epoch history as CSV (DVC plots)."""
    with atomic_write(metrics_file) as tmp:
        Path(tmp).write_text(json.dumps(result.summary, indent=1))
    with atomic_write(history_file) as tmp:
        result.history.to_csv(tmp, index=False, float_format="%.6g")


# ---------------------------------------------------------------- one configuration, from the pipeline's files

@dataclass
class Inputs:
    """What training one configuration reads: its maps, the validation pairs and the stores behind them."""

    train_set: MapSet | JitterDraw | DeferredJitter
    val_set: MapSet
    val_pairs: list[EvalPair]
    stores: dict[str, FeatureStore]


JITTERED = "jittered"  # in a jitter recipe's model folder, while it trains: its colour-jittered copies


@dataclass(frozen=True, eq=False)
class DeferredJitter:
    """A jitter recipe's training maps before their copies are made: the draw over the identities the copies will
    have (all that a checkpoint's identity reads, `MapSet.fingerprint`), and how to make them. `train` makes them
    only when epochs are left, in the CAE's folder, and removes them once it is trained, so that a finished CAE
    reloads without them: the real AlexNet run's four copies are 14,304 extractions (19 minutes to 2 hours on 2 cores,
    docs/method.md) that every fresh checkout would otherwise repeat."""

    planned: JitterDraw
    make: Callable[[], JitterDraw]
    folder: Path

    def __len__(self) -> int:
        return len(self.planned)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.planned.shape

    def fingerprint(self) -> str:
        return self.planned.fingerprint()


def deferred_jitter(fp, bp, s, stores: dict[str, FeatureStore], folder: str | Path) -> DeferredJitter:
    """`fp.jitter_copies` colour-jittered copies of every training image of split `s` for backbone `bp`, to be made in
    `folder`. Each copy's identity is its plain store's with the training images only and the copy's number: what
    `features.identity` gives the extracted store (checked when it is made)."""
    from ..store import features

    folder = Path(folder)
    names = [n for n in features.store_names(s, fp.jitter_copies) if features.JITTER in n]
    planned = {}
    for n in names:
        base, _, k = n.partition(features.JITTER)
        images, plain = list(s.in_region(base, "train").images), stores[base].index
        planned[n] = FeatureStore(path=folder / n, index={**{key: v for key, v in plain.items() if key != "made"}, "jitter": int(k),
                                                          "images": images, "shape": [len(images), *plain["shape"][1:]]})

    def make() -> JitterDraw:
        from ..models.backbones import load_backbone
        from ..store.extract import extract_traversal

        backbone, made = load_backbone(bp.name, bp.weights, bp.preprocess), {}
        for n in names:
            base, _, k = n.partition(features.JITTER)
            made[n] = extract_traversal(backbone, bp, fp, s.in_region(base, "train"), folder / n, n, jitter=int(k))
            got = {key: v for key, v in made[n].index.items() if key != "made"}
            if got != planned[n].index:
                differ = sorted(key for key in set(got) | set(planned[n].index) if got.get(key) != planned[n].index.get(key))
                raise features.StaleStoreError(f"{made[n].path}: the jittered copy differs from its plain store in {differ}; "
                                               f"rerun the features stage (dvc repro features)")
        return jitter_draw(s, {**stores, **made})

    return DeferredJitter(jitter_draw(s, {**stores, **planned}), make, folder)


def inputs(P, cfg: TrainConfig, split_dir: str | Path = "data/split", features_dir: str | Path = "data/features",
           models_dir: str | Path = "data/models") -> Inputs:
    """Open the split and the configuration's backbone stores as the train stage does (a recipe with jitter: its
    copies deferred, `deferred_jitter`, into its folder under `models_dir`)."""
    from ..datasets import split
    from ..store import features

    bp = next(b for b in P.features.backbones if b.name == cfg.backbone)
    s = split.load(split_dir)
    stores = features.open_stores(features_dir, bp, P.features, features.store_names(s))
    if P.train.jitters(cfg.recipe):
        train_set = deferred_jitter(P.features, bp, s, stores, Path(models_dir) / cfg.name / JITTERED)
    else:
        train_set = region_set(s, stores, "train")
    return Inputs(train_set, region_set(s, stores, "val"),
                  s.training_validation_pairs(), stores)


def launch(processes: int, params_path: str, cfg: TrainConfig, split_dir, features_dir, models_dir) -> None:
    """Train `cfg` in `processes` processes with torchrun (what the train stage does when train.processes > 1)."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}",
           "-m", "caevpr.stages.train", "--params", str(params_path), "--backbone", cfg.backbone, "--d1", str(cfg.d1),
           "--d2", str(cfg.d2), "--d3", str(cfg.d3), "--variant", cfg.variant, "--seed", str(cfg.seed), "--recipe", cfg.recipe,
           "--split", str(split_dir),
           "--features", str(features_dir), "--models", str(models_dir)]
    print(" ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True)


def run_stage(P, cfg: TrainConfig, data: Inputs, params_path: str, split_dir, features_dir, models_dir) -> Result:
    """The train stage of one configuration: trained here (or, with train.processes > 1, by torchrun, this process
    then reloading the finished checkpoint), resumed or reloaded; its reports written; and for a CAE whose codes the
    evaluation whitens (methods/cae_whiten.py), the PCA of its codes made once, beside it."""
    from ..methods import cae_whiten
    from ..store.checkpoints import load_model

    if P.train.processes > 1:
        launch(P.train.processes, params_path, cfg, split_dir, features_dir, models_dir)
    folder = Path(models_dir) / cfg.name
    result = train(cfg, P.train.recipe_for(cfg.recipe), data.train_set, data.val_set, data.val_pairs, data.stores, folder)
    write_reports(result, f"reports/metrics/train_{cfg.name}.json", f"reports/train/{cfg.name}.csv")
    if cae_whiten.whitens(cfg.cae_name):
        cae_whiten.code_whitening(load_model(folder / LAST, data.train_set.shape), data.train_set, folder)
    return result


def main(argv: list[str] | None = None) -> int:
    """`python -m caevpr.stages.train ...` alone, or `torchrun --nproc_per_node N -m caevpr.stages.train ...`: train one
    configuration into <models>/<config>/ (the train stage then finds it complete and only reports it)."""
    from ..config import params

    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--backbone", required=True)
    ap.add_argument("--d1", type=int, required=True)
    ap.add_argument("--d2", type=int, required=True)
    ap.add_argument("--d3", type=int, required=True)
    ap.add_argument("--variant", default="c1")
    ap.add_argument("--seed", type=int, default=43)
    ap.add_argument("--recipe", default="", help="a recipe of train.recipes (default: train's own settings)")
    ap.add_argument("--split", default="data/split")
    ap.add_argument("--features", default="data/features")
    ap.add_argument("--models", default="data/models")
    args = ap.parse_args(argv)
    P = params.load(args.params)
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1:
        cuda = P.train.device == "cuda" or (P.train.device == "auto" and torch.cuda.is_available())
        if cuda:
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", 0)))
        dist.init_process_group("nccl" if cuda else "gloo")
    cfg = TrainConfig(args.backbone, args.d1, args.d2, args.d3, args.variant, args.seed, args.recipe)
    data = inputs(P, cfg, args.split, args.features, args.models)
    result = train(cfg, P.train.recipe_for(cfg.recipe), data.train_set, data.val_set, data.val_pairs, data.stores,
                   Path(args.models) / cfg.name)
    if dist.is_initialized():
        dist.destroy_process_group()
    if result.summary:
        print(json.dumps(result.summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
