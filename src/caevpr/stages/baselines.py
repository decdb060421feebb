"""The baselines stage: what the method families fit on each backbone's training-region maps (`Family.fits`: the
PCAs at every dimension the methods ask for, NetVLAD's), fitted once and saved for the evaluation. (The PCA of a c1
CAE's own codes is the train stage's: methods/cae_whiten.py.)"""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pandas as pd

from ..methods import registry
from ..models.pca import fit_pca, pca_rank
from ..run.atomic import atomic_write
from ..run.progress import note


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
    """The baselines stage: every fit of the registry's families per cached backbone (a PCA per `evaluate.pca_dims`
    and CAE size), fitted on the training region's maps (never validation or test), saved as `<out>/<backbone>/<name>.npz`."""
    import pandas as pd

    from ..store.features import open_stores
    from ..store.mapsets import region_set

    rows = []
    for bp in P.features.backbones:
        stores = open_stores(features_dir, bp, P.features, list(split.used()))
        maps = region_set(split, stores, "train")
        fitted = {}  # dimensions asked for above the rank of the training maps are all capped to it: fit it once
        for fit in registry.fits(P, bp.name):
            dim, name, transform = fit.dim, fit.name, fit.transform and fit.transform()
            key, path = (min(dim, pca_rank(len(maps))), fit.transform is None), registry.pca_path(out, bp.name, name)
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
