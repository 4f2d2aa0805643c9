"""Shared pytest setup: tests marked ``gpu`` skip, with the reason, where there is no CUDA device."""

from __future__ import annotations

import pytest


def _cuda_reason() -> str:
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return "torch is not installed"
    if not torch.cuda.is_available():
        return "needs a CUDA device: torch.cuda.is_available() is False on this machine"
    return ""


def pytest_collection_modifyitems(config, items):
    reason = _cuda_reason()
    if not reason:
        return
    skip = pytest.mark.skip(reason=reason)
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
