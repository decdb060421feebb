"""`cae`: the paper's descriptor, a trained CAE's encoder output, flattened and L2-normalised (OursA, OursV)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..models.backbones import output_shape
from ..models.cae import encoder_grids, plan_for
from ..retrieval import search
from ..store import checkpoints
from ..store.scores import weights_digest
from .method import Family, Method, chunked

KIND = "cae"
LETTER = {"alexnet": "A", "alexnet_matconvnet": "A", "alexnet_caffenet": "A", "vgg16": "V"}  # OursA / OursV; else OursE
CAE_CODES_BYTES = 4 << 30  # Context.cae_codes keeps at most this much (the real AlexNet run's seven c1 CAEs: about 0.7 GB)


def cae_label(m: Method, suffix: str = "") -> str:
    n = m.cae_name
    recipe = f", {n.recipe} recipe" if n.recipe else ""
    return f"Ours{LETTER.get(m.backbone, 'E')} {n.widths} {n.variant}{recipe}{suffix} ({m.dim}-d)"


def cae_methods(P, backbone: str) -> list[Method]:
    """Every CAE that `train` trains on `backbone` (its lists' combinations, one per seed, then `train.extra` and
    `train.recipes`), with its descriptor dimension at the input size."""
    from ..config.params import TrainConfig

    runs = [r for r in P.train.runs() if r[0] == backbone]
    if not runs:
        return []
    _, h, w = output_shape(backbone, P.features.height, P.features.width)
    out = []
    for run in runs:
        v, d3 = run[4], run[3]
        gh, gw = encoder_grids((h, w), plan_for((h, w), v))[-1]
        out.append(Method(KIND, backbone, d3 * gh * gw, config=TrainConfig(*run).name))
    return out


def encode(ctx, config: str):
    """A batch of maps -> the CAE `config`'s descriptors (float32, L2-normalised)."""
    model = ctx.caes[config]
    device = next(model.parameters()).device
    return lambda m: model.describe(torch.from_numpy(m).float().to(device)).cpu().numpy()


def code_chunks(ctx, config: str, store, rows: np.ndarray, traversal) -> list[np.ndarray]:
    """A whitened CAE's codes of a traversal, chunk by chunk as `encode` makes them, encoded once for the CAE's
    method and each of its whitenings (exactly the arrays each would make: the same chunks, the same bytes)."""
    key = (config, traversal.name, traversal.images)
    if key not in ctx.cae_codes:
        codes, chunk = encode(ctx, config), FAMILY.chunk
        ctx.cae_codes[key] = [codes(store.read(rows[a:a + chunk])) for a in range(0, len(rows), chunk)]
        while sum(c.nbytes for v in ctx.cae_codes.values() for c in v) > CAE_CODES_BYTES and len(ctx.cae_codes) > 1:
            del ctx.cae_codes[next(iter(ctx.cae_codes))]  # the oldest first: encoded again if asked for again
    return ctx.cae_codes[key]


class CAEs(Family):
    kinds = {KIND: "CAE"}
    colours = {KIND: "tab:red", "cae c2": "tab:pink"}  # the c2 variants their own colour
    trained = True
    chunk = 256
    swept = (KIND,)
    in_pr_figure = (KIND,)
    options = {KIND: "the model's CAE (default)"}

    def listed(self, P, backbone):
        return cae_methods(P, backbone)

    def load(self, m, ctx, sources):
        ctx.caes[m.config] = checkpoints.load_model(Path(sources.models_dir) / m.config / checkpoints.LAST,
                                                    ctx.map_shape(m.backbone))
        ctx.made_from[m.name] = {"weights": weights_digest(ctx.caes[m.config])}
        return m

    def map_fn(self, m, ctx):
        return encode(ctx, m.config)

    def descriptors(self, m, ctx, store, rows, traversal):
        if ("cae", m.config) in ctx.pcas:  # whitened too (cae_whiten): its codes encoded once for both
            return search.InMemory(np.concatenate(code_chunks(ctx, m.config, store, rows, traversal)))
        return search.InMemory(chunked(store, rows, self.map_fn(m, ctx), self.chunk))

    def label(self, m):
        return cae_label(m)

    def shade_group(self, kind, shape=""):
        return "cae c2" if "_c2" in shape else kind

    def parse_option(self, option, card):
        return Method(KIND, card.backbone, card.dim, config=card.config) if option == KIND else None

    def prepare(self, m, ctx, cae, baselines_dir):
        ctx.caes[m.config] = cae()


FAMILY = CAEs()
