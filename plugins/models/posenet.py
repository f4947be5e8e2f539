"""Official names of the ``posenet`` pose network of VOICED and FusionNet.

Ours is :class:`uncle_bench.api.ops.PoseNet`: ``encoder``, a flat ``nn.Sequential`` of (conv, BN,
activation) triples, and ``decoder``, the last convolution. The official network wraps each conv
and its batch norm in one module, so the encoder's ``{3(i-1)}.weight`` is ``conv{i}.conv.weight``
and ``{3(i-1)+1}.*`` is ``conv{i}.batch_norm.*``; the decoder's ``weight`` is
``conv.conv.weight``. The pose file holds them as ``encoder_state_dict`` and
``decoder_state_dict`` (:data:`POSENET_OFFICIAL_PARTS`).
"""

from __future__ import annotations

from .official_import import OfficialPart, Rule

__all__ = [
    "POSENET_ENCODER_OFFICIAL_RULES",
    "POSENET_DECODER_OFFICIAL_RULES",
    "POSENET_OFFICIAL_PARTS",
]


def _encoder_name(m) -> str:
    layer = int(m[1])
    return f"conv{layer // 3 + 1}.{'conv' if layer % 3 == 0 else 'batch_norm'}.{m[2]}"


#: ``PoseNet.encoder`` tensor names -> the official pose encoder's
POSENET_ENCODER_OFFICIAL_RULES = (Rule(r"^(\d+)\.(.*)$", _encoder_name),)
#: ``PoseNet.decoder`` tensor names -> the official pose decoder's
POSENET_DECODER_OFFICIAL_RULES = (Rule(r"^weight$", "conv.conv.weight"),)

#: the official pose file's dicts, relative to a ``PoseNet`` (``.under("pose_net")`` in a model)
POSENET_OFFICIAL_PARTS = (
    OfficialPart("encoder_state_dict", "encoder", POSENET_ENCODER_OFFICIAL_RULES),
    OfficialPart("decoder_state_dict", "decoder", POSENET_DECODER_OFFICIAL_RULES),
)
