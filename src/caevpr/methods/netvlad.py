"""`netvlad`: the paper's NetVLAD row, 64 clusters on VGG16's conv5_3 map with a Pitts30k checkpoint's weights
(`evaluate.netvlad`), PCA-whitened to NETVLAD_DIM by a fit of the baselines stage; listed as not available
without the checkpoint or without vgg16 (with those weights) in features.backbones."""
from __future__ import annotations

from dataclasses import replace

import torch

from ..models.pca import PCAModel
from .context import pca_path
from .method import Family, Fit, Method

KIND = "netvlad"
BACKBONE = "vgg16"  # NetVLAD's own backbone
NETVLAD_DIM = 4096  # the paper's NetVLAD row: PCA-whitened to 4096-d
FIT = f"netvlad-pca-{NETVLAD_DIM}"


def problem(P) -> str:
    """What the run lacks for NetVLAD ("" when it can be computed)."""
    vgg = next((b for b in P.features.backbones if b.name == BACKBONE), None)
    if P.evaluate.netvlad is None:
        return "a Pitts30k NetVLAD checkpoint (evaluate.netvlad), e.g. OpenIBL's vgg16_netvlad"
    if vgg is None or vgg.weights != P.evaluate.netvlad:
        return f"{BACKBONE} in features.backbones with weights: {P.evaluate.netvlad} (NetVLAD's own backbone)"
    return ""


class NetVLADs(Family):
    kinds = {KIND: "NetVLAD"}
    colours = {KIND: "tab:cyan"}
    per_backbone = False
    chunk = 64

    def listed(self, P, backbone):
        return [] if problem(P) else [Method(KIND, BACKBONE, NETVLAD_DIM, config=str(NETVLAD_DIM))]

    def unavailable(self, P):
        return [Method(KIND, BACKBONE, NETVLAD_DIM, missing=problem(P))] if problem(P) else []

    def fits(self, P, backbone):
        if backbone != BACKBONE or problem(P):
            return []

        def transform():
            from ..models.netvlad import load_netvlad

            layer = load_netvlad(P.evaluate.netvlad)
            return lambda m: layer(torch.from_numpy(m).float()).numpy()

        return [Fit(NETVLAD_DIM, FIT, transform)]

    def load(self, m, ctx, sources):
        """Always scored afresh (no `made_from`: its checkpoint's identity is not recorded)."""
        from ..models.netvlad import load_netvlad

        ctx.netvlad = load_netvlad(sources.params.evaluate.netvlad)
        ctx.pcas[(BACKBONE, KIND)] = PCAModel.load(pca_path(sources.baselines_dir, BACKBONE, FIT))
        return replace(m, dim=ctx.pcas[(BACKBONE, KIND)].dim)

    def map_fn(self, m, ctx):
        pca = ctx.pcas[(BACKBONE, KIND)]
        return lambda maps: pca.project(ctx.netvlad(torch.from_numpy(maps).float()).numpy(), whiten=True)


FAMILY = NetVLADs()
