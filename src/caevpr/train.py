"""Training one CAE configuration on the cached maps of the training region, resumably.

Batches stream from the feature stores (plain reads of the rows a batch needs), so memory is bounded by the
batch whatever the store size. Each epoch's order comes from a generator seeded by (seed, epoch) and a
checkpoint with model and optimiser state is written atomically after every epoch, so a killed run resumes
from its last epoch and ends with the same weights as an uninterrupted one. Adam, lr 1e-3, batch 128, MSE
to the layer-normalised map (the paper).
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from tqdm import tqdm

from . import metrics, retrieval
from .cae import CAE, CAEConfig
from .data import EvalPair
from .features import JITTER, FeatureStore
from .io import atomic_write

STATE, LAST, BEST = "state.pt", "last.pt", "best.pt"
# part of a checkpoint's identity: bump it when a change to this module or cae.py alters the trained weights,
# so that a checkpoint made by older code is never resumed as if current
CODE_VERSION = 1
# the target is layer-normalised (unit variance per map), so an MSE this large means the run diverged
MAX_LOSS = 100.0


class TrainingDiverged(RuntimeError):
    """The loss became NaN/inf or exploded: the message names the configuration and the epoch."""


@dataclass(frozen=True)
class TrainConfig:
    """One configuration of the sweep: backbone and CAE shape."""

    backbone: str
    d1: int
    d2: int
    d3: int
    variant: str = "c1"

    @property
    def name(self) -> str:
        return f"{self.backbone}_{self.d1}-{self.d2}-{self.d3}_{self.variant}"


@dataclass(frozen=True, eq=False)
class MapSet:
    """Maps drawn from several stores: sample i is row `rows[i]` of store `which[i]`."""

    stores: tuple[FeatureStore, ...]
    which: np.ndarray
    rows: np.ndarray

    @classmethod
    def of(cls, parts: list[tuple[FeatureStore, np.ndarray]]) -> "MapSet":
        parts = [(s, np.asarray(r, dtype=np.int64)) for s, r in parts if len(r)]
        if not parts:
            raise ValueError("no maps: the split left no images in this region")
        which = np.concatenate([np.full(len(r), i) for i, (_, r) in enumerate(parts)])
        return cls(tuple(s for s, _ in parts), which, np.concatenate([r for _, r in parts]))

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.stores[0].shape[1:]

    def read(self, idx: np.ndarray) -> torch.Tensor:
        """float32 maps of samples `idx`, in that order."""
        out = np.empty((len(idx), *self.shape), dtype=np.float16)
        for s in np.unique(self.which[idx]):
            sel = np.flatnonzero(self.which[idx] == s)
            out[sel] = self.stores[s].read(self.rows[idx[sel]])
        return torch.from_numpy(out).float()

    def fingerprint(self) -> str:
        """Identity of the samples (store weights, images and rows), for checking a checkpoint is resumable."""
        h = hashlib.sha256()
        for s in self.stores:
            h.update(json.dumps([s.index["weights"], s.index["precision"], s.index["images"]]).encode())
        h.update(self.which.tobytes() + self.rows.tobytes())
        return h.hexdigest()[:16]


def region_set(split, stores: dict[str, FeatureStore], region: str) -> MapSet:
    """The maps of every traversal's images in `region` (the training set: region "train", which also
    takes the colour-jittered training copies among `stores`)."""
    parts = []
    for name, store in stores.items():
        base, jittered, _ = name.partition(JITTER)
        if jittered and region != "train":
            continue
        parts.append((store, store.rows(split.in_region(base, region).images)))
    return MapSet.of(parts)


def epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    """The sample order of one epoch: depends only on (seed, epoch), so a resumed run repeats it."""
    return np.random.default_rng([seed, epoch]).permutation(n)


@torch.no_grad()
def describe(model: CAE, stores: dict[str, FeatureStore], traversal, batch_size: int = 256) -> np.ndarray:
    """CAE descriptors of a traversal's images, (N, dim) float32, L2-normalised."""
    model.eval()
    store = stores[traversal.name]
    rows = store.rows(traversal.images)
    out = [model.describe(torch.from_numpy(store.read(rows[a:a + batch_size])).float()).numpy()
           for a in range(0, len(rows), batch_size)]
    return np.concatenate(out)


def pair_recall(model: CAE, stores: dict[str, FeatureStore], pair: EvalPair, ns=(1, 5)) -> dict[int, float]:
    db = retrieval.InMemory(describe(model, stores, pair.database))
    q = retrieval.InMemory(describe(model, stores, pair.query))
    return metrics.recall_at_n(retrieval.top_k(q, db, max(ns)), pair.positives, ns)


def raw_recall(stores: dict[str, FeatureStore], pair: EvalPair, ns=(1, 5)) -> dict[int, float]:
    """Recall of the raw backbone map (flattened, L2-normalised) on a pair: the baseline the CAE must beat."""
    db = retrieval.RawMaps(stores[pair.database.name], stores[pair.database.name].rows(pair.database.images))
    q = retrieval.RawMaps(stores[pair.query.name], stores[pair.query.name].rows(pair.query.images))
    return metrics.recall_at_n(retrieval.top_k(q, db, max(ns), chunk=256), pair.positives, ns)


@torch.no_grad()
def reconstruction_loss(model: CAE, maps: MapSet, batch_size: int) -> float:
    model.eval()
    total = 0.0
    for a in range(0, len(maps), batch_size):
        recon, target = model(maps.read(np.arange(a, min(a + batch_size, len(maps)))))
        total += F.mse_loss(recon, target, reduction="sum").item() / target[0].numel()
    return total / len(maps)


@dataclass
class Result:
    """What a finished run leaves: its history, where the checkpoints are, and the summary metrics."""

    history: pd.DataFrame
    folder: Path
    summary: dict


def _save(obj, path: Path) -> None:
    with atomic_write(path) as tmp:
        torch.save(obj, tmp)


def train(
    cfg: TrainConfig,
    tp,
    train_set: MapSet,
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
    identity = {
        "code_version": CODE_VERSION, "config": asdict(cfg), "in_shape": list(train_set.shape), "batch_size": tp.batch_size, "lr": tp.lr,
        "seed": tp.seed, "fast": tp.fast, "train_maps": train_set.fingerprint(), "val_maps": val_set.fingerprint(),
    }
    torch.manual_seed(tp.seed)
    model = CAE(CAEConfig(tuple(train_set.shape), cfg.d1, cfg.d2, cfg.d3, cfg.variant))
    opt = torch.optim.Adam(model.parameters(), lr=tp.lr, betas=(0.9, 0.999), weight_decay=0.0)
    history, start, best = [], 0, None
    state_file = folder / STATE
    if state_file.is_file():
        state = torch.load(state_file, map_location="cpu", weights_only=True)
        if state["identity"] == identity and state["epoch"] <= tp.epochs:
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            history, start, best = state["history"], state["epoch"], state["best"]
            print(f"resuming {cfg.name} after epoch {start} of {tp.epochs}")
        else:
            print(f"{state_file}: checkpoint of another setting (or more epochs); training from scratch")

    def evaluate(epoch: int, train_loss: float, seconds: float) -> dict:
        row = {"epoch": epoch, "train_loss": train_loss, "val_loss": reconstruction_loss(model, val_set, tp.batch_size),
               "val_r1": math.nan, "val_r5": math.nan, "seconds": seconds}
        if epoch % tp.eval_every == 0 or epoch == tp.epochs:
            r = [pair_recall(model, stores, p) for p in val_pairs]
            row["val_r1"] = float(np.mean([x[1] for x in r]))
            row["val_r5"] = float(np.mean([x[5] for x in r]))
        return row

    if start == 0 and not history:
        history.append(evaluate(0, math.nan, 0.0))
    autocast = dict(device_type="cpu", dtype=torch.bfloat16, enabled=tp.fast)
    for epoch in range(start + 1, tp.epochs + 1):
        started = time.perf_counter()
        model.train()
        order = epoch_order(len(train_set), tp.seed, epoch)
        losses, sizes = [], []
        for a in tqdm(range(0, len(order), tp.batch_size), desc=f"{cfg.name} epoch {epoch}/{tp.epochs}", leave=False):
            idx = order[a:a + tp.batch_size]
            with torch.autocast(**autocast):
                recon, target = model(train_set.read(idx))
                loss = F.mse_loss(recon.float(), target)
            if not torch.isfinite(loss) or loss.item() > MAX_LOSS:
                raise TrainingDiverged(
                    f"{cfg.name}: training loss became {loss.item():.4g} at epoch {epoch}, batch {a // tp.batch_size} "
                    f"(limit {MAX_LOSS}); lower train.lr or check the feature store for bad values"
                )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
            sizes.append(len(idx))
        row = evaluate(epoch, float(np.average(losses, weights=sizes)), time.perf_counter() - started)
        history.append(row)
        if not math.isnan(row["val_r1"]) and (best is None or row["val_r1"] > best["val_r1"]):
            best = {"epoch": epoch, "val_r1": row["val_r1"], "val_r5": row["val_r5"]}
            _save({"config": asdict(cfg), "epoch": epoch, "model": model.state_dict()}, folder / BEST)
        _save({"identity": identity, "epoch": epoch, "model": model.state_dict(), "optimizer": opt.state_dict(),
               "history": history, "best": best}, state_file)
        if progress:
            progress(row)
    _save({"config": asdict(cfg), "epoch": tp.epochs, "model": model.state_dict()}, folder / LAST)
    hist = pd.DataFrame(history)
    raw = [raw_recall(stores, p) for p in val_pairs]
    last = hist.iloc[-1]
    evaluated = hist.dropna(subset=["val_r1"])
    summary = {
        "config": cfg.name, "backbone": cfg.backbone, "d1": cfg.d1, "d2": cfg.d2, "d3": cfg.d3, "variant": cfg.variant,
        "dim": model.dim, "epochs": int(last["epoch"]), "train_images": len(train_set),
        "train_loss": float(last["train_loss"]), "val_loss": float(last["val_loss"]),
        "val_r1": float(evaluated["val_r1"].iloc[-1]), "val_r5": float(evaluated["val_r5"].iloc[-1]),
        "untrained_val_r1": float(evaluated["val_r1"].iloc[0]),
        "raw_val_r1": float(np.mean([r[1] for r in raw])), "raw_val_r5": float(np.mean([r[5] for r in raw])),
        "best_epoch": best["epoch"] if best else 0, "best_val_r1": best["val_r1"] if best else float("nan"),
        "train_seconds": float(hist["seconds"].sum()),
    }
    return Result(history=hist, folder=folder, summary=summary)


def load_model(path: str | Path, in_shape: tuple[int, int, int]) -> CAE:
    """A trained CAE from `last.pt` / `best.pt`, in eval mode."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    c = ckpt["config"]
    model = CAE(CAEConfig(tuple(in_shape), c["d1"], c["d2"], c["d3"], c["variant"]))
    model.load_state_dict(ckpt["model"])
    return model.eval()


def write_reports(result: Result, metrics_file: str | Path, history_file: str | Path) -> None:
    """The run's summary as a metrics JSON (DVC metrics) and its per-epoch history as CSV (DVC plots)."""
    with atomic_write(metrics_file) as tmp:
        Path(tmp).write_text(json.dumps(result.summary, indent=1))
    with atomic_write(history_file) as tmp:
        result.history.to_csv(tmp, index=False, float_format="%.6g")
