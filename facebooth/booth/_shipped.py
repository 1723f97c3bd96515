"""The recognition model shipped with facebooth: its file format, and loading it by default.

A gallery without models of its own (no ``facebooth train``) identifies with the shipped
model: a descriptor, a matcher and a threshold with its support and score calibration,
learned from a large population of the synthetic booth by ``facebooth model build``
(the README gives the exact command). The file is a zip of ``.npy`` arrays and one
``model.json``, written in a fixed order with fixed timestamps, so that the same command
on the same platform writes the same bytes.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import zipfile
from importlib import resources
from pathlib import Path

import numpy as np

from recognition import NormalMapDescriptor, ThresholdSupport

SHIPPED_NAME = "shipped-v1"
"""Name (and template version suffix) of the model packaged with this facebooth."""
FORMAT = 1
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # the earliest a zip can hold: no build time in the bytes


def shipped_model_path() -> Path:
    """Where the packaged model file lies."""
    return Path(str(resources.files("facebooth") / "models" / f"{SHIPPED_NAME}.npz"))


def _compact(array: np.ndarray) -> np.ndarray:
    # float64 model arrays are stored as float32 to halve the file; the build reloads what
    # it wrote and measures the threshold again with it (it moved by 3e-9 for shipped-v1).
    a = np.asarray(array)
    return a.astype(np.float32) if a.dtype == np.float64 else a


def write_model_file(path, models, provenance: dict) -> str:
    """Write ``models`` (BoothModels with ``support``) to ``path``; its SHA-256.

    The file is written next to ``path`` and renamed over it, so a reader never sees a
    partial file.
    """
    if models.support is None:
        raise ValueError("a model file needs the threshold's support (train with enough people)")
    d = models.descriptor.get_state()
    m = models.matcher.get_state()
    header = {
        "format": FORMAT,
        "name": provenance.get("name", SHIPPED_NAME),
        "descriptor": {"version": d["version"], "meta": d["meta"]},
        "matcher": {"name": models.matcher_name, "kind": m["kind"], "params": m["params"]},
        "threshold": models.threshold,
        "target_fmr": models.target_fmr,
        "support": models.support.to_dict(),
        "provenance": provenance,
    }
    entries = [("model.json", json.dumps(header, sort_keys=True, indent=1).encode())]
    for prefix, arrays in (("descriptor", d["arrays"]), ("matcher", m["arrays"])):
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, _compact(arrays[name]), allow_pickle=False)
            entries.append((f"{prefix}/{name}.npy", buf.getvalue()))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    with zipfile.ZipFile(tmp, "w") as zf:
        for name, data in entries:
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, data, compresslevel=9)
    tmp.replace(path)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_model_file(path, *, source: str = "shipped"):
    """The BoothModels in a model file, and its header (provenance, figures)."""
    from facebooth.booth._services import MATCHERS, BoothModels

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            header = json.loads(zf.read("model.json"))
            arrays = {"descriptor": {}, "matcher": {}}
            for name in zf.namelist():
                prefix, _, rest = name.partition("/")
                if prefix in arrays and rest.endswith(".npy"):
                    with zf.open(name) as f:
                        arrays[prefix][rest[:-4]] = np.lib.format.read_array(f, allow_pickle=False)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"model file {path} cannot be read: {exc}") from None
    if header.get("format") != FORMAT:
        raise ValueError(
            f"model file {path} has format {header.get('format')!r}; this facebooth reads {FORMAT}"
        )
    descriptor = NormalMapDescriptor.from_state(
        {
            "version": header["descriptor"]["version"],
            "meta": header["descriptor"]["meta"],
            "arrays": arrays["descriptor"],
        }
    )
    spec = header["matcher"]
    cls = MATCHERS.get(spec["name"])
    if cls is None:
        raise ValueError(
            f"model file {path}: matcher {spec['name']!r} is unknown to this facebooth"
        )
    matcher = cls.from_state(
        {"kind": spec["kind"], "params": spec["params"], "arrays": arrays["matcher"]}
    )
    models = BoothModels(
        descriptor,
        matcher,
        spec["name"],
        float(header["threshold"]),
        float(header["target_fmr"]),
        support=ThresholdSupport.from_dict(header["support"]),
        source=source,
        shipped_name=header["name"],
    )
    return models, header


@functools.lru_cache(maxsize=2)
def _cached(path: str):
    return read_model_file(path)


def load_shipped_models():
    """The shipped model (read once per process); ValueError naming the file if it is absent."""
    path = shipped_model_path()
    if not path.is_file():
        raise ValueError(
            f"the shipped model {path} is missing from this installation: reinstall facebooth, "
            "or train the gallery's own models (facebooth train)"
        )
    return _cached(str(path))[0]


def shipped_model_header() -> dict:
    """The shipped model's header: provenance, threshold, support (no arrays)."""
    load_shipped_models()
    return _cached(str(shipped_model_path()))[1]
