"""Linear layers whose float32 products on the CPU run on oneDNN's kernels.

ATen multiplies float32 matrices on the CPU with MKL, which takes its AVX2 path on a CPU that
is not Intel's: on this project's machines (AMD EPYC, AVX-512) less than half as fast, at the
learner's shapes, as oneDNN's AVX-512 kernels (`bobmimic bench learner`, the figures
``learner_product_gflops_*``), which the same PyTorch wheel ships
(`torch.ops.mkldnn._linear_pointwise`, the op PyTorch's own compiler emits for a linear layer
on the CPU). `Linear` is `nn.Linear` (the same parameters, initialisation and state dict)
whose forward and backward products go through that op: the same products in the same
precision, summed in another order, so results agree with ATen's to float32 rounding. A PPO
update of the learner's networks trains twice the samples a second on one core
(``learner_to_aten_ratio``: 1.6-2.0 in session 38's two idle runs).

The fast path takes float32 CPU inputs of two or more dimensions (the leading ones as rows),
with gradients or without; anything else (float64, CUDA, a single vector, an empty batch, an
ONNX export or a trace) takes `torch.nn.functional.linear`, as does everything when the op is
missing or the layer is set to ``aten`` (`set_backend`; the learner's ``ppo.matmul``).
"""

from __future__ import annotations

import functools

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable
from torch.nn import functional

from shared.rl.config import MATMUL_BACKENDS, PPOConfig


def _product(x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """Return x weight^T + bias [B, out] for x [B, in] and weight [out, in] (any strides)."""
    return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "none", [], "")


@functools.cache
def onednn_available() -> bool:
    """Return whether oneDNN's linear op exists here and agrees with ATen's on a small case."""
    if not torch.backends.mkldnn.is_available():
        return False
    generator = torch.Generator().manual_seed(0)
    x, weight, bias = (torch.randn(*shape, generator=generator) for shape in ((5, 7), (3, 7), (3,)))
    try:
        with torch.no_grad():
            found = _product(x, weight, bias)
    except (AttributeError, RuntimeError):
        return False
    return bool(torch.allclose(found, functional.linear(x, weight, bias), rtol=1e-5, atol=1e-6))


def set_backend(module: nn.Module, name: str) -> None:
    """Put every `Linear` in ``module`` on backend ``name`` (``onednn`` or ``aten``)."""
    if name not in MATMUL_BACKENDS:
        raise ValueError(f"the backend must be one of {MATMUL_BACKENDS}, got {name!r}")
    for layer in module.modules():
        if isinstance(layer, Linear):
            layer.backend = name


def backend_of(module: nn.Module) -> str:
    """Return the backend ``module``'s linear layers multiply on: ``onednn`` where every one is
    set to it and the op is here, else ``aten``."""
    layers = [layer for layer in module.modules() if isinstance(layer, Linear)]
    on_onednn = layers and all(layer.backend == "onednn" for layer in layers)
    return "onednn" if on_onednn and onednn_available() else "aten"


class _OneDNNLinear(torch.autograd.Function):
    """y = x W^T + b with oneDNN's products forward and backward."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        ctx.save_for_backward(x, weight)
        return _product(x, weight, bias)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
        x, weight = ctx.saved_tensors
        need_x, need_weight, need_bias = ctx.needs_input_grad
        grad_x = _product(grad, weight.t(), None) if need_x else None  # grad W
        grad_weight = _product(grad.t(), x.t(), None) if need_weight else None  # grad^T x
        grad_bias = grad.sum(0) if need_bias else None
        return grad_x, grad_weight, grad_bias


class Linear(nn.Linear):
    """`nn.Linear` whose float32 CPU products run on oneDNN (see the module's note)."""

    backend = PPOConfig.matmul
    """``onednn`` or ``aten`` (`set_backend`); the learner's default until a PPO sets it."""

    def forward(self, x: Tensor) -> Tensor:
        if self.backend != "onednn" or not _fast(x, self.weight):
            return functional.linear(x, self.weight, self.bias)
        if x.dim() == 2:
            return _OneDNNLinear.apply(x, self.weight, self.bias)
        rows = _OneDNNLinear.apply(x.reshape(-1, x.shape[-1]), self.weight, self.bias)
        return rows.reshape(*x.shape[:-1], self.out_features)  # [..., in] as rows of in


def _fast(x: Tensor, weight: Tensor) -> bool:
    """Return whether this product can take oneDNN's path."""
    return (
        x.dim() >= 2
        and x.numel() > 0
        and x.dtype == weight.dtype == torch.float32
        and x.device.type == weight.device.type == "cpu"
        and not torch.jit.is_tracing()
        and not torch.jit.is_scripting()
        and not torch.onnx.is_in_onnx_export()
        and not torch.compiler.is_compiling()
        and onednn_available()
    )
