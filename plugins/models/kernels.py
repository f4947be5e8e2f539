"""CPU kernels of the paper models: the exact sparse-to-dense pools and the fast training paths.

* :func:`max_pools_same`: KBNet's min/max pools, computed separably with shared doubling maxima
  (max is exact, so the values are ``max_pool2d``'s bit for bit); used on every path.
* :func:`stride2_pointwise_conv`, :func:`stride2_conv3x3`, :func:`conv3x3`
  (:class:`_FastInputGradConv`): a convolution with the stock forward and weight gradient (the
  same bits) and a faster *input* gradient: for stride 2 on the stride-2 grid (1 x 1) or as four
  stride-1 parity convolutions (3 x 3), where the stock CPU backward is 2-4x slower than the
  forward; for a stride-1 3 x 3 one as a forward convolution with the flipped kernel (the stock
  kernel is up to 9x slower for few output channels). :func:`run_convs` applies them to a stack
  of :class:`~.layers.ConvBlock`.
* :func:`upsample2x_conv3x3` (:class:`_ParityInterleave`): nearest 2x up-sampling then a 3 x 3
  convolution, computed as one 2 x 2 convolution per output parity at the low resolution
  (16 products per low-resolution pixel instead of 36, forward and backward, no up-sampled copy);
  :class:`~.layers.UpBlock` uses it on the fast path.

* :func:`channels_last_conv` (:class:`_ChannelsLastConv`): the fast path of an input in
  ``torch.channels_last`` (a model opts in by converting its inputs with
  :func:`fast_cpu_layout`: VOICED). oneDNN's channels-last forward and input gradient are faster
  than the NCHW ones on VOICED's shapes (its blocked NCHW kernels reorder each operand;
  ``bench/conv_layouts.py``); its channels-last *weight* gradient is not, so
  that one converts both operands to NCHW when they are small enough
  (:func:`_nchw_weight_grad_pays`). :func:`run_convs` and :func:`upsample2x_conv3x3` take this
  path whenever their input is channels-last, so the format of the input picks the kernels and
  an NCHW input computes exactly as before.

The fast kernels equal the stock ones to float32 rounding, not bit for bit (another order of
additions), so training on them does not reproduce training without them; which path each phase
takes is the models' ``paths`` option (:mod:`.settings`). ``tests/test_fast_paths.py`` checks
each against the stock path, forward and gradients, odd sizes included.
"""

from __future__ import annotations

from functools import partial
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "max_pools_same",
    "is_channels_last",
    "to_channels_last",
    "fast_cpu_layout",
    "channels_last_conv",
    "stride2_pointwise_conv",
    "stride2_conv3x3",
    "conv3x3",
    "run_convs",
    "upsample2x_conv3x3",
    "can_fuse_upsample",
]


def _window_maxima_1d(x: torch.Tensor, sizes: Sequence[int], dim: int) -> list[torch.Tensor]:
    """For each odd ``k`` in ``sizes``: the max over the centred window of ``k`` along ``dim``
    (``-inf`` beyond the ends), as ``F.max_pool1d(k, stride=1, padding=k // 2)`` along ``dim``.

    Doubling: ``m_1 = x``, ``m_{2w}(i) = max(m_w(i), m_w(i + w))`` (window ``[i, i + 2w)``);
    a window of ``k`` with ``w <= k <= 2w`` is ``max(m_w(i - k//2), m_w(i + k//2 + 1 - w))``.
    Max is exact, so the values equal the pools' (``log2(k) + 1`` maxima per size instead of
    ``k`` comparisons per pixel).
    """
    if not sizes:
        return []
    reach = max(sizes) // 2
    n = x.shape[dim]
    padded = F.pad(
        x.movedim(dim, -1), (reach, reach), value=float("-inf")
    ).movedim(-1, dim)  # index j of ``padded`` is position j - reach of ``x``
    maxima = {1: padded}
    width = 1
    while 2 * width <= max(sizes):
        prev = maxima[width]
        length = prev.shape[dim] - width
        maxima[2 * width] = torch.maximum(
            prev.narrow(dim, 0, length), prev.narrow(dim, width, length)
        )
        width *= 2
    out = []
    for k in sizes:
        w = 1 << (k.bit_length() - 1)  # the largest power of two <= k
        m = maxima[w]
        lo = m.narrow(dim, reach - k // 2, n)
        hi = m.narrow(dim, reach + k // 2 + 1 - w, n)
        out.append(lo if w == k else torch.maximum(lo, hi))
    return out


def max_pools_same(x: torch.Tensor, sizes: Sequence[int]) -> list[torch.Tensor]:
    """``[F.max_pool2d(x, k, stride=1, padding=k // 2) for k in sizes]`` (odd ``k > 1``), the
    same values computed separably (rows, then columns) with shared doubling maxima
    (:func:`_window_maxima_1d`); the padding never wins, as in ``max_pool2d``."""
    rows = _window_maxima_1d(x, sizes, dim=-2)
    return [_window_maxima_1d(r, [k], dim=-1)[0] for r, k in zip(rows, sizes)]


def _stride2_pointwise_input_grad(grad: torch.Tensor, x: torch.Tensor,
                                  weight: torch.Tensor) -> torch.Tensor:
    """``d conv2d(x, weight, stride=2) / dx`` applied to ``grad`` (a 1 x 1 ``weight``): a 1 x 1
    stride-1 convolution backward on the stride-2 positions only, scattered into zeros (the stock
    kernel works on the full-resolution grid)."""
    grad_sub = torch.ops.aten.convolution_backward(
        grad, x[:, :, ::2, ::2], weight, None, [1, 1], [0, 0], [1, 1], False, [0, 0], 1,
        [True, False, False],
    )[0]
    grad_x = grad_sub.new_zeros(x.shape)
    grad_x[:, :, ::2, ::2] = grad_sub
    return grad_x


def _stride2_conv3x3_input_grad(grad: torch.Tensor, weight: torch.Tensor, shape) -> torch.Tensor:
    """``d conv2d(x, weight, stride=2, padding=1) / dx`` applied to ``grad`` (a 3 x 3 ``weight``),
    as four stride-1 convolutions, one per parity of the input pixel: input row ``2i`` receives
    output row ``i`` through kernel row 1, row ``2i + 1`` output rows ``i`` (kernel row 2) and
    ``i + 1`` (kernel row 0); likewise for columns."""
    n, c, h, w = shape
    wt = weight.transpose(0, 1)  # (C_in, C_out, 3, 3)
    ho, wo = grad.shape[-2:]
    padded = F.pad(grad, (0, 1, 0, 1))
    k_even_even = wt[:, :, 1:2, 1:2]
    k_even_odd = torch.stack([wt[:, :, 1, 2], wt[:, :, 1, 0]], -1)[:, :, None, :]
    k_odd_even = torch.stack([wt[:, :, 2, 1], wt[:, :, 0, 1]], -1)[:, :, :, None]
    k_odd_odd = torch.stack(
        [torch.stack([wt[:, :, 2, 2], wt[:, :, 2, 0]], -1),
         torch.stack([wt[:, :, 0, 2], wt[:, :, 0, 0]], -1)], -2
    )
    out = grad.new_empty(n, c, 2 * ho, 2 * wo)
    out[:, :, 0::2, 0::2] = F.conv2d(grad, k_even_even.contiguous())
    out[:, :, 0::2, 1::2] = F.conv2d(padded[:, :, :ho, :], k_even_odd.contiguous())
    out[:, :, 1::2, 0::2] = F.conv2d(padded[:, :, :, :wo], k_odd_even.contiguous())
    out[:, :, 1::2, 1::2] = F.conv2d(padded, k_odd_odd.contiguous())
    return out[:, :, :h, :w]


def _stride1_conv3x3_input_grad(grad: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``d conv2d(x, weight, padding=1) / dx`` applied to ``grad`` (a 3 x 3 ``weight``): the
    forward convolution of ``grad`` with the flipped, transposed kernel (the stock backward
    kernel is several times slower than the forward for few output channels, e.g. a 64 -> 1
    output convolution)."""
    return F.conv2d(grad, weight.flip(2, 3).transpose(0, 1).contiguous(), padding=1)


class _StockForwardConv(torch.autograd.Function):
    """``F.conv2d(x, weight, stride=stride, padding=padding)`` without bias, saving ``x`` and
    ``weight``; a subclass defines the backward."""

    @staticmethod
    def forward(ctx, x, weight, stride, padding):
        ctx.save_for_backward(x, weight)
        ctx.stride, ctx.padding = stride, padding
        return F.conv2d(x, weight, stride=stride, padding=padding)


class _FastInputGradConv(_StockForwardConv):
    """``F.conv2d(x, weight, stride=stride, padding=padding)`` without bias, for a 1 x 1
    ``weight`` (stride 2, padding 0) or a 3 x 3 one (padding 1, stride 1 or 2).

    The forward and the weight gradient are the stock kernels (the same bits). The input gradient
    is :func:`_stride2_pointwise_input_grad`, :func:`_stride2_conv3x3_input_grad` or
    :func:`_stride1_conv3x3_input_grad` instead of the stock CPU kernel (2-4x slower than the
    forward at stride 2, up to 9x for few output channels), equal to it to float32 rounding
    (``tests/test_fast_paths.py``).
    """

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        s, p = ctx.stride, ctx.padding
        grad = grad.contiguous()
        grad_x = grad_w = None
        if ctx.needs_input_grad[1]:
            grad_w = torch.ops.aten.convolution_backward(
                grad, x, weight, None, [s, s], [p, p], [1, 1], False, [0, 0], 1,
                [False, True, False],
            )[1]
        if ctx.needs_input_grad[0]:
            if s == 1:
                grad_x = _stride1_conv3x3_input_grad(grad, weight)
            elif p == 0:
                grad_x = _stride2_pointwise_input_grad(grad, x, weight)
            else:
                grad_x = _stride2_conv3x3_input_grad(grad, weight, x.shape)
        return grad_x, grad_w, None, None


def is_channels_last(x: torch.Tensor) -> bool:
    """Whether ``x`` is a 4-d tensor laid out channels-last and not also NCHW-contiguous (one
    channel or one pixel is both)."""
    return (x.dim() == 4 and x.is_contiguous(memory_format=torch.channels_last)
            and not x.is_contiguous())


def to_channels_last(x: torch.Tensor) -> torch.Tensor:
    """``x`` in ``torch.channels_last`` (no copy when it already is)."""
    return x.contiguous(memory_format=torch.channels_last)


def fast_cpu_layout(x: torch.Tensor, fast: bool) -> torch.Tensor:
    """The layout a model's input takes: channels-last on the fast path on the CPU (where
    :func:`channels_last_conv` is measured faster), ``x`` as it is otherwise."""
    return to_channels_last(x) if fast and x.device.type == "cpu" else x


#: glibc's largest dynamic mmap threshold (32 MiB on 64-bit): a buffer above it is a fresh
#: mapping every time, whose page faults make a layout conversion several times slower
_FRESH_MAPPING_BYTES = 32 << 20


def _nchw_weight_grad_pays(x: torch.Tensor, grad: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether the weight gradient of a channels-last convolution is cheaper after converting
    ``x`` and ``grad`` to NCHW (a static rule, measured per VOICED shape on one core of an
    AVX-512 CPU with ``bench/conv_layouts.py``): the channels-last kernel is level or up to 1.6x
    slower for 48 or more input channels, and faster for few input channels (the 5 x 5 / 7 x 7
    first layers) or one output channel; the conversions pay unless one operand exceeds
    :data:`_FRESH_MAPPING_BYTES`."""
    c_out, c_in = weight.shape[:2]
    largest = max(x.numel(), grad.numel()) * x.element_size()
    return c_in >= 48 and c_out >= 16 and largest <= _FRESH_MAPPING_BYTES


class _ChannelsLastConv(_StockForwardConv):
    """``F.conv2d(x, weight, stride=stride, padding=padding)`` (no bias) of a channels-last
    ``x``: the stock channels-last forward and input gradient; the weight gradient in NCHW when
    :func:`_nchw_weight_grad_pays`, else channels-last. Equal to the NCHW path to float32
    rounding."""

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        s, p = ctx.stride, ctx.padding
        grad = to_channels_last(grad)
        conv_args = ([s, s], [p, p], [1, 1], False, [0, 0], 1)
        grad_x = grad_w = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.ops.aten.convolution_backward(
                grad, x, weight, None, *conv_args, [True, False, False])[0]
        if ctx.needs_input_grad[1]:
            if _nchw_weight_grad_pays(x, grad, weight):
                grad_w = torch.ops.aten.convolution_backward(
                    grad.contiguous(), x.contiguous(), weight, None, *conv_args,
                    [False, True, False])[1]
            else:
                grad_w = torch.ops.aten.convolution_backward(
                    grad, x, weight, None, *conv_args, [False, True, False])[1]
        return grad_x, grad_w, None, None


def channels_last_conv(x: torch.Tensor, weight: torch.Tensor, stride: int,
                       padding: int) -> torch.Tensor:
    """``F.conv2d(x, weight, stride=stride, padding=padding)`` (no bias, square stride and
    padding) of a channels-last ``x``, output channels-last (:class:`_ChannelsLastConv`)."""
    if torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad):
        return _ChannelsLastConv.apply(x, weight, stride, padding)
    return F.conv2d(x, weight, stride=stride, padding=padding)


def _fast_conv(x: torch.Tensor, weight: torch.Tensor, stride: int, padding: int) -> torch.Tensor:
    """:func:`channels_last_conv` for a channels-last ``x``; else :class:`_FastInputGradConv`
    when a gradient is needed, else ``F.conv2d``."""
    if is_channels_last(x):
        return channels_last_conv(x, weight, stride, padding)
    if torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad):
        return _FastInputGradConv.apply(x, weight, stride, padding)
    return F.conv2d(x, weight, stride=stride, padding=padding)


def stride2_pointwise_conv(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``F.conv2d(x, weight, stride=2)`` (1 x 1 ``weight``) with the faster input gradient."""
    return _fast_conv(x, weight, 2, 0)


def stride2_conv3x3(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``F.conv2d(x, weight, stride=2, padding=1)`` (3 x 3 ``weight``) with the faster input
    gradient."""
    return _fast_conv(x, weight, 2, 1)


def conv3x3(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``F.conv2d(x, weight, padding=1)`` (3 x 3 ``weight``) with the input gradient as a forward
    convolution (:func:`_stride1_conv3x3_input_grad`)."""
    return _fast_conv(x, weight, 1, 1)


def _plain(conv: nn.Conv2d) -> bool:
    """No bias, no dilation, one group, square stride and padding."""
    return (conv.bias is None and conv.dilation == (1, 1) and conv.groups == 1
            and conv.stride[0] == conv.stride[1] and conv.padding[0] == conv.padding[1])


def _fast_kernel(conv: nn.Conv2d):
    """The fast-input-gradient function computing ``conv`` (no bias), or ``None``."""
    if not _plain(conv):
        return None
    shape = (conv.kernel_size, conv.stride, conv.padding)
    return {((1, 1), (2, 2), (0, 0)): stride2_pointwise_conv,
            ((3, 3), (2, 2), (1, 1)): stride2_conv3x3,
            ((3, 3), (1, 1), (1, 1)): conv3x3}.get(shape)


def run_convs(stack: nn.Module, x: torch.Tensor, fast: bool) -> torch.Tensor:
    """``stack(x)`` for a :class:`~.layers.ConvBlock` or an ``nn.Sequential`` of them; with
    ``fast`` the 3 x 3 convolutions (stride 1 or 2) and the 1 x 1 stride-2 ones use the faster
    input gradients above (the others, a 5 x 5 one included, run as they are); a channels-last
    ``x`` takes :func:`channels_last_conv` for every convolution instead (and stays
    channels-last). Batch norm and the activation follow as in :class:`~.layers.ConvBlock`."""
    blocks = stack if isinstance(stack, nn.Sequential) else (stack,)
    for block in blocks:
        kernel = _fast_kernel(block.conv) if fast else None
        if fast and kernel is None and is_channels_last(x) and _plain(block.conv):
            kernel = partial(channels_last_conv, stride=block.conv.stride[0],
                             padding=block.conv.padding[0])
        if kernel is None:
            x = block(x)
            continue
        x = kernel(x, block.conv.weight)
        if block.bn is not None:
            x = block.bn(x)
        x = block.act(x) if block.act is not None else x
    return x


#: ``_PARITY_TAPS[a, p, k]``: which 3 x 3 kernel rows ``k`` fall on low-resolution row ``p`` of
#: the 2 x 2 window of an output row of parity ``a`` after a nearest 2x up-sampling
_PARITY_TAPS = ((((1.0, 0.0, 0.0), (0.0, 1.0, 1.0))), (((1.0, 1.0, 0.0), (0.0, 0.0, 1.0))))


def upsample2x_conv3x3(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``F.conv2d(F.interpolate(x, scale_factor=2, mode="nearest"), weight, padding=1)`` (a 3 x 3
    ``weight``, no bias), computed at the low resolution.

    After the up-sampling, output row ``2i`` reads low-resolution rows ``i - 1`` (kernel row 0)
    and ``i`` (kernel rows 1 + 2), row ``2i + 1`` rows ``i`` (kernel rows 0 + 1) and ``i + 1``
    (kernel row 2); likewise for columns. So the four output parities are four 2 x 2
    convolutions of ``x`` (one convolution with ``4 C_out`` channels, padding 1, whose windows
    start one row / column later for the odd parities): 16 products per low-resolution pixel
    instead of 36, and no up-sampled copy of ``x``. Autograd passes the gradient back through the
    kernel sums to ``weight``. Equal to the stock path to float32 rounding (the kernel sums
    change the order of the additions; ``tests/test_fast_paths.py``).
    """
    n, _, h, w = x.shape
    c_out = weight.shape[0]
    taps = weight.new_tensor(_PARITY_TAPS)
    if is_channels_last(x):  # parity-major channels: each parity is one block of C_out
        kernel = torch.einsum("aph,bqw,oihw->aboipq", taps, taps, weight)
        y = channels_last_conv(x, kernel.reshape(4 * c_out, weight.shape[1], 2, 2), 1, 1)
        return _ParityInterleaveChannelsLast.apply(y, c_out)
    kernel = torch.einsum("aph,bqw,oihw->oabipq", taps, taps, weight)
    y = F.conv2d(x, kernel.reshape(4 * c_out, weight.shape[1], 2, 2), padding=1)
    return _ParityInterleave.apply(y.view(n, c_out, 2, 2, h + 1, w + 1))


class _ParityInterleave(torch.autograd.Function):
    """``(N, C, 2, 2, H + 1, W + 1) -> (N, C, 2H, 2W)``: output pixel ``(2i + a, 2j + b)`` is
    input ``[:, :, a, b, i + a, j + b]`` (one strided copy per parity; the backward writes the
    gradient back into one zero tensor, where autograd of the slices would make four)."""

    @staticmethod
    def forward(ctx, y):
        n, c, _, _, h1, w1 = y.shape
        h, w = h1 - 1, w1 - 1
        ctx.shape = y.shape
        out = y.new_empty(n, c, 2 * h, 2 * w)
        parities = out.view(n, c, h, 2, w, 2)
        for a in (0, 1):
            for b in (0, 1):
                parities[:, :, :, a, :, b] = y[:, :, a, b, a:a + h, b:b + w]
        return out

    @staticmethod
    def backward(ctx, grad):
        n, c, _, _, h1, w1 = ctx.shape
        h, w = h1 - 1, w1 - 1
        grad = grad.reshape(n, c, h, 2, w, 2)
        grad_y = grad.new_zeros(ctx.shape)
        for a in (0, 1):
            for b in (0, 1):
                grad_y[:, :, a, b, a:a + h, b:b + w] = grad[:, :, :, a, :, b]
        return grad_y


class _ParityInterleaveChannelsLast(torch.autograd.Function):
    """:class:`_ParityInterleave` of a channels-last ``(N, 4 C, H + 1, W + 1)`` whose channels
    are parity-major (``(a, b, c)``), output channels-last ``(N, C, 2H, 2W)``: each parity is
    one copy of contiguous ``C``-channel pixels."""

    @staticmethod
    def forward(ctx, y, c):
        n, _, h1, w1 = y.shape
        h, w = h1 - 1, w1 - 1
        ctx.shape, ctx.c = y.shape, c
        pixels = to_channels_last(y).permute(0, 2, 3, 1).view(n, h1, w1, 2, 2, c)  # NHWC storage
        out = torch.empty((n, c, 2 * h, 2 * w), dtype=y.dtype, device=y.device,
                          memory_format=torch.channels_last)
        parities = out.permute(0, 2, 3, 1).view(n, h, 2, w, 2, c)
        for a in (0, 1):
            for b in (0, 1):
                parities[:, :, a, :, b] = pixels[:, a:a + h, b:b + w, a, b]
        return out

    @staticmethod
    def backward(ctx, grad):
        n, _, h1, w1 = ctx.shape
        h, w, c = h1 - 1, w1 - 1, ctx.c
        grad = to_channels_last(grad).permute(0, 2, 3, 1).view(n, h, 2, w, 2, c)
        grad_y = torch.empty((n, 4 * c, h1, w1), dtype=grad.dtype, device=grad.device,
                             memory_format=torch.channels_last).zero_()
        pixels = grad_y.permute(0, 2, 3, 1).view(n, h1, w1, 2, 2, c)
        for a in (0, 1):
            for b in (0, 1):
                pixels[:, a:a + h, b:b + w, a, b] = grad[:, :, a, :, b]
        return grad_y, None


def can_fuse_upsample(x: torch.Tensor, target: Sequence[int], block: nn.Module) -> bool:
    """Whether :func:`upsample2x_conv3x3` computes the convolution of ``block`` (a
    :class:`~.layers.ConvBlock`) over ``interpolate(x, target)``: ``target`` is exactly twice
    ``x``'s size and the convolution is 3 x 3, stride 1, padding 1, without bias."""
    conv = block.conv
    return (tuple(target) == (2 * x.shape[-2], 2 * x.shape[-1])
            and conv.kernel_size == (3, 3) and conv.padding == (1, 1)
            and conv.stride == (1, 1) and conv.bias is None)
