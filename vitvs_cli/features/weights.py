"""Finding, reading, converting and checking pretrained DINOv2 weights.

Resolution order (`resolve_weights`):
  1. an explicit path the user gave: an official ``.pth`` state dict, or a Hugging Face
     ``facebook/dinov2-*`` directory (``model.safetensors`` or ``pytorch_model.bin`` next to
     ``config.json``), converted to the official key names;
  2. the torch hub cache, ``torch.hub.get_dir()/checkpoints/<file>`` (``$TORCH_HOME/hub/...``),
     where ``torch.hub.load("facebookresearch/dinov2", ...)`` puts the official files;
  3. a download of the official file into that cache, when allowed (``download=True`` and
     $VITVS_OFFLINE unset, empty or "0").
Nothing is ever replaced by random weights here; a miss is a `WeightsError` that lists every
place searched and how to get the file.

This module knows file names and key names only; the architecture (and with it the expected
shapes) lives in `dinov2.py`, which passes them in.
"""

from __future__ import annotations

import json
import os
import re
import socket
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import torch

from ..errors import ConfigError, WeightsError, WeightsFileError

DOWNLOAD_BASE_URL = "https://dl.fbaipublicfiles.com/dinov2"

# Official checkpoint per model: (folder on the server, file name). Names follow the official
# hub code (dinov2/hub/utils.py _make_dinov2_model_name): "dinov2_" + arch + patch + "_reg4".
OFFICIAL_CHECKPOINTS: dict[str, tuple[str, str]] = {
    "dinov2_vits14": ("dinov2_vits14", "dinov2_vits14_pretrain.pth"),
    "dinov2_vitb14": ("dinov2_vitb14", "dinov2_vitb14_pretrain.pth"),
    "dinov2_vitl14": ("dinov2_vitl14", "dinov2_vitl14_pretrain.pth"),
    "dinov2_vitg14": ("dinov2_vitg14", "dinov2_vitg14_pretrain.pth"),
    "dinov2_vits14_reg": ("dinov2_vits14", "dinov2_vits14_reg4_pretrain.pth"),
    "dinov2_vitb14_reg": ("dinov2_vitb14", "dinov2_vitb14_reg4_pretrain.pth"),
    "dinov2_vitl14_reg": ("dinov2_vitl14", "dinov2_vitl14_reg4_pretrain.pth"),
    "dinov2_vitg14_reg": ("dinov2_vitg14", "dinov2_vitg14_reg4_pretrain.pth"),
}

# The Hugging Face repositories holding the same weights (for messages only).
HF_REPOS: dict[str, str] = {
    "dinov2_vits14": "facebook/dinov2-small",
    "dinov2_vitb14": "facebook/dinov2-base",
    "dinov2_vitl14": "facebook/dinov2-large",
    "dinov2_vitg14": "facebook/dinov2-giant",
    "dinov2_vits14_reg": "facebook/dinov2-with-registers-small",
    "dinov2_vitb14_reg": "facebook/dinov2-with-registers-base",
    "dinov2_vitl14_reg": "facebook/dinov2-with-registers-large",
    "dinov2_vitg14_reg": "facebook/dinov2-with-registers-giant",
}

OFFLINE_ENV = "VITVS_OFFLINE"  # set (not "0") to forbid implicit downloads
CONNECT_TIMEOUT_S = 5.0
_NAMES_SHOWN = 3  # key names quoted per kind of problem before falling back to counts


@dataclass(frozen=True)
class LoadedWeights:
    """A state dict in official key names and where it came from.

    state_dict: official DINOv2 key -> tensor, checked against the architecture.
    source: the file read (absolute; symlinks are not resolved).
    """

    state_dict: dict[str, torch.Tensor]
    source: Path


# --------------------------------------------------------------------------- names and places


def _check_model(model: str) -> str:
    if model not in OFFICIAL_CHECKPOINTS:
        raise ConfigError(
            f"unknown DINOv2 model {model!r}: expected one of {', '.join(OFFICIAL_CHECKPOINTS)}"
        )
    return model


def checkpoint_filename(model: str) -> str:
    """The official file name, e.g. "dinov2_vits14_reg4_pretrain.pth" for "dinov2_vits14_reg"."""
    return OFFICIAL_CHECKPOINTS[_check_model(model)][1]


def checkpoint_url(model: str) -> str:
    """The official download URL of `model`'s pretrained backbone."""
    folder, filename = OFFICIAL_CHECKPOINTS[_check_model(model)]
    return f"{DOWNLOAD_BASE_URL}/{folder}/{filename}"


def hub_checkpoint_dir() -> Path:
    """torch.hub.get_dir()/checkpoints, read at call time (follows $TORCH_HOME, $XDG_CACHE_HOME)."""
    return Path(torch.hub.get_dir()) / "checkpoints"


def hub_checkpoint_path(model: str) -> Path:
    """Where torch hub caches `model`'s official file."""
    return hub_checkpoint_dir() / checkpoint_filename(model)


def search_locations(model: str) -> list[Path]:
    """The files `resolve_weights` looks for, in order, when no explicit path is given."""
    return [hub_checkpoint_path(model)]


def offline() -> bool:
    """Whether $VITVS_OFFLINE forbids implicit downloads (any value but "", "0", "false", "no")."""
    return os.environ.get(OFFLINE_ENV, "").strip().lower() not in ("", "0", "false", "no")


# --------------------------------------------------------------------------- download


def download_weights(model: str, dest: str | Path | None = None, overwrite: bool = False) -> Path:
    """Download `model`'s official checkpoint into `dest` (a folder; default the hub cache).

    Returns the path of the file. A file already there is kept unless `overwrite`.
    Raises WeightsError, quickly, when the server cannot be reached or the download fails.
    """
    url = checkpoint_url(model)
    folder = hub_checkpoint_dir() if dest is None else Path(dest).expanduser()
    path = folder / checkpoint_filename(model)
    if path.is_file() and not overwrite:
        return path
    try:
        _fetch(url, path)
    except WeightsError as e:
        raise WeightsError(
            f"{e}; fetch that file by other means into {folder}/, or pass --weights FILE|DIR"
        ) from e
    return path


def _fetch(url: str, path: Path) -> None:
    """Download `url` to `path` (atomically, via torch hub); WeightsError saying why it failed.

    urllib has no overall timeout here, so reachability is checked first with a short one.
    """
    host = urlparse(url).hostname or ""
    try:
        socket.create_connection((host, 443), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise WeightsError(
            f"cannot download {url}: {host}:443 is unreachable ({_one_line(e)})"
        ) from e
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.hub.download_url_to_file(url, str(path), progress=True)
    except Exception as e:  # urllib, socket and file errors all end here
        raise WeightsError(
            f"download of {url} to {path} failed ({type(e).__name__}: {_one_line(e)})"
        ) from e


# --------------------------------------------------------------------------- reading files


def read_weights(
    path: str | Path, model: str, expected_shapes: Mapping[str, tuple[int, ...]]
) -> LoadedWeights:
    """Read an official .pth file or a Hugging Face directory/file and check it.

    path: an official state dict (.pth), a Hugging Face model directory, or a single
        Hugging Face weights file (.safetensors / .bin). Key style is detected from the keys.
    model: the model the weights are for (named in messages).
    expected_shapes: official key -> shape of the architecture.
    Raises WeightsFileError naming the file for anything unreadable or not fitting.
    """
    path = Path(path).expanduser()
    if path.is_dir():
        raw, file = _read_hf_directory(path)
        config_note = _hf_config_note(path)
    elif path.is_file():
        raw, file = _read_tensor_file(path), path
        config_note = ""
    else:
        raise WeightsFileError(path, "no such file or directory")
    if _is_hf_style(raw):
        state_dict = convert_hf_state_dict(raw)
    else:
        state_dict = dict(raw)
    check_state_dict(state_dict, expected_shapes, file, model, note=config_note)
    return LoadedWeights(state_dict, file.absolute())


def _read_tensor_file(path: Path) -> dict[str, torch.Tensor]:
    """Load a state dict from .safetensors or a torch pickle (weights only), on the CPU."""
    try:
        with open(path, "rb") as f:
            head = f.read(512)
    except OSError as e:
        raise WeightsFileError(path, f"cannot read ({e.strerror or e})") from None
    # safetensors: an 8-byte header length (within the file), then the JSON header; so named
    # or not (a pickle's first 8 bytes read as that length lie far beyond its end)
    n = int.from_bytes(head[:8], "little")
    fits = head[8:9] == b"{" and 8 + n <= path.stat().st_size
    safetensors = path.suffix.lower() == ".safetensors" or fits
    # torch.save writes a zip archive (PK..), older versions a pickle (protocol 2+: 0x80) or,
    # before torch 1.0, a tar archive
    torch_file = head.startswith(b"PK\x03\x04") or head[:1] == b"\x80"
    if not (safetensors or torch_file or head[257:262] == b"ustar"):
        raise WeightsFileError(
            path,
            "is not a weights file (neither a torch checkpoint, a zip archive or pickle, "
            "nor safetensors)",
        )
    try:
        if safetensors:
            from safetensors.torch import load_file

            obj = load_file(str(path), device="cpu")
        else:
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a bad file (zip, pickle, EOF, OS)
        if type(e).__name__ == "UnpicklingError" and "weights_only" in str(e):
            # torch suggests weights_only=False: that would run the file's pickled code. vitvs
            # reads tensors only, and says so instead of passing that advice on.
            why = "it holds Python objects besides tensors, which vitvs does not unpickle"
            raise WeightsFileError(
                path,
                f"cannot be read as a weights file ({why}; save the model's state_dict() "
                "or a .safetensors file)",
            ) from None
        raise WeightsFileError(
            path, f"cannot be read as a weights file ({type(e).__name__}: {_one_line(e)})"
        ) from e
    if not isinstance(obj, Mapping):
        raise WeightsFileError(
            path, f"expected a state dict (name -> tensor), found a {type(obj).__name__}"
        )
    not_tensors = [str(k) for k, v in obj.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        entries = _listing(not_tensors, ("entry", "entries"))
        raise WeightsFileError(
            path,
            f"expected a state dict (name -> tensor), but {entries} hold no tensor "
            "(a training checkpoint? extract the backbone's state dict)",
        )
    if len(obj) == 0:
        raise WeightsFileError(path, "the state dict is empty")
    return dict(obj)


def _read_hf_directory(folder: Path) -> tuple[dict[str, torch.Tensor], Path]:
    """The tensors of a Hugging Face model folder, and the file (or index) they came from."""
    index = folder / "model.safetensors.index.json"
    if index.is_file():
        try:
            shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
        except (OSError, ValueError, KeyError, AttributeError) as e:
            raise WeightsFileError(index, f"is not a safetensors index ({_one_line(e)})") from e
        tensors: dict[str, torch.Tensor] = {}
        for shard in shards:
            tensors.update(_read_tensor_file(folder / shard))
        return tensors, index
    for name in ("model.safetensors", "pytorch_model.bin"):
        if (folder / name).is_file():
            return _read_tensor_file(folder / name), folder / name
    raise WeightsFileError(
        folder,
        "is a directory without model.safetensors or pytorch_model.bin "
        "(expected a Hugging Face facebook/dinov2-* model folder)",
    )


def _hf_config_note(folder: Path) -> str:
    """A short summary of config.json for error messages; raises if it is not a DINOv2 config."""
    config_file = folder / "config.json"
    if not config_file.is_file():
        return ""
    try:
        config = json.loads(config_file.read_text())
    except (OSError, ValueError) as e:
        raise WeightsFileError(config_file, f"is not valid JSON ({_one_line(e)})") from e
    model_type = config.get("model_type")
    if model_type not in ("dinov2", "dinov2_with_registers"):
        raise WeightsFileError(
            config_file,
            f"model_type is {model_type!r}, expected 'dinov2' or 'dinov2_with_registers'",
        )
    return (
        f"config.json: hidden_size {config.get('hidden_size')}, "
        f"{config.get('num_hidden_layers')} layers, "
        f"{config.get('num_register_tokens', 0)} registers, "
        f"swiglu {config.get('use_swiglu_ffn', False)}"
    )


# --------------------------------------------------------------------------- Hugging Face keys

_HF_PREFIXES = ("dinov2.", "dinov2_with_registers.")
_HF_DROPPED = ("classifier.",)  # heads of *ForImageClassification checkpoints

# HF name (after the prefix) -> official name. Both the names on disk (transformers' legacy
# layout, which save_pretrained still writes) and the in-memory names of transformers >= 5.
_HF_RENAMES: list[tuple[re.Pattern[str], str]] = [
    (re.compile(p), r)
    for p, r in [
        (r"^embeddings\.cls_token$", "cls_token"),
        (r"^embeddings\.mask_token$", "mask_token"),
        (r"^embeddings\.register_tokens$", "register_tokens"),
        (r"^embeddings\.position_embeddings$", "pos_embed"),
        (r"^embeddings\.patch_embeddings\.projection\.(weight|bias)$", r"patch_embed.proj.\1"),
        (r"^encoder\.layer\.(\d+)\.norm([12])\.(weight|bias)$", r"blocks.\1.norm\2.\3"),
        (
            r"^encoder\.layer\.(\d+)\.attention\.output\.dense\.(weight|bias)$",
            r"blocks.\1.attn.proj.\2",
        ),
        (r"^encoder\.layer\.(\d+)\.attention\.o_proj\.(weight|bias)$", r"blocks.\1.attn.proj.\2"),
        (r"^encoder\.layer\.(\d+)\.layer_scale([12])\.lambda1$", r"blocks.\1.ls\2.gamma"),
        (r"^encoder\.layer\.(\d+)\.mlp\.(fc[12])\.(weight|bias)$", r"blocks.\1.mlp.\2.\3"),
        (r"^encoder\.layer\.(\d+)\.mlp\.weights_in\.(weight|bias)$", r"blocks.\1.mlp.w12.\2"),
        (r"^encoder\.layer\.(\d+)\.mlp\.weights_out\.(weight|bias)$", r"blocks.\1.mlp.w3.\2"),
        (r"^encoder\.layer\.(\d+)\.mlp\.down_proj\.(weight|bias)$", r"blocks.\1.mlp.w3.\2"),
        (r"^layernorm\.(weight|bias)$", r"norm.\1"),
    ]
]

# Parts concatenated along dim 0 into one official tensor: official Linear outputs are
# [q | k | v] (heads concatenated inside each) and [x1 | x2] for SwiGLU's w12, with silu on x1.
_HF_MERGES: list[tuple[re.Pattern[str], str, tuple[str, ...]]] = [
    (
        re.compile(
            r"^encoder\.layer\.(\d+)\.attention\.attention\.(query|key|value)\.(weight|bias)$"
        ),
        "blocks.{0}.attn.qkv.{2}",
        ("query", "key", "value"),
    ),
    (
        re.compile(r"^encoder\.layer\.(\d+)\.attention\.(q|k|v)_proj\.(weight|bias)$"),
        "blocks.{0}.attn.qkv.{2}",
        ("q", "k", "v"),
    ),
    (
        re.compile(r"^encoder\.layer\.(\d+)\.mlp\.(gate|up)_proj\.(weight|bias)$"),
        "blocks.{0}.mlp.w12.{2}",
        ("gate", "up"),
    ),
]


def _strip_hf_prefix(key: str) -> str:
    for prefix in _HF_PREFIXES:
        if key.startswith(prefix):
            return key[len(prefix) :]
    return key


def _is_hf_style(state_dict: Mapping[str, torch.Tensor]) -> bool:
    return any(_strip_hf_prefix(k) == "embeddings.cls_token" for k in state_dict)


def convert_hf_state_dict(hf_state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Hugging Face Dinov2Model / Dinov2WithRegistersModel keys -> official DINOv2 keys.

    Separate query/key/value projections are concatenated into ``attn.qkv``; SwiGLU
    ``weights_in`` (= [gate | up]) becomes ``w12``. Keys it does not know are passed through
    under their Hugging Face names so that `check_state_dict` reports them as unexpected;
    an incomplete q/k/v group is passed through the same way (and ``qkv`` is then missing).
    The mask token, unused for inference and absent from checkpoints saved with
    ``use_mask_token=False``, is set to zeros (its initial value) when missing.
    """
    converted: dict[str, torch.Tensor] = {}
    # official key -> (part order, part name -> (HF key, tensor))
    groups: dict[str, tuple[tuple[str, ...], dict[str, tuple[str, torch.Tensor]]]] = {}
    for hf_key, tensor in hf_state_dict.items():
        key = _strip_hf_prefix(hf_key)
        if key.startswith(_HF_DROPPED):
            continue
        for pattern, target in _HF_RENAMES:
            if pattern.match(key):
                converted[pattern.sub(target, key)] = tensor
                break
        else:
            for pattern, target, order in _HF_MERGES:
                m = pattern.match(key)
                if m:
                    _, parts = groups.setdefault(target.format(*m.groups()), (order, {}))
                    parts[m.group(2)] = (hf_key, tensor)
                    break
            else:
                converted[hf_key] = tensor
    for official_key, (order, parts) in groups.items():
        if set(parts) == set(order):
            converted[official_key] = torch.cat([parts[name][1] for name in order], dim=0)
        else:
            converted.update({hf_key: t for hf_key, t in parts.values()})
    if "mask_token" not in converted and "cls_token" in converted:
        converted["mask_token"] = torch.zeros(1, converted["cls_token"].shape[-1])
    return converted


# --------------------------------------------------------------------------- checking


def check_state_dict(
    state_dict: Mapping[str, torch.Tensor],
    expected_shapes: Mapping[str, tuple[int, ...]],
    path: str | Path,
    model: str,
    note: str = "",
) -> None:
    """Require exactly the expected keys with the expected shapes.

    Raises WeightsFileError naming `path`, with a few missing / unexpected / mismatched keys
    by name and the counts of each.
    """
    missing = [k for k in expected_shapes if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected_shapes]
    mismatched = [
        f"{k} {tuple(state_dict[k].shape)} in the file, {tuple(expected_shapes[k])} expected"
        for k in expected_shapes
        if k in state_dict and tuple(state_dict[k].shape) != tuple(expected_shapes[k])
    ]
    problems = [
        _listing(items, what)
        for items, what in (
            (missing, ("missing key", "missing keys")),
            (unexpected, ("unexpected key", "unexpected keys")),
            (mismatched, ("shape mismatch", "shape mismatches")),
        )
        if items
    ]
    if problems:
        extra = f" [{note}]" if note else ""
        raise WeightsFileError(path, f"does not fit {model}: {'; '.join(problems)}{extra}")
    not_finite = [
        k
        for k, v in state_dict.items()
        if torch.is_floating_point(v) and not bool(torch.isfinite(v).all())
    ]
    if not_finite:
        raise WeightsFileError(
            path,
            f"NaN or infinite values in {_listing(not_finite, ('tensor', 'tensors'))} "
            "(a diverged or corrupted checkpoint)",
        )


def _listing(items: list[str], what: tuple[str, str]) -> str:
    """ "2 missing keys (a, b)" -- the first few names, then how many more."""
    shown = ", ".join(items[:_NAMES_SHOWN])
    more = f", and {len(items) - _NAMES_SHOWN} more" if len(items) > _NAMES_SHOWN else ""
    return f"{len(items)} {what[len(items) != 1]} ({shown}{more})"


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text if len(text) <= 300 else text[:297] + "..."


# --------------------------------------------------------------------------- resolution


def resolve_weights(
    model: str,
    expected_shapes: Mapping[str, tuple[int, ...]],
    weights: str | Path | None = None,
    download: bool = True,
) -> LoadedWeights:
    """Find, read and check `model`'s pretrained weights (see the module docstring for the order).

    weights: an explicit file or Hugging Face directory; when given, nothing else is tried.
    download: whether a missing file may be downloaded into the torch hub cache ($VITVS_OFFLINE
        overrides it).
    Raises WeightsFileError for a file that is unreadable or does not fit, and WeightsError,
    listing every place searched, when no file is found.
    """
    _check_model(model)
    if weights is not None:
        return read_weights(weights, model, expected_shapes)
    places = search_locations(model)
    for place in places:
        if place.is_file():
            return read_weights(place, model, expected_shapes)
    searched = "searched " + ", ".join(f"{p} (not there)" for p in places)
    cached = hub_checkpoint_path(model)
    if download and offline():
        searched += f"; download disabled by ${OFFLINE_ENV}"
    elif download:
        try:
            _fetch(checkpoint_url(model), cached)
        except WeightsError as e:
            searched += f"; {e}"
        else:
            return read_weights(cached, model, expected_shapes)
    else:
        searched += "; download disabled"
    raise WeightsError(
        f"no pretrained weights for {model}: {searched}. Get them with "
        f"`vitvs weights download {model}`, or fetch {checkpoint_url(model)} into "
        f"{cached.parent}/, or pass --weights FILE|DIR (in Python ViTVSConfig(weights=...): an "
        f"official .pth file, or a Hugging Face {HF_REPOS[model]} directory); to run offline "
        f"without DINOv2, use --backbone dense-sift (ViTVSConfig(backbone='dense-sift'))"
    )
