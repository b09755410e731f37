"""Finding, reading, converting and checking DINOv2 weights, without ever touching the network."""

from __future__ import annotations

import socket
import urllib.error
from pathlib import Path

import pytest
import torch
import transformers  # the peer implementation: a declared test dependency, so no skip

from vitvs_cli.errors import ConfigError, WeightsError, WeightsFileError
from vitvs_cli.features import weights as W
from vitvs_cli.features.dinov2 import MODELS, DinoV2Backbone, build_model, expected_shapes

VITS = "dinov2_vits14"


def refuse(*args, **kwargs):
    raise AssertionError("a test tried to reach the network")


@pytest.fixture(autouse=True)
def torch_home(monkeypatch, tmp_path) -> Path:
    """An empty torch hub under tmp_path, and no network."""
    home = tmp_path / "torch"
    monkeypatch.setenv("TORCH_HOME", str(home))
    monkeypatch.delenv(W.OFFLINE_ENV, raising=False)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(torch.hub, "download_url_to_file", refuse)
    return home


@pytest.fixture(scope="module")
def vits_state() -> dict[str, torch.Tensor]:
    vit, _ = build_model(VITS, weights="random", seed=11)
    return {k: v.clone() for k, v in vit.state_dict().items()}


@pytest.fixture(scope="module")
def pth(tmp_path_factory, vits_state) -> Path:
    path = tmp_path_factory.mktemp("pth") / "vits.pth"
    torch.save(vits_state, path)
    return path


def put_in_cache(torch_home: Path, pth: Path, model: str = VITS) -> Path:
    cached = torch_home / "hub" / "checkpoints" / W.checkpoint_filename(model)
    cached.parent.mkdir(parents=True, exist_ok=True)
    cached.symlink_to(pth)
    return cached


def perturbed_hf_model(model_cls, config) -> torch.nn.Module:
    model = model_cls(config)
    g = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for name, p in model.named_parameters():
            scale = 0.08 if (name.endswith("weight") and p.ndim == 2) else 0.05
            p.add_(scale * torch.randn(p.shape, generator=g))
    return model.eval()


HF_VITS = dict(
    hidden_size=384, num_hidden_layers=12, num_attention_heads=6, image_size=518, patch_size=14
)


@pytest.fixture(scope="module")
def hf_dir(tmp_path_factory) -> tuple[torch.nn.Module, Path]:
    hf = perturbed_hf_model(transformers.Dinov2Model, transformers.Dinov2Config(**HF_VITS))
    folder = tmp_path_factory.mktemp("dinov2-small")
    hf.save_pretrained(folder)
    return hf, folder


def error_of(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message  # the CLI prints it as is, on one line
    return message


# --------------------------------------------------------------------------- names and places


def test_official_file_names_and_urls():
    assert set(W.OFFICIAL_CHECKPOINTS) == set(MODELS) == set(W.HF_REPOS)
    assert W.checkpoint_filename("dinov2_vits14") == "dinov2_vits14_pretrain.pth"
    assert W.checkpoint_filename("dinov2_vitg14_reg") == "dinov2_vitg14_reg4_pretrain.pth"
    assert (
        W.checkpoint_url("dinov2_vitb14_reg")
        == "https://dl.fbaipublicfiles.com/dinov2/dinov2_vitb14/dinov2_vitb14_reg4_pretrain.pth"
    )
    with pytest.raises(ConfigError, match="unknown DINOv2 model 'vit_small'"):
        W.checkpoint_url("vit_small")


def test_hub_cache_follows_torch_home(torch_home):
    expected = torch_home / "hub" / "checkpoints" / "dinov2_vits14_pretrain.pth"
    assert W.hub_checkpoint_path(VITS) == expected
    assert W.search_locations(VITS) == [expected]


# --------------------------------------------------------------------------- official .pth files


def test_pth_file_loads(pth, vits_state):
    b = DinoV2Backbone(input_size=224, layer=0, weights=pth)
    assert b.weights_source == str(pth) == b.config()["weights"]
    assert b.config()["pretrained"] is True and "seed" not in b.config()
    assert torch.equal(b.vit.blocks[7].mlp.fc1.weight, vits_state["blocks.7.mlp.fc1.weight"])


def test_hub_cache_is_found_without_download(torch_home, pth, vits_state):
    cached = put_in_cache(torch_home, pth)
    vit, source = build_model(VITS, download=False)
    assert source == str(cached)
    assert torch.equal(vit.pos_embed, vits_state["pos_embed"])


def test_missing_key_names_the_file_and_the_key(tmp_path, vits_state):
    broken = dict(vits_state)
    del broken["blocks.3.ls1.gamma"]
    path = tmp_path / "missing.pth"
    torch.save(broken, path)
    with pytest.raises(WeightsFileError) as excinfo:
        DinoV2Backbone(weights=path)
    message = error_of(excinfo)
    assert str(path) in message and "1 missing key (blocks.3.ls1.gamma)" in message
    assert excinfo.value.exit_code == 2


def test_wrong_shape_and_unexpected_keys_are_reported(tmp_path, vits_state):
    broken = dict(vits_state)
    broken["pos_embed"] = torch.zeros(1, 257, 384)
    broken["head.weight"] = torch.zeros(3, 384)
    path = tmp_path / "wrong.pth"
    torch.save(broken, path)
    with pytest.raises(WeightsFileError, match="wrong.pth") as excinfo:
        W.read_weights(path, VITS, expected_shapes(VITS))
    message = error_of(excinfo)
    assert "1 unexpected key (head.weight)" in message
    assert "1 shape mismatch (pos_embed (1, 257, 384) in the file, (1, 1370, 384) expected)" in (
        message
    )


def test_another_models_file_gives_a_few_names_then_counts(pth):
    with pytest.raises(WeightsFileError) as excinfo:
        W.read_weights(pth, "dinov2_vitb14", expected_shapes("dinov2_vitb14"))
    message = error_of(excinfo)
    assert "does not fit dinov2_vitb14" in message
    assert "175 shape mismatches (" in message and ", and 172 more)" in message


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"this is not a checkpoint", "is not a weights file"),
        (b"", "is not a weights file"),
        (b"\x89PNG\r\n\x1a\n" + bytes(64), "is not a weights file"),  # an image, say
        (b"PK\x03\x04" + bytes(64), "cannot be read as a weights file"),  # a broken zip
    ],
)
def test_garbage_file_is_a_weights_file_error(tmp_path, content, problem):
    path = tmp_path / "garbage.pth"
    path.write_bytes(content)
    with pytest.raises(WeightsFileError, match=problem) as excinfo:
        W.read_weights(path, VITS, expected_shapes(VITS))
    assert str(path) in error_of(excinfo)


def test_the_legacy_torch_format_and_a_renamed_safetensors_file_read(tmp_path):
    """torch.save before the zip format (a bare pickle) passes the first-bytes check; a
    safetensors file is known by its header whatever its name (model.pth, .SAFETENSORS)."""
    from safetensors.torch import save_file

    path = tmp_path / "old.pth"
    torch.save({"w": torch.zeros(2)}, path, _use_new_zipfile_serialization=False)
    assert set(W._read_tensor_file(path)) == {"w"}
    for name in ("model.pth", "model.SAFETENSORS"):
        save_file({"v": torch.ones(3)}, str(tmp_path / name))
        assert torch.equal(W._read_tensor_file(tmp_path / name)["v"], torch.ones(3))


def test_a_pickle_that_is_not_a_state_dict(tmp_path):
    path = tmp_path / "list.pth"
    torch.save([torch.zeros(2)], path)
    with pytest.raises(WeightsFileError, match=r"expected a state dict .*found a list"):
        W.read_weights(path, VITS, expected_shapes(VITS))
    torch.save({"model": {}, "epoch": 3}, path)
    with pytest.raises(WeightsFileError, match=r"2 entries \(model, epoch\) hold no tensor"):
        W.read_weights(path, VITS, expected_shapes(VITS))


def test_explicit_path_that_does_not_exist(tmp_path, pth, torch_home):
    # Even with a good file in the cache: an explicit path is the only place looked at.
    put_in_cache(torch_home, pth)
    with pytest.raises(WeightsFileError, match="nowhere.pth: no such file or directory"):
        build_model(VITS, weights=tmp_path / "nowhere.pth")


# ----------------------------------------------------------------------- nothing found, download


def test_nothing_found_lists_every_place_and_how_to_get_the_file(torch_home):
    with pytest.raises(WeightsError) as excinfo:
        DinoV2Backbone(download=False)
    assert type(excinfo.value) is WeightsError
    message = error_of(excinfo)
    for part in (
        str(torch_home / "hub" / "checkpoints" / "dinov2_vits14_pretrain.pth"),
        "download disabled",
        "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth",
        "vitvs weights download dinov2_vits14",
        "--weights FILE|DIR",
        "facebook/dinov2-small",
    ):
        assert part in message


@pytest.mark.parametrize(("value", "is_offline"), [("1", True), ("yes", True), ("0", False)])
def test_vitvs_offline_forbids_implicit_downloads(monkeypatch, torch_home, value, is_offline):
    monkeypatch.setenv(W.OFFLINE_ENV, value)
    assert W.offline() is is_offline
    with pytest.raises((WeightsError, AssertionError)) as excinfo:
        build_model(VITS, download=True)  # the autouse fixture refuses any connection
    if is_offline:
        assert type(excinfo.value) is WeightsError
        assert "download disabled by $VITVS_OFFLINE" in error_of(excinfo)
    else:
        assert "tried to reach the network" in str(excinfo.value)


def test_unreachable_network_fails_fast_with_the_places(monkeypatch, torch_home):
    timeouts = []

    def unreachable(address, timeout=None):
        timeouts.append(timeout)
        raise OSError("Name or service not known")

    monkeypatch.setattr(socket, "create_connection", unreachable)
    with pytest.raises(WeightsError) as excinfo:
        build_model("dinov2_vits14_reg", download=True)
    message = error_of(excinfo)
    assert "dl.fbaipublicfiles.com:443 is unreachable (Name or service not known)" in message
    assert "dinov2_vits14_reg4_pretrain.pth" in message and "--weights FILE|DIR" in message
    assert timeouts == [W.CONNECT_TIMEOUT_S] and W.CONNECT_TIMEOUT_S <= 10


class _Connection:
    def close(self) -> None:
        pass


def test_failed_download_is_a_weights_error(monkeypatch, tmp_path):
    def broken(url, dst, hash_prefix=None, progress=True):
        raise urllib.error.URLError("connection reset")

    monkeypatch.setattr(socket, "create_connection", lambda *a, **k: _Connection())
    monkeypatch.setattr(torch.hub, "download_url_to_file", broken)
    with pytest.raises(WeightsError, match="failed \\(URLError: .*connection reset") as excinfo:
        W.download_weights(VITS, dest=tmp_path / "dl")
    assert "fetch that file by other means into" in error_of(excinfo)


def test_download_lands_in_the_hub_cache_and_is_used(monkeypatch, torch_home, pth, vits_state):
    fetched = []

    def fake_download(url, dst, hash_prefix=None, progress=True):
        fetched.append(url)
        Path(dst).symlink_to(pth)

    monkeypatch.setattr(socket, "create_connection", lambda *a, **k: _Connection())
    monkeypatch.setattr(torch.hub, "download_url_to_file", fake_download)
    vit, source = build_model(VITS, download=True)
    assert fetched == [W.checkpoint_url(VITS)]
    assert source == str(torch_home / "hub" / "checkpoints" / "dinov2_vits14_pretrain.pth")
    assert torch.equal(vit.cls_token, vits_state["cls_token"])
    # A second call reads the cache.
    build_model(VITS, download=True)
    assert len(fetched) == 1


def test_download_keeps_an_existing_file(tmp_path):
    existing = tmp_path / "dinov2_vitl14_pretrain.pth"
    existing.write_bytes(b"already here")
    assert W.download_weights("dinov2_vitl14", dest=tmp_path) == existing


# --------------------------------------------------------------------------- Hugging Face format


def test_hf_directory_converts_and_matches_the_peer(hf_dir):
    hf, folder = hf_dir
    assert (folder / "model.safetensors").is_file() and (folder / "config.json").is_file()
    vit, source = build_model(VITS, weights=folder)
    assert source == str(folder / "model.safetensors")
    in_memory = W.convert_hf_state_dict(hf.state_dict())  # transformers' in-memory names
    for key, value in vit.state_dict().items():
        assert torch.equal(value, in_memory[key]), key
    x = torch.randn(1, 3, 518, 518, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        expected = hf(pixel_values=x, output_hidden_states=True).hidden_states[12]
        tokens, _ = vit.tokens_after_block(x, 11)
    assert (tokens - expected).abs().max() < 1e-4


def test_hf_on_disk_names_are_the_legacy_ones(hf_dir):
    from safetensors.torch import load_file

    _, folder = hf_dir
    keys = set(load_file(str(folder / "model.safetensors")))
    assert "encoder.layer.0.attention.attention.query.weight" in keys
    assert "encoder.layer.0.attention.output.dense.weight" in keys
    assert "encoder.layer.0.layer_scale1.lambda1" in keys
    converted = W.convert_hf_state_dict(load_file(str(folder / "model.safetensors")))
    assert set(converted) == set(expected_shapes(VITS))


def test_hf_pytorch_model_bin_and_prefixed_keys(hf_dir, tmp_path):
    from safetensors.torch import load_file

    hf, folder = hf_dir
    tensors = load_file(str(folder / "model.safetensors"))
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "config.json").write_text((folder / "config.json").read_text())
    torch.save({f"dinov2.{k}": v for k, v in tensors.items()}, bin_dir / "pytorch_model.bin")
    vit, source = build_model(VITS, weights=bin_dir)
    assert source.endswith("pytorch_model.bin")
    assert torch.equal(vit.norm.weight, hf.layernorm.weight)


def test_hf_directory_of_another_size(hf_dir):
    _, folder = hf_dir
    with pytest.raises(WeightsFileError) as excinfo:
        build_model("dinov2_vitb14", weights=folder)
    message = error_of(excinfo)
    assert "model.safetensors: does not fit dinov2_vitb14" in message
    assert "config.json: hidden_size 384, 12 layers, 0 registers" in message


def test_incomplete_qkv_is_reported_by_hf_name(hf_dir, tmp_path):
    from safetensors.torch import load_file, save_file

    _, folder = hf_dir
    tensors = load_file(str(folder / "model.safetensors"))
    del tensors["encoder.layer.2.attention.attention.key.weight"]
    save_file(tensors, str(tmp_path / "model.safetensors"))
    with pytest.raises(WeightsFileError) as excinfo:
        build_model(VITS, weights=tmp_path / "model.safetensors")
    message = error_of(excinfo)
    assert "1 missing key (blocks.2.attn.qkv.weight)" in message
    assert "encoder.layer.2.attention.attention.query.weight" in message


def test_folder_without_weights(tmp_path):
    with pytest.raises(WeightsFileError, match="without model.safetensors or pytorch_model.bin"):
        build_model(VITS, weights=tmp_path)


def test_folder_of_another_model_type(hf_dir, tmp_path):
    _, folder = hf_dir
    (tmp_path / "model.safetensors").write_bytes((folder / "model.safetensors").read_bytes())
    (tmp_path / "config.json").write_text('{"model_type": "vit"}')
    with pytest.raises(WeightsFileError, match="model_type is 'vit'"):
        build_model(VITS, weights=tmp_path)


def test_hf_registers_directory(tmp_path):
    if not hasattr(transformers, "Dinov2WithRegistersModel"):
        pytest.skip("this transformers has no Dinov2WithRegistersModel")
    config = transformers.Dinov2WithRegistersConfig(num_register_tokens=4, **HF_VITS)
    hf = perturbed_hf_model(transformers.Dinov2WithRegistersModel, config)
    hf.save_pretrained(tmp_path)
    vit, _ = build_model("dinov2_vits14_reg", weights=tmp_path)
    assert torch.equal(vit.register_tokens, hf.embeddings.register_tokens)
    assert torch.equal(vit.blocks[11].ls2.gamma, hf.encoder.layer[11].layer_scale2.lambda1)


def test_hf_swiglu_names_convert():
    """ViT-g style FFN: on-disk weights_in/weights_out and in-memory gate/up/down both map."""
    config = transformers.Dinov2Config(
        hidden_size=64, num_hidden_layers=1, num_attention_heads=2, use_swiglu_ffn=True
    )
    hf = perturbed_hf_model(transformers.Dinov2Model, config)
    mlp = hf.encoder.layer[0].mlp
    converted = W.convert_hf_state_dict(hf.state_dict())
    w12 = torch.cat([mlp.gate_proj.weight, mlp.up_proj.weight])
    assert torch.equal(converted["blocks.0.mlp.w12.weight"], w12)
    assert torch.equal(converted["blocks.0.mlp.w3.weight"], mlp.down_proj.weight)
    legacy = W.convert_hf_state_dict(
        {
            "embeddings.cls_token": hf.embeddings.cls_token,
            "encoder.layer.0.mlp.weights_in.weight": w12,
            "encoder.layer.0.mlp.weights_out.weight": mlp.down_proj.weight,
        }
    )
    assert torch.equal(legacy["blocks.0.mlp.w12.weight"], w12)
    assert torch.equal(legacy["blocks.0.mlp.w3.weight"], mlp.down_proj.weight)


def test_every_command_runs_unchanged_with_the_default_backbone_once_weights_are_found(
    torch_home, pth, tmp_path, capsys, monkeypatch
):
    """The README's commands name no backbone for DINOv2: with the official file in the hub
    cache (here random weights in the official format, so nothing is measured) match,
    servo-sim and grasp-sim run with dinov2_vits14 and record the file they loaded."""
    import json

    from vitvs_cli.cli import main

    cached = put_in_cache(torch_home, pth)
    monkeypatch.chdir(tmp_path)
    commands = {
        "m": ["match", "-o", "m.npz"],
        "s": ["servo-sim", "--poses", "1", "--protocol", "strict", "--max-iterations", "2"]
        + ["--workers", "1", "--no-progress", "--record", "none", "-o", "s"],
        "g": ["grasp-sim", "--task", "grasp", "--instances", "mug", "--trials", "1"]
        + ["--max-iterations", "2", "--renderer", "tiny", "--workers", "1", "--no-progress"]
        + ["-o", "g"],
    }
    for name, argv in commands.items():
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0, (name, capsys.readouterr().err)
    for d in ("s", "g"):
        text = (tmp_path / d / "config.json").read_text()
        assert '"backbone": "dinov2_vits14"' in text and json.dumps(str(cached)) in text
    import numpy as np

    text = str(np.load(tmp_path / "m.npz")["config"])  # match's summary of what it ran
    assert '"backbone": "dinov2_vits14"' in text and json.dumps(str(cached)) in text
