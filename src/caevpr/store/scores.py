"""One method's scores on one evaluation pair, saved as soon as they are computed and taken up instead of
computing them again when their identity is this run's. An evaluation killed part-way then resumes method by
method, and a long run's evaluation (hours for the real AlexNet's 480x640 maps on 2 cores) is done in pieces,
on several machines, that `caevpr longrun` carries from session to session as it carries checkpoints.

The identity names what the scores are computed from, not its bytes: the stores' weights, precision and images,
a PCA's training maps and dimension, a CAE's weights, the pair's images and ground truth, and the scoring code's
version (`SCORE_VERSION`). Feature maps recomputed in fp32 on another CPU differ in their last bits; scores
computed from them count as the same piece, and each piece records the machine, commit and date it was computed on.
"""
from __future__ import annotations

import hashlib
import json
import re
import zipfile
from dataclasses import dataclass
from datetime import date
from pathlib import Path

import numpy as np

from ..run.atomic import atomic_write

# part of every piece's identity: bump it when a change to the scoring (retrieval/, stages/evaluate.py, methods/,
# models/pca.py, models/projection.py, models/pooling.py) or to the PCA fits (stages/baselines.py) alters a
# method's scores
SCORE_VERSION = 1
META = "meta"  # the member (JSON bytes) of a piece's .npz that holds its identity and where it was computed


@dataclass(frozen=True)
class Piece:
    """A saved method's scores: its arrays, and where and when they were computed."""

    arrays: dict[str, np.ndarray]
    values: dict  # the scalars and small dictionaries (recall at N, AP, validation) as they were saved
    computed: dict  # machine, commit, date, seconds


def digest(obj) -> str:
    """A short SHA-256 of a JSON-able value or of arrays' bytes (a list of arrays: each with its length)."""
    h = hashlib.sha256()
    if isinstance(obj, (list, tuple)) and obj and all(isinstance(a, np.ndarray) for a in obj):
        for a in obj:
            h.update(np.int64(len(a)).tobytes() + np.ascontiguousarray(a).tobytes())
    else:
        h.update(json.dumps(obj, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def weights_digest(model) -> str:
    """A short SHA-256 of a torch module's parameters and buffers, in state_dict order (the same weights give the
    same digest on any machine, whatever file they were loaded from)."""
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        h.update(name.encode() + t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def key_of(name: str) -> str:
    """A method's name as a file name (`cae alexnet 128-128-128_c1_s43+w1024` -> `cae_alexnet_128-128-128_c1_s43+w1024`)."""
    return re.sub(r"[^A-Za-z0-9._+-]", "_", name)


def path_of(folder: str | Path, key: str) -> Path:
    return Path(folder) / f"{key}.npz"


def save(folder: str | Path, key: str, identity: dict, arrays: dict[str, np.ndarray], values: dict,
         computed: dict) -> Path:
    """Write the piece `<folder>/<key>.npz` whole (a temporary name renamed into place)."""
    meta = {"identity": identity, "values": values, "computed": {"date": date.today().isoformat(), **computed}}
    path = path_of(folder, key)
    with atomic_write(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays, **{META: np.frombuffer(json.dumps(meta).encode(), np.uint8)})
    return path


def read_meta(path: str | Path) -> dict:
    """A piece's identity, values and provenance, without its arrays."""
    with np.load(path) as z:
        return json.loads(z[META].tobytes())


def load(folder: str | Path, key: str, identity: dict) -> Piece | None:
    """The piece `<folder>/<key>.npz` when it was made for exactly `identity`, else None (none saved, another
    setting's, or unreadable: it is computed again and replaced)."""
    path = path_of(folder, key)
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            meta = json.loads(z[META].tobytes())
            if meta.get("identity") != json.loads(json.dumps(identity, default=str)):
                return None
            arrays = {k: z[k] for k in z.files if k != META}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None
    return Piece(arrays=arrays, values=meta["values"], computed=meta["computed"])
