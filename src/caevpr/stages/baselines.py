"""The baselines stage: the PCA of each backbone's training-region maps at every dimension the methods ask
for (and NetVLAD's), fitted once and saved for the evaluation; and the PCA of a c1 CAE's own codes, which
the train stage saves beside it for the whitened-code method."""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pandas as pd
import torch

from ..models.pca import PCAModel, fit_pca, pca_rank
from ..run.atomic import atomic_write
from ..run.progress import note
from ..store.checkpoints import WHITENING
from .methods import NETVLAD_DIM, listed, pca_dimensions, pca_path


def code_whitening(model, maps, folder: str | Path) -> PCAModel:
    """The PCA of a trained CAE's descriptors of the training maps `maps`, to as many components as its dimension
    (capped at the rank): what "OursA + whitening" projects with, at the CAE's dimension and, by its first components,
    at 1024. Made by the train stage and saved in the CAE's folder beside a record of the weights and maps it was
    made from, so that each evaluate stage loads it rather than describing every training map again; a saved one
    made from the same weights and maps is taken up as it is."""
    import json

    from ..run.atomic import file_digest
    from ..store.checkpoints import LAST

    folder = Path(folder)
    made_from = {"weights": file_digest(folder / LAST), "maps": maps.fingerprint(), "dim": model.dim}
    record = folder / "whitening.json"
    if (folder / WHITENING).is_file() and record.is_file() and json.loads(record.read_text()) == made_from:
        return PCAModel.load(folder / WHITENING)
    device = next(model.parameters()).device
    pca = fit_pca(maps, model.dim, out=folder / WHITENING,
                  transform=lambda m: model.describe(torch.from_numpy(m).float().to(device)).cpu().numpy())
    with atomic_write(record) as tmp:
        Path(tmp).write_text(json.dumps(made_from))
    return pca


def same_fit(fitted: Path, path: Path) -> None:
    """`path` as a second name of the file `fitted` (a hard link; a copy where the filesystem has none). A PCA
    of a VGG16 or 480x640 AlexNet map is hundreds of MB to GB, and every dimension above the rank is the same fit:
    copies of it filled a CI machine's disk. Both names are only ever replaced whole (`atomic_write`), never
    written in place, so the two cannot drift apart."""
    with atomic_write(path) as tmp:
        try:
            os.link(fitted, tmp)
        except OSError:
            shutil.copyfile(fitted, tmp)


def fit_all(P, split, features_dir: str | Path, out: str | Path) -> "pd.DataFrame":
    """The baselines stage: a PCA per cached backbone and per `evaluate.pca_dims`, fitted on the training
    region's maps (never validation or test), saved as `<out>/<backbone>/pca-<dim>.npz`."""
    import pandas as pd

    from ..store.features import open_stores
    from ..store.mapsets import region_set

    rows = []
    with_netvlad = any(m.kind == "netvlad" for m in listed(P)[0])
    for bp in P.features.backbones:
        stores = open_stores(features_dir, bp, P.features, list(split.used()))
        maps = region_set(split, stores, "train")
        fits = [(dim, f"pca-{dim}", None) for dim in pca_dimensions(P, bp.name)]
        if with_netvlad and bp.name == "vgg16":
            from ..models.netvlad import load_netvlad

            layer = load_netvlad(P.evaluate.netvlad)
            fits.append((NETVLAD_DIM, f"netvlad-pca-{NETVLAD_DIM}", lambda m: layer(torch.from_numpy(m).float()).numpy()))
        fitted = {}  # dimensions asked for above the rank of the training maps are all capped to it: fit it once
        for dim, name, transform in fits:
            key, path = (min(dim, pca_rank(len(maps))), transform is None), pca_path(out, bp.name, name)
            started = time.perf_counter()
            if key in fitted:
                same_fit(fitted[key][1], path)
            else:
                fitted[key] = (fit_pca(maps, dim, out=path, transform=transform), path)
            pca = fitted[key][0]
            note(f"baselines {bp.name}: {name} fitted, {pca.dim} components of {len(maps)} training maps "
                 f"({time.perf_counter() - started:.0f} s)")
            rows.append({"backbone": bp.name, "fit": name, "asked": dim, "components": pca.dim, "training maps": len(maps),
                         "input dimension": pca.components.shape[1],
                         "variance of the first component": float(pca.explained_variance[0])})
    return pd.DataFrame(rows)
