"""Start training from a shipped ONNX model (whose BatchNorms the exporter folded away).

The exporter fuses each Conv + BatchNorm into one Conv with a bias. Loading that back:
every Conv in the ONNX graph is matched, in order, with the Conv modules in the order the
torch forward pass calls them; a Conv followed by a BatchNorm takes the fused weight, and
its BatchNorm becomes the identity plus the fused bias (running mean 0, variance 1,
gamma sqrt(1 + eps), beta = the bias). In eval mode the torch model then computes exactly
what the ONNX model does (checked with onnxruntime before returning). Fine-tuning from it
keeps the BatchNorms in eval mode (`freeze_batchnorm`): batch statistics of a few crops
would undo the folded normalisation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _conv_bn_pairs(torch, model):
    """{conv module: the BatchNorm2d right after it in the same Sequential, or None}."""
    nn = torch.nn
    after = {}
    for mod in model.modules():
        if isinstance(mod, nn.Sequential):
            kids = list(mod.children())
            for a, b in zip(kids, kids[1:] + [None], strict=True):
                if isinstance(a, nn.Conv2d):
                    after[a] = b if isinstance(b, nn.BatchNorm2d) else None
    return after


def _call_order(torch, model, shape=(1, 3, 64, 64)):
    """Conv2d modules in the order the forward pass calls them."""
    order, hooks = [], []
    for mod in model.modules():
        if isinstance(mod, torch.nn.Conv2d):
            hooks.append(mod.register_forward_hook(lambda m, i, o: order.append(m)))
    model.eval()
    with torch.no_grad():
        model(torch.zeros(shape))
    for h in hooks:
        h.remove()
    return order


def load_onnx_weights(torch, model, onnx_path, check_tol: float = 1e-3) -> float:
    """Load the weights of an exported HazardNet ONNX file into model (same architecture).

    Returns the max |onnxruntime - torch| on a random input (raises ValueError when the
    graph does not match the model or the difference exceeds check_tol)."""
    import onnx
    from onnx import numpy_helper

    path = Path(onnx_path)
    graph = onnx.load(str(path)).graph
    init = {t.name: np.array(numpy_helper.to_array(t)) for t in graph.initializer}
    onnx_convs = [n for n in graph.node if n.op_type == "Conv"]
    convs = _call_order(torch, model)
    if len(convs) != len(onnx_convs):
        raise ValueError(
            f"{path}: {len(onnx_convs)} Conv nodes, the model has {len(convs)} convolutions"
        )
    pairs = _conv_bn_pairs(torch, model)
    with torch.no_grad():
        for conv, node in zip(convs, onnx_convs, strict=True):
            w = init[node.input[1]]
            b = init[node.input[2]] if len(node.input) > 2 else np.zeros(w.shape[0], np.float32)
            if tuple(conv.weight.shape) != w.shape:
                raise ValueError(
                    f"{path}: Conv {node.name} {w.shape} != {tuple(conv.weight.shape)}"
                )
            conv.weight.copy_(torch.from_numpy(w))
            bn = pairs.get(conv)
            if bn is not None:
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0)
                bn.weight.fill_(float(np.sqrt(1.0 + bn.eps)))
                bn.bias.copy_(torch.from_numpy(b))
            elif conv.bias is not None:
                conv.bias.copy_(torch.from_numpy(b))
            elif np.any(b):
                raise ValueError(f"{path}: Conv {node.name} has a bias the model cannot hold")
        for name in ("mean", "std"):
            if name in init and hasattr(model, name):
                getattr(model, name).copy_(
                    torch.from_numpy(init[name]).view_as(getattr(model, name))
                )
    return _check_against_onnx(torch, model, path, check_tol)


def _check_against_onnx(torch, model, path, tol) -> float:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random((1, 3, 96, 128), dtype=np.float32)
    got = sess.run(None, {sess.get_inputs()[0].name: x})[0]
    model.eval()
    with torch.no_grad():
        ref = model(torch.from_numpy(x)).numpy()
    err = float(np.abs(got - ref).max())
    if not err <= tol:
        raise ValueError(f"{path}: the loaded weights differ from onnxruntime by {err:.2e}")
    return err


def freeze_batchnorm(torch, model) -> None:
    """Put every BatchNorm in eval mode (running statistics, no updates); call after
    model.train(). Their affine parameters still learn."""
    for mod in model.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.eval()
