"""The descriptor methods: what exists for given params, its name and label, and where its fitted state lives.

A `Method` names one way of describing images (raw map, pooling, PCA, a random projection, a trained CAE,
NetVLAD). The baselines
stage fits the PCAs that these name, the evaluation stage scores them and the report tables them, so the list
lives here, below all three.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

TRAINED_KINDS = ("cae", "cae_whiten")  # the kinds made of a trained CAE: its codes, and its codes PCA-whitened


def is_trained(method_name: str) -> bool:
    """Whether a saved result's method name (`<kind> <backbone> ...`) is made of a trained CAE (`Method.trained`)."""
    return method_name.split(" ", 1)[0] in TRAINED_KINDS


NETVLAD_DIM = 4096  # the paper's NetVLAD row: PCA-whitened to 4096-d
LETTER = {"alexnet": "A", "alexnet_matconvnet": "A", "alexnet_caffenet": "A", "vgg16": "V"}  # the paper's OursA / OursV; else OursE


@dataclass(frozen=True)
class Method:
    """One descriptor: `kind` in raw | gem | max | avg | pca | pca_whiten | pca_whiten_reg | rp | cae | netvlad,
    on `backbone` (pca_whiten_reg: the regularised whitening, pca.oas_shrinkage)."""

    kind: str
    backbone: str
    dim: int = 0
    config: str = ""  # CAE configuration name (efficientnet_lite0_128-128-128_c1_s43), a PCA's requested dimension,
    # or for cae_whiten the CAE's name and the whitening's requested dimension (efficientnet_lite0_..._s43+w1024)
    missing: str = ""  # what an unavailable method needs

    @property
    def trained(self) -> bool:
        """A CAE, or what is computed from one (its whitened codes)."""
        return self.kind in TRAINED_KINDS

    @property
    def cae_config(self) -> str:
        """The trained CAE's configuration name (without a whitening's `+w<dim>`)."""
        return self.config.split("+", 1)[0]

    @property
    def name(self) -> str:
        detail = self.config[len(self.backbone) + 1:] if self.trained else self.config
        return " ".join(x for x in (self.kind, self.backbone, detail) if x)

    @property
    def shape(self) -> str:
        """A CAE's widths and variant (`128-128-128_c1`, without its seed; `128-128-128_c1+w1024` for its whitened
        codes); a PCA's or projection's dimension."""
        if not self.trained:
            return self.config
        base, plus, whitening = self.config[len(self.backbone) + 1:].partition("+")
        return base.rsplit("_s", 1)[0] + plus + whitening

    @property
    def seed(self) -> int | None:
        """The training seed of a CAE (`..._s43`); None for methods with nothing trained."""
        return int(self.cae_config.rsplit("_s", 1)[1]) if self.trained else None

    @property
    def group(self) -> str:
        """The name without the seed: the CAEs of one configuration trained from several seeds share it, and
        the report gives their mean and range."""
        return " ".join(x for x in (self.kind, self.backbone, self.shape) if x)

    @property
    def label(self) -> str:
        """The paper's naming: OursA / OursV (OursE for EfficientNet-Lite), the backbone name for raw maps."""
        if self.trained:
            widths, variant = self.shape.split("+")[0].split("_", 1)
            variant, recipe = _variant_and_recipe(variant)
            recipe = f", {recipe} recipe" if recipe else ""
            whitened = " + whitening" if self.kind == "cae_whiten" else ""
            return f"Ours{LETTER.get(self.backbone, 'E')} {widths} {variant}{recipe}{whitened} ({self.dim}-d)"
        names = {"raw": "raw", "gem": "GeM", "max": "max-pool", "avg": "avg-pool", "pca": "PCA",
                 "pca_whiten": "PCA-whitened", "pca_whiten_reg": "PCA-whitened, OAS-shrunk", "netvlad": "NetVLAD", "rp": "random projection"}
        return f"{self.backbone} {names[self.kind]} ({self.dim}-d)" if self.dim else f"{self.backbone} {names[self.kind]}"

    @property
    def curve_label(self) -> str:
        """The label and a CAE's seed: `dvc plots show` draws one curve per label, so each trained model has its own."""
        return f"{self.label} seed {self.seed}" if self.trained else self.label


def _variant_and_recipe(rest: str) -> tuple[str, str]:
    """`c1_authors` -> (`c1`, `authors`): a CAE name's variant and, for a CAE of train.recipes, its recipe."""
    for v in ("c2_last", "c1", "c2"):
        if rest == v or rest.startswith(f"{v}_"):
            return v, rest[len(v) + 1:]
    return rest, ""


def cae_methods(P, backbone: str) -> list[Method]:
    """Every CAE that `train` trains on `backbone` (its lists' combinations, one per seed, then `train.extra` and
    `train.recipes`), with its descriptor dimension at the input size."""
    from ..models.backbones import output_shape
    from ..models.cae import encoder_grids, plan_for
    from .params import TrainConfig

    runs = [r for r in P.train.runs() if r[0] == backbone]
    if not runs:
        return []
    _, h, w = output_shape(backbone, P.features.height, P.features.width)
    out = []
    for run in runs:
        v, d3 = run[4], run[3]
        gh, gw = encoder_grids((h, w), plan_for((h, w), v))[-1]
        out.append(Method("cae", backbone, d3 * gh * gw, config=TrainConfig(*run).name))
    return out


WHITENED_CAE_DIM = 1024  # besides its own dimension, every c1 CAE's codes are PCA-whitened to this one


def whitened_caes(caes: list[Method]) -> list[Method]:
    """"OursA + whitening" (beyond the paper): the codes of every c1 CAE PCA-whitened, as NetVLAD always is before it
    is compared, by a PCA fitted on the CAE's descriptors of the training region, at the CAE's dimension and at
    WHITENED_CAE_DIM where that is smaller (descriptors.load_context fits them)."""
    return [Method("cae_whiten", m.backbone, d, config=f"{m.config}+w{d}") for m in caes if m.shape.endswith("_c1")
            for d in sorted({m.dim, min(m.dim, WHITENED_CAE_DIM)})]


def pca_dimensions(P, backbone: str) -> list[int]:
    """The PCA dimensions fitted for `backbone`: `evaluate.pca_dims`, and with `evaluate.equal_dim` also every
    trained CAE's dimension, so that each CAE is compared with PCA and PCA-whitening of exactly its size."""
    dims = set(P.evaluate.pca_dims)
    if P.evaluate.equal_dim:
        dims |= {m.dim for m in cae_methods(P, backbone)}
    return sorted(dims)


def listed(P) -> tuple[list[Method], list[Method]]:
    """(available, not available) methods from params: per cached backbone its baselines (PCA at
    `pca_dimensions`), then every CAE configuration trained on it; NetVLAD only with a checkpoint (else listed
    as not available)."""
    from ..models.backbones import output_shape

    fp, ep = P.features, P.evaluate
    out, missing = [], []
    for bp in fp.backbones:
        c, h, w = output_shape(bp.name, fp.height, fp.width)
        if ep.raw:
            out.append(Method("raw", bp.name, c * h * w))
        out += [Method(k, bp.name, c) for k in ep.pooling]
        out += [Method(k, bp.name, d, config=str(d)) for d in pca_dimensions(P, bp.name)
                for k in ("pca", "pca_whiten", "pca_whiten_reg")]
        if ep.equal_dim:  # a Gaussian random projection at every CAE's size (nothing to fit)
            out += [Method("rp", bp.name, d, config=str(d)) for d in sorted({m.dim for m in cae_methods(P, bp.name)})]
        out += cae_methods(P, bp.name)
        if ep.whiten_caes:
            out += whitened_caes(cae_methods(P, bp.name))
    vgg = next((b for b in fp.backbones if b.name == "vgg16"), None)
    if ep.netvlad is None:
        missing.append(Method("netvlad", "vgg16", NETVLAD_DIM,
                              missing="a Pitts30k NetVLAD checkpoint (evaluate.netvlad), e.g. OpenIBL's vgg16_netvlad"))
    elif vgg is None or vgg.weights != ep.netvlad:
        missing.append(Method("netvlad", "vgg16", NETVLAD_DIM,
                              missing=f"vgg16 in features.backbones with weights: {ep.netvlad} (NetVLAD's own backbone)"))
    else:
        out.append(Method("netvlad", "vgg16", NETVLAD_DIM, config=str(NETVLAD_DIM)))
    return out, missing


def pca_path(folder: str | Path, backbone: str, name: str) -> Path:
    """Where the baselines stage keeps a fitted PCA: `<folder>/<backbone>/<name>.npz` (name: pca-<dim>)."""
    return Path(folder) / backbone / f"{name}.npz"


def slug(method_name: str) -> str:
    """A file name for a method, e.g. `cae_efficientnet_lite0_128-128-128_c1`."""
    return method_name.replace(" ", "_")


def distinct(methods: list[Method]) -> list[Method]:
    """The methods without repeats of an earlier one's kind, backbone and actual dimension: PCAs asked for
    at several dimensions above the rank of the training maps (N - 1) are all capped to the same descriptor, which is
    scored (and tabled) once, under the first dimension asked for; so are a CAE's whitened codes."""
    seen, out = set(), []
    for m in methods:
        key = (m.kind, m.backbone, m.dim) if m.kind.startswith("pca") else (m.kind, m.backbone, m.cae_config, m.dim) \
            if m.kind == "cae_whiten" else (m.kind, m.backbone, m.config)
        if key not in seen:
            seen.add(key)
            out.append(m)
    return out
