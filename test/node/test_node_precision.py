"""``precision: auto``: the documented rule, the parameter, and the estimator the node builds from it."""

from __future__ import annotations

import logging
from dataclasses import replace

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import precision
from e2depth_ros.model.backends import BACKENDS
from e2depth_ros.model.precision import AUTO, PRECISION_CHOICES, resolve_precision, resolve_threads
from e2depth_ros.node.model_loading import load_estimator
from e2depth_ros.node.parameters import read_config


@pytest.fixture
def node_config(ros_domain_id):
    """``read_config`` of a bare node given ``-p`` overrides."""
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    nodes: list[Node] = []

    def make(*params: str):
        args = [x for p in params for x in ("-p", p)]
        node = Node("depth_node", context=context, cli_args=["--ros-args", *args], start_parameter_services=False)
        nodes.append(node)
        return read_config(node)

    yield make
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("name", list(BACKENDS))
def test_an_explicit_precision_is_kept(name):
    assert resolve_precision(name, "cpu") == name
    assert resolve_precision(name, "cuda:1") == name


def test_an_unknown_precision_is_a_config_error():
    with pytest.raises(ConfigError, match="precision 'int4' is not one of auto, fp32"):
        resolve_precision("int4", "cpu")


@pytest.mark.parametrize(("native_bf16", "expected"), [(True, "bf16-compile"), (False, "fp32")])
def test_auto_on_cpu_follows_native_bf16(monkeypatch, native_bf16, expected):
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: native_bf16)
    assert resolve_precision(AUTO, "cpu") == expected


def test_auto_on_cuda_is_the_fp32_reference(monkeypatch):
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: True)
    assert resolve_precision(AUTO, "cuda") == resolve_precision(AUTO, "cuda:0") == "fp32"


def test_auto_never_picks_int8():
    assert resolve_precision(AUTO, "cpu") in ("bf16-compile", "fp32")
    assert isinstance(precision.cpu_has_native_bf16(), bool)


@pytest.mark.parametrize(
    ("num_threads", "path", "device", "expected"),
    [
        (0, "fp32", "cpu", None),  # compute-bound: torch's default, every core
        (0, "fp32-compile", "cpu", None),
        (0, "bf16-compile", "cpu", 1),
        (0, "int8-compile", "cpu", 1),
        (0, "bf16-compile", "cuda:0", None),
        (3, "bf16-compile", "cpu", 3),  # an explicit count always wins
        (1, "fp32", "cpu", 1),
    ],
)
def test_threads_follow_the_resolved_path_unless_set(num_threads, path, device, expected):
    assert resolve_threads(num_threads, path, device) == expected


def test_load_estimator_sets_the_threads_of_the_path(monkeypatch, node_config, tiny_checkpoint):
    import torch

    calls = []
    monkeypatch.setattr(torch, "set_num_threads", calls.append)
    load_estimator(replace(node_config("precision:=fp32"), checkpoint=str(tiny_checkpoint)), logging.getLogger("t"))
    assert calls == []  # fp32 keeps torch's default
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: False)
    load_estimator(replace(node_config("num_threads:=2"), checkpoint=str(tiny_checkpoint)), logging.getLogger("t"))
    assert calls == [2]


def test_the_parameter_accepts_auto_and_keeps_fp32_as_default(node_config):
    assert node_config().precision == "fp32"
    assert node_config("precision:=auto").precision == AUTO
    assert PRECISION_CHOICES[0] == AUTO and set(PRECISION_CHOICES[1:]) == set(BACKENDS)


@pytest.mark.parametrize(("native_bf16", "expected"), [(True, "bf16-compile"), (False, "fp32")])
def test_load_estimator_resolves_auto(monkeypatch, node_config, tiny_checkpoint, native_bf16, expected):
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: native_bf16)
    cfg = replace(node_config("precision:=auto"), checkpoint=str(tiny_checkpoint))
    estimator = load_estimator(cfg, logging.getLogger("test"))
    assert estimator.precision == expected


def test_the_shipped_model_fallback_warns_that_it_is_a_smoke_model(node_config, tiny_checkpoint, caplog):
    """Without ``checkpoint`` the node runs the shipped synthetic model, and must say so, naming its card."""
    shipped = load_estimator(node_config(), logging.getLogger("test.shipped"))
    assert shipped.num_bins == 5
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("shipped model" in w and "synthetic" in w and ".md" in w for w in warnings), warnings
    caplog.clear()
    load_estimator(replace(node_config(), checkpoint=str(tiny_checkpoint)), logging.getLogger("test.explicit"))
    assert not [r for r in caplog.records if "shipped model" in r.getMessage()]
