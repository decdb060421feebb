"""What a descriptor method is: a `Method` (one way of describing images, e.g. PCA-whitening to 1024-d on AlexNet)
and the `Family` that computes it (one module of this package per family, registered by `registry`).

A family owns one or more kinds (the pooling family: gem, max, avg) and says everything the pipeline needs of
them: which methods a configuration lists, what the baselines stage fits, how the evaluation loads and computes
them, and how the report labels and colours them. `Method.label` and `Method.trained` ask the method's family.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..models.cae_name import CAEName

if TYPE_CHECKING:
    from ..datasets.traversal import EvalPair
    from ..retrieval.search import Descriptors
    from ..store.features import FeatureStore
    from .context import Context, Sources


@dataclass(frozen=True)
class Method:
    """One descriptor: a `kind` of a registered family (raw, gem, pca_whiten, cae, ...) on `backbone`."""

    kind: str
    backbone: str
    dim: int = 0
    config: str = ""  # CAE configuration name (efficientnet_lite0_128-128-128_c1_s43), a PCA's requested dimension,
    # or for cae_whiten the CAE's name and the whitening's requested dimension (efficientnet_lite0_..._s43+w1024)
    missing: str = ""  # what an unavailable method needs

    @property
    def family(self) -> Family:
        return family_of(self.kind)

    @property
    def trained(self) -> bool:
        """A CAE, or what is computed from one (its whitened codes)."""
        return self.family.trained

    @property
    def cae_config(self) -> str:
        """The trained CAE's configuration name (without a whitening's `+w<dim>`)."""
        return self.config.split("+", 1)[0]

    @property
    def name(self) -> str:
        detail = self.config[len(self.backbone) + 1:] if self.trained else self.config
        return " ".join(x for x in (self.kind, self.backbone, detail) if x)

    @property
    def cae_name(self) -> CAEName:
        """The trained CAE's name, parsed (models/cae_name.py)."""
        return CAEName.parse(self.cae_config)

    @property
    def shape(self) -> str:
        """A CAE's widths and variant (`128-128-128_c1`, without its seed; `128-128-128_c1+w1024` for its whitened
        codes); a PCA's or projection's dimension."""
        if not self.trained:
            return self.config
        _, plus, whitening = self.config.partition("+")
        return self.cae_name.shape + plus + whitening

    @property
    def seed(self) -> int | None:
        """The training seed of a CAE (`..._s43`); None for methods with nothing trained."""
        return self.cae_name.seed if self.trained else None

    @property
    def group(self) -> str:
        """The name without the seed: the CAEs of one configuration trained from several seeds share it, and
        the report gives their mean and range."""
        return " ".join(x for x in (self.kind, self.backbone, self.shape) if x)

    @property
    def label(self) -> str:
        """The paper's naming (OursA / OursV, OursE for EfficientNet-Lite), the backbone name for raw maps."""
        return self.family.label(self)

    @property
    def curve_label(self) -> str:
        """The label and a CAE's seed: `dvc plots show` draws one curve per label, so each trained model has its own."""
        return f"{self.label} seed {self.seed}" if self.trained else self.label


@dataclass(frozen=True)
class Fit:
    """A PCA the baselines stage fits for a family on a backbone's training maps, saved as `<backbone>/<name>.npz`;
    `transform`: None (the maps themselves) or a function of no arguments that returns what maps go through first."""

    dim: int
    name: str
    transform: Callable[[], Callable[[np.ndarray], np.ndarray]] | None = None


class Family:
    """One family of descriptor methods. A subclass sets `kinds` (kind -> its name in labels) and `colours`, and
    overrides what it does differently from the defaults: a family with no fitted or trained part needs only
    `listed` and `map_fn`."""

    kinds: dict[str, str] = {}
    colours: dict[str, str] = {}  # kind -> matplotlib colour; members of a kind get shades of it (report.figures)
    trained = False  # made of a trained CAE: a seed, a group of seeds
    per_backbone = True  # `listed` is asked once per cached backbone; else once per configuration, with backbone None
    chunk: int | None = None  # maps per batch, where the evaluation's default chunk would take too much memory
    together = False  # a pair's database and queries are described together (pair_descriptors), never one side alone
    swept: tuple[str, ...] = ()  # kinds drawn as a line over their own dimensions in Figure 5
    rivals: tuple[str, ...] = ()  # kinds a CAE is compared with at its own size, its rival chosen on validation
    in_pr_figure: tuple[str, ...] = ()  # kinds Figure 7 draws
    options: dict[str, str] = {}  # `caevpr describe --method` spellings -> what they give

    # -------------------------------------------------------------------- what a configuration lists and fits
    def listed(self, P, backbone: str | None) -> list[Method]:
        """The methods of this family that params `P` ask for on `backbone`."""
        return []

    def unavailable(self, P) -> list[Method]:
        """Methods `P` asks for that cannot be computed, each saying in `missing` what it needs."""
        return []

    def fits(self, P, backbone: str) -> list[Fit]:
        """What the baselines stage fits for this family on `backbone`'s training maps."""
        return []

    # -------------------------------------------------------------------- loading and computing
    def load(self, m: Method, ctx: Context, sources: Sources) -> Method:
        """Open what `m` needs into `ctx` and record what its fitted part was made from (`Context.made_from`, part of
        its saved scores' identity); returns `m` with its actual dimension. By default: nothing to open, made from
        the stores' maps only."""
        ctx.made_from[m.name] = {}
        return m

    def map_fn(self, m: Method, ctx: Context) -> Callable[[np.ndarray], np.ndarray]:
        """What turns a batch of backbone maps (N, C, H, W) into `m`'s (N, dim) float32 descriptors, L2-normalised:
        the one definition the evaluation and `caevpr describe` both use."""
        raise ValueError(f"method {m.name!r} cannot be computed here")

    def descriptors(self, m: Method, ctx: Context, store: FeatureStore, rows: np.ndarray, traversal) -> Descriptors:
        """`m`'s descriptors of a traversal's images (rows of `store`): `map_fn` chunk by chunk by default."""
        from ..retrieval.search import InMemory

        return InMemory(chunked(store, rows, self.map_fn(m, ctx), self.chunk or ctx.chunk))

    def of_traversal(self, m: Method, ctx: Context, traversal) -> Descriptors:
        store = ctx.stores[m.backbone][traversal.name]
        return self.descriptors(m, ctx, store, store.rows(traversal.images), traversal)

    def pair_descriptors(self, m: Method, ctx: Context, pair: EvalPair) -> tuple[Descriptors, Descriptors]:
        """(database, queries) descriptors of a pair."""
        return self.of_traversal(m, ctx, pair.database), self.of_traversal(m, ctx, pair.query)

    # -------------------------------------------------------------------- naming
    def label(self, m: Method) -> str:
        return f"{m.backbone} {self.kinds[m.kind]} ({m.dim}-d)" if m.dim else f"{m.backbone} {self.kinds[m.kind]}"

    def shade_group(self, kind: str, shape: str = "") -> str:
        """The colour a method of `kind` and `shape` is drawn in (a key of `colours`): its kind by default."""
        return kind

    def colour(self, kind: str, shape: str = "") -> str:
        return self.colours[self.shade_group(kind, shape)]

    def distinct_key(self, m: Method) -> tuple:
        """Methods with one key are one descriptor, scored and tabled once (`distinct`)."""
        return m.kind, m.backbone, m.config

    # -------------------------------------------------------------------- caevpr describe
    def parse_option(self, option: str, card) -> Method | None:
        """The method a `--method` spelling of `options` names for a model card's backbone; None if not ours."""
        return Method(option, card.backbone, 0) if option in self.kinds and option in self.options else None

    def prepare(self, m: Method, ctx: Context, cae, baselines_dir) -> None:
        """Open into `ctx` what describing images with `m` needs; `cae()` gives the model folder's CAE."""


def chunked(store: FeatureStore, rows: np.ndarray, fn, chunk: int) -> np.ndarray:
    return np.concatenate([fn(store.read(rows[a:a + chunk])) for a in range(0, len(rows), chunk)])


_FAMILIES: dict[str, Family] = {}  # kind -> family, in registration order (registry.py imports the families)


def register(family: Family) -> Family:
    """Make a family's kinds known (each family module calls it once, on import)."""
    for kind in family.kinds:
        if kind in _FAMILIES and type(_FAMILIES[kind]) is not type(family):
            raise ValueError(f"method kind {kind!r} registered twice ({type(_FAMILIES[kind]).__name__}, {type(family).__name__})")
        _FAMILIES[kind] = family
    return family


def family_of(kind: str) -> Family:
    if not _FAMILIES:  # a family module imported alone (the train stage's cae_whiten): the registry registers them all
        import importlib

        importlib.import_module(f"{__package__}.registry")
    try:
        return _FAMILIES[kind]
    except KeyError:
        raise ValueError(f"unknown method kind {kind!r}; known: {', '.join(_FAMILIES)}") from None


def families() -> list[Family]:
    """The registered families, once each, in registration order."""
    return list(dict.fromkeys(_FAMILIES.values()))


def is_trained(method_name: str) -> bool:
    """Whether a saved result's method name (`<kind> <backbone> ...`) is made of a trained CAE (`Method.trained`)."""
    return family_of(method_name.split(" ", 1)[0]).trained


def slug(method_name: str) -> str:
    """A file name for a method, e.g. `cae_efficientnet_lite0_128-128-128_c1`."""
    return method_name.replace(" ", "_")


def distinct(methods: list[Method]) -> list[Method]:
    """The methods without repeats of an earlier one's descriptor (`Family.distinct_key`): PCAs asked for at several
    dimensions above the rank of the training maps (N - 1) are all capped to the same descriptor, which is scored
    (and tabled) once, under the first dimension asked for; so are a CAE's whitened codes."""
    seen, out = set(), []
    for m in methods:
        key = m.family.distinct_key(m)
        if key not in seen:
            seen.add(key)
            out.append(m)
    return out
