"""Seeds derived from the run seed, so each consumer of randomness has its own stream."""

from __future__ import annotations

import hashlib
import random

import numpy as np
import torch


def derive_seed(seed: int, *parts: object) -> int:
    """A 63-bit seed from the run seed and a purpose, e.g. ``derive_seed(0, "batches", 2, 5)``.
    Stable across processes and Python versions (SHA-256, not ``hash()``)."""
    text = "/".join([str(seed), *map(str, parts)]).encode()
    return int.from_bytes(hashlib.sha256(text).digest()[:8], "little") & (2**63 - 1)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def _numpy_state() -> dict:
    """numpy's global RNG state as plain values (a ``str``, a ``list`` of 624 ``int``, ``int``s
    and a ``float``): no ndarray, so a stage checkpoint loads with ``torch.load(weights_only=True)``."""
    kind, key, pos, has_gauss, gauss = np.random.get_state(legacy=True)
    return {"bit_generator": str(kind), "key": [int(k) for k in key], "pos": int(pos),
            "has_gauss": int(has_gauss), "gauss": float(gauss)}


def _set_numpy_state(state) -> None:
    """Restore :func:`_numpy_state`'s dict, or the legacy tuple ``np.random.get_state()`` gives
    (what stage checkpoints held before)."""
    if isinstance(state, dict):
        state = (state["bit_generator"], np.asarray(state["key"], dtype=np.uint32),
                 int(state["pos"]), int(state["has_gauss"]), float(state["gauss"]))
    np.random.set_state(state)


def rng_state() -> dict:
    """The global RNG states (Python, numpy, torch, CUDA), as tensors and plain values only."""
    return {
        "python": random.getstate(),
        "numpy": _numpy_state(),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(state: dict) -> None:
    """Restore :func:`rng_state` (also the older form with numpy's state as a tuple). A
    ``python`` state read back as lists (JSON, say) is turned back into tuples."""
    python = state["python"]
    if isinstance(python, list):
        python = (python[0], tuple(python[1]), python[2])
    random.setstate(python)
    _set_numpy_state(state["numpy"])
    # a checkpoint loaded with map_location="cuda" holds the states on the GPU; torch wants
    # CPU byte tensors
    torch.set_rng_state(state["torch"].cpu())
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


def seeded_generator(seed: int, *parts: object, device: str | torch.device = "cpu") -> torch.Generator:
    """A ``torch.Generator`` seeded with :func:`derive_seed` ``(seed, *parts)``: a private,
    reproducible random stream, e.g. ``seeded_generator(ctx.seed, "my-buffer", ctx.stage)``."""
    return torch.Generator(device=device).manual_seed(derive_seed(seed, *parts))
