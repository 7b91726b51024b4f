"""Checkpoint I/O: official layouts (fixture files and constructed ones), our layout, bad files."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
import torch

from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import CheckpointError, ConfigError
from e2depth_ros.model import E2DepthNet, ModelConfig, load_checkpoint, save_checkpoint
from e2depth_ros.model.checkpoint import official_payload, state_dict_sha256

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "official_fixture"
SMALL = ModelConfig(base_num_channels=4)


def _net(seed: int = 0, config: ModelConfig = SMALL) -> E2DepthNet:
    torch.manual_seed(seed)
    return E2DepthNet(config)


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.mark.parametrize(
    ("name", "layout"), [("official_full", "official_full"), ("official_compressed", "official_compressed")]
)
def test_fixture_checkpoints_load_in_each_official_layout(name, layout):
    loaded = load_checkpoint(FIXTURE / f"{name}.pth.tar")
    assert loaded.layout == layout
    assert loaded.config == ModelConfig(base_num_channels=8)
    assert sum(p.numel() for p in loaded.model.parameters()) == 670_817
    assert not loaded.model.training
    assert loaded.encoding == DepthEncoding()


def test_fixture_layouts_hold_identical_weights():
    full = load_checkpoint(FIXTURE / "official_full.pth.tar")
    compressed = load_checkpoint(FIXTURE / "official_compressed.pth.tar")
    assert _same_weights(full.model, compressed.model)
    assert full.sha256 == compressed.sha256


def _official_full_with_optimizer(net: E2DepthNet) -> dict:
    """The official trainer's dict, with a real Adam state and a whole JSON config as ``config``."""
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-4)
    out, _ = net(torch.randn(1, 5, 16, 16), None)
    out.mean().backward()
    optimizer.step()
    payload = official_payload(net, "official_full")
    payload.update(
        epoch=4,
        optimizer=optimizer.state_dict(),
        monitor_best=0.123,
        config={
            "name": "e2depth",
            "arch": "E2VIDRecurrent",
            "model": net.config.to_official(),
            "trainer": {"epochs": 301},
        },
    )
    return payload


@pytest.mark.parametrize("layout", ["official_full", "official_compressed"])
def test_constructed_official_layouts_load(tmp_path, layout):
    net = _net(3)
    payload = _official_full_with_optimizer(net) if layout == "official_full" else official_payload(net, layout)
    path = tmp_path / "model_best.pth.tar"
    torch.save(payload, path)
    loaded = load_checkpoint(path)
    assert loaded.layout == layout
    assert loaded.config == SMALL
    assert _same_weights(loaded.model, net)
    if layout == "official_full":
        assert loaded.meta == {"epoch": 4, "monitor_best": 0.123}


def test_round_trip_keeps_weights_config_encoding_and_provenance(tmp_path):
    net = _net(4, ModelConfig(base_num_channels=4, recurrent_block_type="convgru"))
    encoding = DepthEncoding(max_depth=60.0, alpha=3.5)
    meta = {"data": "sim-v1", "steps": 1200, "metrics": {"abs_rel": 0.31}}
    path = tmp_path / "sub" / "ours.pth"
    sha = save_checkpoint(path, net, encoding=encoding, meta=meta)
    loaded = load_checkpoint(path)
    assert loaded.layout == "e2depth_ros"
    assert loaded.config == net.config
    assert loaded.encoding == encoding
    assert _same_weights(loaded.model, net)
    assert loaded.sha256 == sha == state_dict_sha256(net.state_dict())
    assert {k: loaded.meta[k] for k in meta} == meta
    assert {"git_sha", "torch_version", "weights_sha256"} <= loaded.meta.keys()
    assert not list(path.parent.glob(".*.tmp"))


def test_saved_checkpoint_gets_the_umask_mode_not_the_temp_file_mode(tmp_path):
    """The atomic temp-file step must not leave shipped checkpoints owner-only."""
    old = os.umask(0o022)
    try:
        path = tmp_path / "shared.pth"
        save_checkpoint(path, _net(6))
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_our_layout_is_readable_as_an_official_compressed_checkpoint(tmp_path):
    """The official loader needs only ``arch``, ``state_dict`` and ``model``."""
    net = _net(5)
    path = tmp_path / "ours.pth"
    save_checkpoint(path, net)
    raw = torch.load(path, weights_only=True)
    assert raw["arch"] == "E2VIDRecurrent"
    assert ModelConfig.from_official(raw["model"]) == SMALL
    fresh = E2DepthNet(SMALL)
    fresh.load_state_dict(raw["state_dict"], strict=True)
    assert _same_weights(fresh, net)


def test_meta_must_be_json(tmp_path):
    with pytest.raises(ConfigError, match="JSON"):
        save_checkpoint(tmp_path / "x.pth", _net(), meta={"bad": object()})


def _save(tmp_path: Path, payload: object) -> Path:
    path = tmp_path / "bad.pth.tar"
    torch.save(payload, path)
    return path


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match=r"nope\.pth.*not found"):
        load_checkpoint(tmp_path / "nope.pth")


def test_truncated_file(tmp_path):
    good = (FIXTURE / "official_compressed.pth.tar").read_bytes()
    path = tmp_path / "truncated.pth.tar"
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointError, match=r"truncated\.pth\.tar: cannot read checkpoint"):
        load_checkpoint(path)


def test_random_bytes(tmp_path):
    path = tmp_path / "random.pth.tar"
    path.write_bytes(
        torch.randint(0, 256, (4096,), generator=torch.Generator().manual_seed(0)).byte().numpy().tobytes()
    )
    with pytest.raises(CheckpointError, match=r"random\.pth\.tar: cannot read checkpoint"):
        load_checkpoint(path)


def test_pickle_with_code_is_refused_not_executed(tmp_path):
    path = _save(tmp_path, {"arch": "E2VIDRecurrent", "state_dict": {}, "model": {"num_bins": 5}, "x": Path("/")})
    with pytest.raises(CheckpointError, match=r"refusing to load a checkpoint that needs code to unpickle .*Path"):
        load_checkpoint(path)


def test_wrong_arch(tmp_path):
    payload = official_payload(_net(), "official_compressed")
    payload["arch"] = "FireNet"
    with pytest.raises(CheckpointError, match=r"bad\.pth\.tar: unsupported arch 'FireNet'"):
        load_checkpoint(_save(tmp_path, payload))


def test_not_a_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="no 'state_dict'"):
        load_checkpoint(_save(tmp_path, {"weights": torch.zeros(2)}))
    with pytest.raises(CheckpointError, match="no model hyper-parameters"):
        load_checkpoint(_save(tmp_path, {"arch": "E2VIDRecurrent", "state_dict": {}}))


def test_missing_key(tmp_path):
    payload = official_payload(_net(), "official_compressed")
    del payload["state_dict"]["unetrecurrent.pred.conv2d.bias"]
    with pytest.raises(CheckpointError, match=r"missing keys \[unetrecurrent\.pred\.conv2d\.bias\]"):
        load_checkpoint(_save(tmp_path, payload))


def test_unexpected_key_with_module_prefix(tmp_path):
    payload = official_payload(_net(), "official_compressed")
    payload["state_dict"] = {f"module.{k}": v for k, v in payload["state_dict"].items()}
    with pytest.raises(CheckpointError, match=r"unexpected keys \[module\.unetrecurrent\.head"):
        load_checkpoint(_save(tmp_path, payload))


def test_wrong_shape_is_named(tmp_path):
    """Weights of a base-8 net with a base-4 config: every mismatching tensor is listed with both shapes."""
    payload = official_payload(_net(config=ModelConfig(base_num_channels=8)), "official_compressed")
    payload["model"] = SMALL.to_official()
    with pytest.raises(
        CheckpointError, match=r"unetrecurrent\.head\.conv2d\.weight: file \(8, 5, 5, 5\) vs model \(4, 5, 5, 5\)"
    ):
        load_checkpoint(_save(tmp_path, payload))


def test_bad_hyper_parameters(tmp_path):
    payload = official_payload(_net(), "official_compressed")
    payload["model"]["recurrent_block_type"] = "transformer"
    with pytest.raises(CheckpointError, match=r"bad model hyper-parameters.*transformer"):
        load_checkpoint(_save(tmp_path, payload))


def test_non_finite_weights(tmp_path):
    payload = official_payload(_net(), "official_compressed")
    payload["state_dict"]["unetrecurrent.head.conv2d.bias"][0] = float("nan")
    with pytest.raises(CheckpointError, match=r"non-finite values in weights \[unetrecurrent\.head\.conv2d\.bias\]"):
        load_checkpoint(_save(tmp_path, payload))


def test_unknown_format_version(tmp_path):
    path = tmp_path / "v9.pth"
    save_checkpoint(path, _net())
    raw = torch.load(path, weights_only=True)
    raw["format_version"] = 9
    torch.save(raw, path)
    with pytest.raises(CheckpointError, match="format_version 9"):
        load_checkpoint(path)
