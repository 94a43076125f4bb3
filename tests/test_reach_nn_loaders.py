"""Network loading: POLAR text, ONNX and torch give one Network; bad files are clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shield.reach.loaders import load_network, network_from_torch, network_to_polar_text
from shield.reach.network import Layer, Network, NetworkFormatError, random_network

BENCHMARKS = Path("/work/shared/benchmarks")
POLAR_FILES = sorted(BENCHMARKS.glob("*/nn_*")) + [BENCHMARKS / "acc" / "controller_5_20_POLAR"]


def _float32_network(seed: int = 3) -> Network:
    """A random network whose weights are float32-exact (ONNX and torch store float32)."""
    base = random_network(seed, (3, 6, 5, 2), ("relu", "tanh", "sigmoid"))
    layers = tuple(
        Layer(la.weight.astype(np.float32), la.bias.astype(np.float32), la.activation)
        for la in base.layers
    )
    return Network(layers)


def _write_onnx(network: Network, path: Path, input_shift: np.ndarray | None = None) -> None:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []
    current = "x"
    if input_shift is not None:
        inits.append(numpy_helper.from_array(input_shift.astype(np.float32), "shift"))
        nodes.append(helper.make_node("Sub", [current, "shift"], ["x_sub"]))
        current = "x_sub"
    ops = {"relu": "Relu", "tanh": "Tanh", "sigmoid": "Sigmoid"}
    for i, layer in enumerate(network.layers):
        w, b = f"W{i}", f"b{i}"
        if i % 2 == 0:  # Gemm with transB
            inits += [
                numpy_helper.from_array(layer.weight.astype(np.float32), w),
                numpy_helper.from_array(layer.bias.astype(np.float32), b),
            ]
            nodes.append(helper.make_node("Gemm", [current, w, b], [f"g{i}"], transB=1))
        else:  # MatMul + Add
            inits += [
                numpy_helper.from_array(layer.weight.T.astype(np.float32).copy(), w),
                numpy_helper.from_array(layer.bias.astype(np.float32), b),
            ]
            nodes.append(helper.make_node("MatMul", [current, w], [f"m{i}"]))
            nodes.append(helper.make_node("Add", [f"m{i}", b], [f"g{i}"]))
        current = f"g{i}"
        if layer.activation != "affine":
            nodes.append(helper.make_node(ops[layer.activation], [current], [f"a{i}"]))
            current = f"a{i}"
    graph = helper.make_graph(
        nodes,
        "net",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, network.n_inputs])],
        [helper.make_tensor_value_info(current, TensorProto.FLOAT, [1, network.n_outputs])],
        initializer=inits,
    )
    onnx.save(helper.make_model(graph), str(path))


def _torch_sequential(network: Network):
    import torch

    modules = []
    kinds = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh, "sigmoid": torch.nn.Sigmoid}
    for layer in network.layers:
        linear = torch.nn.Linear(layer.n_inputs, layer.n_outputs)
        with torch.no_grad():
            linear.weight.copy_(torch.from_numpy(layer.weight.copy()))
            linear.bias.copy_(torch.from_numpy(layer.bias.copy()))
        modules.append(linear)
        if layer.activation != "affine":
            modules.append(kinds[layer.activation]())
    return torch.nn.Sequential(*modules)


@pytest.mark.parametrize("path", POLAR_FILES, ids=lambda p: p.name)
def test_shared_benchmark_networks_load(path: Path) -> None:
    network = load_network(path, "polar")
    assert network.n_inputs in (2, 4, 6)
    assert network.n_outputs == 1
    assert np.all(np.isfinite(network.layers[0].weight))
    # round trip through our own writer is exact
    copy = path.parent / "x"  # not written: parse from text instead
    del copy
    text = network_to_polar_text(network)
    from shield.reach.loaders import _parse_polar_tokens

    assert _parse_polar_tokens(text.split()) == network


def test_b1_relu_header_and_output_map() -> None:
    network = load_network(BENCHMARKS / "b1" / "nn_1_relu")
    assert network.describe() == "2 -> 20 relu -> 20 relu -> 1 relu"
    assert network.output_offset.tolist() == [4.0] and network.output_scale.tolist() == [1.0]
    assert network.layers[0].weight[0].tolist() == [0.04610961675643921, -0.3716333508491516]
    assert network.layers[0].bias[0] == 0.5013551712036133


def test_acc_onnx_matches_polar_text_with_input_shift_folded() -> None:
    onnx_net = load_network(BENCHMARKS / "acc" / "controller_5_20.onnx")
    text_net = load_network(BENCHMARKS / "acc" / "controller_5_20_POLAR")
    # the text file has an extra first Affine 6->5 layer; the ONNX file subtracts 1.0 first
    assert len(onnx_net.layers) == len(text_net.layers) - 1
    first_text = text_net.layers[1]
    np.testing.assert_array_equal(onnx_net.layers[0].weight, first_text.weight)
    # W (x - 1) + b = W x + (b - W 1)
    np.testing.assert_allclose(
        onnx_net.layers[0].bias, first_text.bias - first_text.weight.sum(axis=1), rtol=1e-6
    )
    for a, b in zip(onnx_net.layers[1:], text_net.layers[2:], strict=True):
        np.testing.assert_allclose(a.weight, b.weight, rtol=1e-7)
        assert a.activation == b.activation


def test_polar_onnx_torch_forms_give_the_same_network(tmp_path: Path) -> None:
    import torch

    network = _float32_network()
    (tmp_path / "net.txt").write_text(network_to_polar_text(network))
    _write_onnx(network, tmp_path / "net.onnx")
    sequential = _torch_sequential(network)
    torch.save(sequential, tmp_path / "seq.pt")
    torch.save(sequential.state_dict(), tmp_path / "sd.pt")
    torch.save(
        {"state_dict": sequential.state_dict(), "activations": ["relu", "tanh", "sigmoid"]},
        tmp_path / "bundle.pt",
    )
    forms = [
        load_network(tmp_path / "net.txt", "polar"),
        load_network(tmp_path / "net.onnx"),
        load_network(tmp_path / "seq.pt"),
        load_network(tmp_path / "sd.pt", activations=["relu", "tanh", "sigmoid"]),
        load_network(tmp_path / "bundle.pt", "torch"),
        network_from_torch(sequential),
    ]
    for form in forms:
        assert form == network


def test_onnx_input_shift_folds_into_first_bias(tmp_path: Path) -> None:
    network = _float32_network(5)
    shift = np.array([1.0, -0.5, 0.25])
    _write_onnx(network, tmp_path / "shifted.onnx", input_shift=shift)
    loaded = load_network(tmp_path / "shifted.onnx")
    x = np.random.default_rng(0).normal(size=(50, 3))
    from shield.reach.network import network_forward

    np.testing.assert_allclose(
        network_forward(loaded, x), network_forward(network, x - shift), rtol=1e-12, atol=1e-12
    )


def _bad_polar(tmp_path: Path, text: str) -> str:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(NetworkFormatError) as info:
        load_network(path, "polar")
    assert str(path) in str(info.value)
    return str(info.value)


def test_polar_errors_name_file_and_problem(tmp_path: Path) -> None:
    good = network_to_polar_text(_float32_network()).split("\n")
    assert "truncated" in _bad_polar(tmp_path, "\n".join(good[:-5]))
    assert "unexpected tokens" in _bad_polar(tmp_path, "\n".join(good + ["1.0"]))
    assert "non-finite" in _bad_polar(tmp_path, "\n".join(good).replace(good[20], "nan", 1))
    assert "not a number" in _bad_polar(tmp_path, "\n".join(good).replace(good[20], "abc", 1))
    assert "unsupported activation" in _bad_polar(tmp_path, "\n".join(good).replace("tanh", "elu"))
    assert "not an integer" in _bad_polar(tmp_path, "x\n" + "\n".join(good[1:]))
    assert "truncated" in _bad_polar(tmp_path, "")


def test_onnx_and_torch_errors(tmp_path: Path) -> None:
    import onnx
    import torch
    from onnx import TensorProto, helper

    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"\x00\x01not onnx at all")
    with pytest.raises(NetworkFormatError, match="garbage.onnx"):
        load_network(garbage)
    node = helper.make_node("Conv", ["x", "w"], ["y"])
    graph = helper.make_graph(
        [node],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3])],
        initializer=[onnx.numpy_helper.from_array(np.ones((3, 3), np.float32), "w")],
    )
    onnx.save(helper.make_model(graph), str(tmp_path / "conv.onnx"))
    with pytest.raises(NetworkFormatError, match="unsupported ONNX operator Conv"):
        load_network(tmp_path / "conv.onnx")

    seq = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ELU(), torch.nn.Linear(4, 1))
    torch.save(seq, tmp_path / "elu.pt")
    with pytest.raises(NetworkFormatError, match="elu.pt: unsupported module 1: ELU"):
        load_network(tmp_path / "elu.pt")
    torch.save(seq.state_dict(), tmp_path / "sd.pt")
    with pytest.raises(NetworkFormatError, match="needs an activation list"):
        load_network(tmp_path / "sd.pt")
    with pytest.raises(NetworkFormatError, match="1 activations given for 2 Linear"):
        load_network(tmp_path / "sd.pt", activations=["relu"])
    bad = {k: v.clone() for k, v in seq.state_dict().items()}
    bad["0.weight"][0, 0] = float("inf")
    torch.save(bad, tmp_path / "inf.pt")
    with pytest.raises(NetworkFormatError, match="Linear layer '0'.*non-finite"):
        load_network(tmp_path / "inf.pt", activations=["relu", "affine"])
    wrong = seq.state_dict()
    wrong["2.weight"] = torch.zeros(1, 5)
    torch.save(wrong, tmp_path / "shape.pt")
    with pytest.raises(NetworkFormatError, match="takes 5 inputs"):
        load_network(tmp_path / "shape.pt", activations=["relu", "affine"])
    (tmp_path / "trunc.pt").write_bytes((tmp_path / "sd.pt").read_bytes()[:100])
    with pytest.raises(NetworkFormatError, match="trunc.pt"):
        load_network(tmp_path / "trunc.pt", activations=["relu", "affine"])
    with pytest.raises(NetworkFormatError, match="no such file"):
        load_network(tmp_path / "missing.txt")
